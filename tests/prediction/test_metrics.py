"""Hand-computed cases for every metric of prediction.metrics."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from prediction import metrics as M

NAN = float("nan")


def _close(actual: torch.Tensor, expected: list[float], tol: float = 1e-5) -> None:
    torch.testing.assert_close(
        actual, torch.tensor(expected, dtype=actual.dtype), atol=tol, rtol=0, equal_nan=True
    )


def _displacement_case(dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """B = 3, K = 2, N = 3, F = 2, ground truth at the origin.

    Scene 0: agents 0 and 1 scored, agent 2 padding (NaN everywhere).
      mode 0: agent 0 off by (3, 4) at both frames (errors 5, 5); agent 1 by (0, 1) (1, 1).
      mode 1: agent 0 at (0, 0) then (0, 4) (errors 0, 4); agent 1 at (0, 2.5) twice (2.5, 2.5).
    Scene 1: only agent 1 scored: mode 0 off by (1, 0), mode 1 by (2, 0); agent 0 padding (NaN),
      agent 2 real but unscored, 100 m off.
    Scene 2: no scored agent.
    """
    pred = torch.zeros(3, 2, 3, 2, 2, dtype=dtype)
    gt = torch.zeros(3, 3, 2, 2, dtype=dtype)
    pred[0, 0, 0] = torch.tensor([3.0, 4.0])
    pred[0, 0, 1] = torch.tensor([0.0, 1.0])
    pred[0, 1, 0, 1] = torch.tensor([0.0, 4.0])
    pred[0, 1, 1] = torch.tensor([0.0, 2.5])
    pred[0, :, 2] = NAN
    gt[0, 2] = NAN
    pred[1, :, 0] = NAN
    gt[1, 0] = NAN
    pred[1, 0, 1] = torch.tensor([1.0, 0.0])
    pred[1, 1, 1] = torch.tensor([2.0, 0.0])
    pred[1, :, 2] = 100.0
    mask = torch.tensor([[True, True, False], [False, True, False], [False, False, False]])
    return pred, gt, mask


DTYPES = [torch.float32, torch.float64]


@pytest.mark.parametrize("dtype", DTYPES)
def test_joint_displacement_errors(dtype: torch.dtype) -> None:
    pred, gt, mask = _displacement_case(dtype)
    # scene 0: mode 0 ADE (5 + 1) / 2 = 3, mode 1 ADE (2 + 2.5) / 2 = 2.25
    #          mode 0 FDE (5 + 1) / 2 = 3, mode 1 FDE (4 + 2.5) / 2 = 3.25
    ade = M.min_joint_ade(pred, gt, mask)
    assert ade.dtype == dtype
    _close(ade, [2.25, 1.0, NAN])
    _close(M.min_joint_fde(pred, gt, mask), [3.0, 1.0, NAN])


@pytest.mark.parametrize("dtype", DTYPES)
def test_single_mode(dtype: torch.dtype) -> None:
    pred, gt, mask = _displacement_case(dtype)
    _close(M.min_joint_ade(pred[:, :1], gt, mask), [3.0, 1.0, NAN])
    _close(M.min_joint_fde(pred[:, 1:], gt, mask), [3.25, 2.0, NAN])
    _close(M.min_ade(pred[:, 1:], gt, mask), [2.25, 2.0, NAN])


@pytest.mark.parametrize("dtype", DTYPES)
def test_marginal_errors(dtype: torch.dtype) -> None:
    pred, gt, mask = _displacement_case(dtype)
    # scene 0: agent 0 picks mode 1 (ADE 2, FDE 4), agent 1 mode 0 (ADE 1, FDE 1)
    _close(M.min_ade(pred, gt, mask), [1.5, 1.0, NAN])
    _close(M.min_fde(pred, gt, mask), [2.5, 1.0, NAN])
    # agent 0 ends 4 m off (> 2 m): missed; agent 1 ends 1 m off
    _close(M.miss_rate(pred, gt, mask), [0.5, 0.0, NAN])
    _close(M.miss_rate(pred, gt, mask, threshold=0.5), [1.0, 1.0, NAN])


@pytest.mark.parametrize("dtype", DTYPES)
def test_brier_min_fde_joint_and_marginal_probs(dtype: torch.dtype) -> None:
    pred, gt, mask = _displacement_case(dtype)
    joint = torch.tensor([[0.8, 0.2]] * 3, dtype=dtype)
    # scene 0: agent 0 best mode 1: 4 + 0.8² = 4.64; agent 1 best mode 0: 1 + 0.2² = 1.04
    # scene 1: agent 1 best mode 0: 1 + 0.04
    _close(M.brier_min_fde(pred, gt, joint, mask), [2.84, 1.04, NAN])
    marginal = torch.tensor([[0.5, 0.5], [0.1, 0.9], [0.5, 0.5]], dtype=dtype).expand(3, 3, 2)
    # agent 0: 4 + 0.25; agent 1: 1 + 0.81
    _close(M.brier_min_fde(pred, gt, marginal, mask), [3.03, 1.81, NAN])
    with pytest.raises(ValueError, match="probs"):
        M.brier_min_fde(pred, gt, joint[:, :1], mask)


def test_shape_errors_name_the_argument() -> None:
    pred, gt, mask = _displacement_case(torch.float32)
    with pytest.raises(ValueError, match="gt"):
        M.min_joint_ade(pred, gt[:, :2], mask)
    with pytest.raises(ValueError, match="mask"):
        M.min_joint_fde(pred, gt, mask.float())
    with pytest.raises(ValueError, match="pred"):
        M.min_ade(pred[..., 0], gt, mask)


def test_miss_thresholds() -> None:
    lateral, longitudinal = M.miss_thresholds(torch.tensor([0.5, 1.0, 1.4, 6.2, 11.0, 12.0]))
    _close(lateral, [1.0] * 6)
    _close(longitudinal, [1.0, 1.0, 1.0, 1.5, 2.0, 2.0])


NORTH = math.pi / 2


@pytest.mark.parametrize(
    ("speed", "heading", "offset", "missed"),
    [
        (1.0, NORTH, (0.0, 0.9), False),
        (1.0, NORTH, (0.0, -1.2), True),  # longitudinal 1.2 > 1
        (6.2, NORTH, (0.0, 1.4), False),
        (6.2, NORTH, (0.0, -1.6), True),  # longitudinal 1.6 > 1.5
        (12.0, NORTH, (0.0, 1.9), False),
        (12.0, NORTH, (0.0, 2.1), True),  # longitudinal 2.1 > 2
        (12.0, NORTH, (1.1, 0.0), True),  # lateral 1.1 > 1
        (12.0, NORTH, (-0.9, 1.8), False),
        (12.0, 0.0, (0.0, 1.5), True),  # heading east: (0, 1.5) is lateral
        (12.0, 0.0, (1.5, 0.0), False),
        (6.2, -3 * math.pi / 4, (1.0, 1.0), False),  # 1.41 m straight behind, within 1.5 m
    ],
)
def test_min_joint_mr_thresholds(
    speed: float, heading: float, offset: tuple[float, float], missed: bool
) -> None:
    gt = torch.tensor([[[[5.0, -2.0]]]])  # [B=1, N=1, F=1, 2]
    pred = (gt + torch.tensor(offset)).unsqueeze(1)  # [1, K=1, 1, 1, 2]
    mr = M.min_joint_mr(
        pred, gt, torch.tensor([[heading]]), torch.tensor([[speed]]), torch.tensor([[True]])
    )
    _close(mr, [1.0 if missed else 0.0])


def test_min_joint_mr_min_over_modes_ignores_padding() -> None:
    # agents 0 (heading east, 12 m/s) and 1 (heading north, 1 m/s) scored, agent 2 padding.
    gt = torch.zeros(1, 3, 1, 2)
    heading = torch.tensor([[0.0, NORTH, 0.0]])
    speed = torch.tensor([[12.0, 1.0, 0.0]])
    pred = torch.zeros(1, 2, 3, 1, 2)
    pred[0, 0, :, 0] = torch.tensor([1.5, 0.0])  # agent 0: longitudinal 1.5 ok; agent 1 lateral
    pred[0, 1, :, 0] = torch.tensor([3.0, 0.0])  # both missed
    pred[0, :, 2] = NAN
    mask = torch.tensor([[True, True, False]])
    _close(M.min_joint_mr(pred, gt, heading, speed, mask), [0.5])
    _close(M.min_joint_mr(pred[:, 1:], gt, heading, speed, mask), [1.0])


def test_travel_heading_holds_through_stops() -> None:
    pred = torch.tensor([[1.0, 0.0], [1.0, 0.01], [1.0, 1.0]]).reshape(1, 1, 1, 3, 2)
    start = torch.zeros(1, 1, 2)
    _close(M.travel_heading(pred, start).flatten(), [0.0, 0.0, NORTH])
    _close(M.travel_heading(pred).flatten(), [NORTH, NORTH, NORTH])
    _close(M.travel_heading(pred, start_heading=torch.tensor([[0.3]])).flatten(), [0.3, 0.3, NORTH])
    still = torch.ones(1, 1, 1, 3, 2)
    _close(M.travel_heading(still).flatten(), [0.0, 0.0, 0.0])


def test_vehicle_circles() -> None:
    fraction, valid = M.vehicle_circles(torch.tensor([[3.9, 7.0, 9.0]]))
    assert valid.tolist() == [
        [
            [True, True, False, False, False],
            [True, True, True, False, False],
            [True, True, True, True, True],
        ]
    ]
    _close(fraction[0, 0, :2], [-0.5, 0.5])
    _close(fraction[0, 1, :3], [-0.5, 0.0, 0.5])
    _close(fraction[0, 2], [-0.5, -0.25, 0.0, 0.25, 0.5])


def _two_cars(
    first: tuple[float, float], second: tuple[float, float], velocity: tuple[float, float]
) -> torch.Tensor:
    """Two cars starting at ``first`` / ``second``, driving at ``velocity`` for F = 3 frames:
    ``[N = 2, F = 3, 2]``."""
    steps = torch.arange(1, 4, dtype=torch.float32)[:, None] * 0.1 * torch.tensor(velocity)
    return torch.stack([torch.tensor(first) + steps, torch.tensor(second) + steps])


# Cars 4.5 m x 2 m: 3 circles at -1.25, 0, +1.25 m along the heading; they collide when two
# centres are closer than (2 + 2) / sqrt(3.8) = 2.052 m.
@pytest.mark.parametrize(
    ("second", "velocity", "collides"),
    [
        ((0.0, 2.0), (10.0, 0.0), True),  # side by side, 2.0 m apart
        ((0.0, 2.1), (10.0, 0.0), False),  # side by side, 2.1 m apart
        ((4.5, 0.0), (10.0, 0.0), True),  # nose to tail: circles 4.5 - 2.5 = 2.0 m apart
        ((4.6, 0.0), (10.0, 0.0), False),  # 2.1 m apart
        ((4.5, 0.0), (0.0, 10.0), False),  # driving north: side by side 4.5 m apart
        ((0.0, 4.5), (0.0, 10.0), True),  # driving north: nose to tail
    ],
)
def test_two_boxes_by_the_circle_rule(
    second: tuple[float, float], velocity: tuple[float, float], collides: bool
) -> None:
    cars = _two_cars((0.0, 0.0), second, velocity)
    ghost = cars[:1]  # padding on top of car 0, must be ignored
    pred = torch.cat([cars, ghost]).unsqueeze(0).unsqueeze(0)  # [1, 1, 3, 3, 2]
    length = torch.tensor([[4.5, 4.5, 4.5]])
    width = torch.tensor([[2.0, 2.0, 2.0]])
    mask = torch.tensor([[True, True, False]])
    assert M.mode_collisions(pred, length, width, mask).tolist() == [[collides]]
    _close(M.cross_collision_rate(pred, length, width, mask), [float(collides)])


def test_cross_collision_rate_over_modes() -> None:
    crash = _two_cars((0.0, 0.0), (0.0, 1.0), (10.0, 0.0))
    apart = _two_cars((0.0, 0.0), (0.0, 10.0), (10.0, 0.0))
    pred = torch.stack([crash, apart, apart, crash]).unsqueeze(0).expand(3, 4, 2, 3, 2)
    length = torch.full((3, 2), 4.5)
    width = torch.full((3, 2), 2.0)
    mask = torch.tensor([[True, True], [True, False], [False, False]])
    # scene 0: 2 of 4 modes collide; scene 1: a single agent never collides; scene 2: none
    _close(M.cross_collision_rate(pred, length, width, mask), [0.5, 0.0, NAN])


def test_consistent_min_joint_mr() -> None:
    crash = _two_cars((0.0, 0.0), (0.0, 1.0), (10.0, 0.0))
    apart = _two_cars((0.0, 0.0), (0.0, 10.0), (10.0, 0.0))
    gt = crash.unsqueeze(0)  # [1, 2, 3, 2]: the logged future is the crash
    far = apart.clone()
    far[0] += torch.tensor([0.0, 5.0])  # agent 0 now 5 m off laterally, agent 1 9 m
    pred = torch.stack([crash, apart, far]).unsqueeze(0)  # [1, 3, 2, 3, 2]
    heading, speed = torch.zeros(1, 2), torch.full((1, 2), 10.0)
    length, width = torch.full((1, 2), 4.5), torch.full((1, 2), 2.0)
    mask = torch.tensor([[True, True]])
    # mode 0 collides (MR 0), mode 1 misses agent 1 (9 m lateral): 0.5, mode 2 misses both: 1
    _close(M.min_joint_mr(pred, gt, heading, speed, mask), [0.0])
    _close(M.consistent_min_joint_mr(pred, gt, heading, speed, length, width, mask), [0.5])
    every_crash = crash.expand(1, 2, 2, 3, 2)
    _close(M.consistent_min_joint_mr(every_crash, gt, heading, speed, length, width, mask), [1.0])


def test_stability_hand_case() -> None:
    # K = 2, N = 2 (agent 1 padding), F = 2: one overlapping frame, prev frame 1 vs cur frame 0.
    prev = torch.zeros(1, 2, 2, 2, 2)
    cur = torch.zeros(1, 2, 2, 2, 2)
    prev[0, 0, 0, 1] = torch.tensor([0.0, 0.0])
    prev[0, 1, 0, 1] = torch.tensor([10.0, 0.0])
    cur[0, 0, 0, 0] = torch.tensor([10.0, 1.0])
    cur[0, 1, 0, 0] = torch.tensor([0.0, 2.0])
    prev[0, :, 1] = NAN
    mask = torch.tensor([[True, False]])
    # costs: (0,0) sqrt(101), (0,1) 2, (1,0) 1, (1,1) sqrt(104): matched 0<->1, 1<->0: 2 + 1
    _close(M.prediction_stability(prev, cur, mask), [3.0])


def test_stability_of_a_mode_permuted_continuation_is_zero() -> None:
    generator = torch.Generator().manual_seed(0)
    prev = torch.randn(3, 6, 4, 30, 2, generator=generator, dtype=torch.float64)
    permutation = torch.tensor([3, 0, 5, 1, 4, 2])
    cur = torch.randn(3, 6, 4, 30, 2, generator=generator, dtype=torch.float64)
    cur[:, permutation, :, :-1] = prev[:, :, :, 1:]
    mask = torch.tensor([[True] * 4, [True, False, True, False], [False] * 4])
    _close(M.prediction_stability(prev, cur, mask), [0.0, 0.0, NAN], tol=1e-12)
    # unshifted, the same tensors are not a continuation
    assert (M.prediction_stability(prev, prev, mask)[:2] > 1.0).all()


def test_stability_sums_over_matched_modes() -> None:
    prev = torch.zeros(1, 3, 1, 5, 2)
    prev[0, :, 0, :, 0] = torch.tensor([0.0, 50.0, 100.0])[:, None]  # three far-apart modes
    cur = prev.clone()
    cur[..., 1] += 0.5  # every mode moved 0.5 m: the best matching is the identity
    _close(M.prediction_stability(prev, cur, torch.tensor([[True]])), [1.5])


def _brute_force_collisions(
    pred: torch.Tensor, length: torch.Tensor, width: torch.Tensor, mask: torch.Tensor
) -> list[list[bool]]:
    """Every circle of every pair of agents at every frame, one at a time."""
    b, k, n, f, _ = pred.shape
    heading, points = M.travel_heading(pred).tolist(), pred.tolist()
    lengths, widths, scored = length.tolist(), width.tolist(), mask.tolist()

    def circles(s: int, mode: int, a: int, frame: int) -> list[tuple[float, float]]:
        count = 2 if lengths[s][a] < 4 else 3 if lengths[s][a] < 8 else 5
        spread = lengths[s][a] - widths[s][a]
        x, y = points[s][mode][a][frame]
        angle = heading[s][mode][a][frame]
        along = [spread * (m / (count - 1) - 0.5) for m in range(count)]
        return [(x + d * math.cos(angle), y + d * math.sin(angle)) for d in along]

    result = [[False] * k for _ in range(b)]
    for s, mode, i, j, frame in itertools.product(range(b), range(k), range(n), range(n), range(f)):
        if i == j or not (scored[s][i] and scored[s][j]):
            continue
        limit = (widths[s][i] + widths[s][j]) / math.sqrt(3.8)
        first, second = circles(s, mode, i, frame), circles(s, mode, j, frame)
        if any(math.dist(p, q) < limit for p in first for q in second):
            result[s][mode] = True
    return result


@pytest.mark.parametrize("seed", range(4))
def test_mode_collisions_match_a_brute_force_check(seed: int) -> None:
    generator = torch.Generator().manual_seed(seed)
    b, k, n, f = 3, 4, 5, 6
    start = torch.rand(b, 1, n, 1, 2, generator=generator) * 40.0
    velocity = torch.randn(b, k, n, 1, 2, generator=generator) * 8.0
    pred = start + velocity * torch.arange(1, f + 1)[:, None] * 0.1
    length = torch.rand(b, n, generator=generator) * 10.0 + 1.0
    width = torch.rand(b, n, generator=generator) * 1.5 + 1.0
    mask = torch.rand(b, n, generator=generator) < 0.8
    expected = _brute_force_collisions(pred, length, width, mask)
    assert M.mode_collisions(pred, length, width, mask).tolist() == expected
    flat = [v for row in expected for v in row]
    assert any(flat) and not all(flat)  # the case exercises both outcomes


@pytest.mark.parametrize("angle", [0.4, 2.5, -1.3])
def test_metrics_are_invariant_to_rotating_and_translating_the_scene(angle: float) -> None:
    generator = torch.Generator().manual_seed(7)
    b, k, n, f = 2, 3, 4, 8
    start = torch.rand(b, n, 2, generator=generator, dtype=torch.float64) * 30.0
    velocity = torch.randn(b, k, n, 1, 2, generator=generator, dtype=torch.float64) * 6.0
    steps = torch.arange(1, f + 1, dtype=torch.float64)[:, None] * 0.1
    pred = start[:, None, :, None] + velocity * steps
    gt = pred[:, 0] + torch.randn(b, n, f, 2, generator=generator, dtype=torch.float64)
    heading = torch.rand(b, n, generator=generator, dtype=torch.float64) * 6.0 - 3.0
    speed = torch.rand(b, n, generator=generator, dtype=torch.float64) * 14.0
    length = torch.rand(b, n, generator=generator, dtype=torch.float64) * 6.0 + 3.0
    width = torch.full((b, n), 1.9, dtype=torch.float64)
    mask = torch.tensor([[True, True, True, False], [True, False, True, True]])
    cos, sin = math.cos(angle), math.sin(angle)
    rotation = torch.tensor([[cos, -sin], [sin, cos]], dtype=torch.float64)
    shift = torch.tensor([100.0, -40.0], dtype=torch.float64)

    def moved(x: torch.Tensor) -> torch.Tensor:
        return x @ rotation.T + shift

    def figures(p: torch.Tensor, g: torch.Tensor, h: torch.Tensor) -> list[torch.Tensor]:
        return [
            M.min_joint_mr(p, g, h, speed, mask),
            M.consistent_min_joint_mr(p, g, h, speed, length, width, mask),
            M.mode_collisions(p, length, width, mask).double(),
            M.prediction_stability(p, p.roll(1, dims=1), mask),
            M.min_joint_ade(p, g, mask),
        ]

    before = figures(pred, gt, heading)
    after = figures(moved(pred), moved(gt), heading + angle)
    for x, y in zip(before, after, strict=True):
        torch.testing.assert_close(x, y, atol=1e-9, rtol=0)
    assert before[2].any() and not before[2].all()


def test_mode_spread() -> None:
    # Agent 0: endpoints (0, 0), (3, 4), (6, 8): pairs 5, 10, 5 -> mean 20 / 3.
    # Agent 1: all three equal -> 0. Agent 2: padding (NaN, not read). Scene 1: nobody scored.
    pred = torch.zeros(2, 3, 3, 2, 2)
    pred[0, 1, 0, -1] = torch.tensor([3.0, 4.0])
    pred[0, 2, 0, -1] = torch.tensor([6.0, 8.0])
    pred[0, 1, 0, 0] = 100.0  # not the endpoint: not read
    pred[:, :, 2] = NAN
    mask = torch.tensor([[True, True, False], [False, False, False]])
    _close(M.mode_spread(pred, mask), [(20 / 3) / 2, NAN])
    _close(M.mode_spread(pred[:, :1], mask), [0.0, NAN])


def test_top_mode_calibration() -> None:
    # Scene 0: mode 1 ends on the ground truth, mode 0 1 m off; the top probability (0.7) is
    # mode 1's -> hit. Scene 1: the same trajectories, the top mode is mode 0 -> miss.
    pred = torch.zeros(3, 2, 1, 2, 2)
    pred[:, 0, 0, -1] = torch.tensor([1.0, 0.0])
    gt = torch.zeros(3, 1, 2, 2)
    probs = torch.tensor([[0.3, 0.7], [0.6, 0.4], [0.5, 0.5]])
    mask = torch.tensor([[True], [True], [False]])
    out = M.top_mode_calibration(pred, gt, probs, mask)
    _close(out[:, 0], [0.7, 0.6, NAN])
    _close(out[:, 1], [1.0, 0.0, NAN])


def test_expected_calibration_error() -> None:
    # Bins of 0.1: 0.75 and 0.72 share bin 7 (accuracy 1/2, confidence 0.735), 0.95 is alone
    # in bin 9 and right; 1.0 goes to the last bin too. ECE = (2 |0.5 - 0.735| + 2 |1 - 0.975|)/4.
    conf = torch.tensor([0.75, 0.72, 0.95, 1.0])
    correct = torch.tensor([1.0, 0.0, 1.0, 1.0])
    expected = (2 * abs(0.5 - 0.735) + 2 * abs(1.0 - 0.975)) / 4
    assert math.isclose(float(M.expected_calibration_error(conf, correct)), expected, rel_tol=1e-6)
    assert float(M.expected_calibration_error(torch.full((3,), 0.55), torch.zeros(3))) == (
        pytest.approx(0.55)
    )
    assert math.isnan(float(M.expected_calibration_error(torch.zeros(0), torch.zeros(0))))
