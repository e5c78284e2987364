"""joint_metrics / stability on scene batches, and the MetricAccumulator."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from prediction import metrics as M
from prediction.baselines import constant_velocity
from prediction.evaluation import (
    JOINT_METRICS,
    QUALITY_METRICS,
    MetricAccumulator,
    evaluate,
    forecast_quality,
    joint_metrics,
    scored_agents,
    stability,
)
from prediction.synthetic import random_batch

NAN = float("nan")
FRAMES = 40


def _batch() -> TensorDict:
    """B = 3 scenes, N = 4 agent slots, 40 frames; cars 4.5 x 2 m driving east at 10 m/s on
    lanes 40 m apart (so no constant-velocity mode collides).

    Scene 0: agents 0, 1 scored; agent 2 is the ``interest`` agent (predicted, not scored); it
      stands still while its logged velocity says 10 m/s. Agent 3 is padding.
    Scene 1: agent 1 scored; agent 0 predicted but stops after frame 20 and is not observed
      at frame 39 (so not scored at the last history step, scored at step 0).
    Scene 2: agent 0 real but not predicted: no scored agent.
    """
    b, n = 3, 4
    time = torch.arange(FRAMES, dtype=torch.float32) * 0.1
    lane_y = torch.tensor([0.0, 40.0, 80.0, 120.0])
    position = torch.zeros(b, n, FRAMES, 2)
    position[..., 0] = 10.0 * time - 5.0
    position[..., 1] = lane_y[None, :, None]
    velocity = torch.zeros(b, n, FRAMES, 2)
    velocity[..., 0] = 10.0
    valid = torch.ones(b, n, FRAMES, dtype=torch.bool)
    mask = torch.tensor([[1, 1, 1, 0], [1, 1, 0, 0], [1, 0, 0, 0]], dtype=torch.bool)
    predict = torch.tensor([[1, 1, 1, 0], [1, 1, 0, 0], [0, 0, 0, 0]], dtype=torch.bool)
    interest = torch.zeros(b, n, dtype=torch.bool)
    interest[0, 2] = True
    position[0, 2] = position[0, 2, :1]
    position[1, 0, 21:] = position[1, 0, 20]
    velocity[1, 0, 21:] = 0.0
    valid[1, 0, 39] = False
    valid &= mask[..., None]
    position = torch.where(valid[..., None], position, torch.zeros(()))
    velocity = torch.where(valid[..., None], velocity, torch.zeros(()))
    index = torch.arange(10)[:, None] + 1 + torch.arange(30)[None, :]  # [T, F]
    agent = {
        "position": position,
        "velocity": velocity,
        "heading": torch.zeros(b, n, FRAMES),
        "valid": valid,
        "length": torch.full((b, n), 4.5) * mask,
        "width": torch.full((b, n), 2.0) * mask,
        "mask": mask,
        "predict": predict,
        "interest": interest,
        "target": position[:, :, index],
        "target_valid": valid[:, :, index],
    }
    return TensorDict({"agent": TensorDict(agent, batch_size=[b, n])}, batch_size=[b])


def _close(actual: torch.Tensor, expected: list[float], tol: float = 1e-4) -> None:
    torch.testing.assert_close(
        actual, torch.tensor(expected, dtype=actual.dtype), atol=tol, rtol=0, equal_nan=True
    )


def test_scored_agents() -> None:
    batch = _batch()
    assert scored_agents(batch, 9).tolist() == [
        [True, True, False, False],
        [False, True, False, False],
        [False] * 4,
    ]
    assert scored_agents(batch, 0)[1].tolist() == [True, True, False, False]


def test_metrics_need_targets() -> None:
    batch = _batch()
    out = constant_velocity(batch)
    del batch["agent", "target_valid"]
    with pytest.raises(ValueError, match="target_valid"):
        joint_metrics(out["trajectory"], out["logits"], batch)


def test_constant_velocity_on_straight_cars() -> None:
    batch = _batch()
    out = constant_velocity(batch)
    values = joint_metrics(out["trajectory"], out["logits"], batch)
    assert tuple(values) == JOINT_METRICS
    for name in (name for name in JOINT_METRICS if name != "brier_min_fde"):
        _close(values[name], [0.0, 0.0, NAN])
    _close(values["brier_min_fde"], [0.36, 0.36, NAN])  # (1 - 0.4)² for the factor-1 mode


def test_step_selects_the_history_step() -> None:
    batch = _batch()
    out = constant_velocity(batch)
    values = joint_metrics(out["trajectory"], out["logits"], batch, step=0)
    # scene 1, step 0: agent 0 stops after frame 20; mode 0 overshoots by 1 .. 10 m at frames
    # 21 .. 30: ADE 55 / 30, agent 1 exact: joint (55 / 30) / 2. FDE: (10 + 0) / 2 = 5 (mode 1,
    # 0.7 x the speed, ties: agent 0 ends 1 m ahead, agent 1 9 m behind).
    _close(values["min_joint_ade"], [0.0, 55 / 60, NAN])
    _close(values["min_joint_fde"], [0.0, 5.0, NAN])
    with pytest.raises(ValueError, match="step"):
        joint_metrics(out["trajectory"], out["logits"], batch, step=10)


def test_miss_rate_frame_uses_the_last_target_heading_and_speed() -> None:
    batch = _batch()
    batch["agent", "heading"][0, 1, 39] = math.pi / 2  # agent 1 faces north at the last frame
    target = batch["agent", "target"].permute(0, 2, 1, 3, 4)  # [B, T, N, F, 2]
    offsets = torch.tensor([[1.5, 0.0], [3.0, 0.0]])  # per mode, east
    trajectory = target[:, :, None] + offsets[None, None, :, None, None, :]  # [B, T, K=2, N, F, 2]
    trajectory[0, :, :, 2:] = NAN  # the interest agent and padding are never read
    logits = torch.zeros(3, 10, 2)
    values = joint_metrics(trajectory, logits, batch)
    _close(values["min_joint_ade"], [1.5, 1.5, NAN])
    # 10 m/s: longitudinal threshold 1 + 8.6 / 9.6 = 1.896 m. Mode 0: agent 0 1.5 m ahead, fine;
    # agent 1 (north) 1.5 m lateral, missed. Mode 1: 3 m, both missed.
    _close(values["min_joint_mr"], [0.5, 0.0, NAN])
    _close(values["consistent_min_joint_mr"], [0.5, 0.0, NAN])
    _close(values["miss_rate"], [0.0, 0.0, NAN])
    _close(values["brier_min_fde"], [1.75, 1.75, NAN])  # 1.5 + (1 - 0.5)²
    marginal = torch.zeros(3, 10, 4, 2)
    marginal[..., 0] = 10.0  # every agent all but sure of mode 0
    marginal_values = joint_metrics(trajectory, marginal, batch)
    _close(marginal_values["brier_min_fde"], [1.5, 1.5, NAN], tol=1e-3)


def test_collisions_read_sizes_from_the_batch() -> None:
    batch = _batch()
    batch["agent", "position"][0, 1, :, 1] = 1.9  # agent 1 drives 1.9 m left of agent 0
    batch["agent", "target"][0, 1, ..., 1] = 1.9
    target = batch["agent", "target"].permute(0, 2, 1, 3, 4)  # [B, T, N, F, 2]
    trajectory = target[:, :, None]  # K = 1: the logged future
    logits = torch.zeros(3, 10, 1)
    _close(joint_metrics(trajectory, logits, batch)["cross_collision_rate"], [1.0, 0.0, NAN])
    batch["agent", "width"][0] = 1.8  # (1.8 + 1.8) / sqrt(3.8) = 1.85 m < 1.9 m
    _close(joint_metrics(trajectory, logits, batch)["cross_collision_rate"], [0.0, 0.0, NAN])


def test_stability_of_consistent_forecasts() -> None:
    batch = _batch()
    target = batch["agent", "target"].permute(0, 2, 1, 3, 4)
    far = torch.tensor([100.0, 0.0])
    trajectory = torch.stack([target, target + far], dim=2)  # [B, T, K=2, N, F, 2]
    _close(stability(trajectory, batch), [0.0, 0.0, NAN])
    shaken = trajectory.clone()
    shaken[:, 1::2, ..., 1] += 0.5  # odd steps 0.5 m to the left: each pair costs 2 x 0.5 m
    shaken[0, :, :, 2] += torch.randn(10, 2, 30, 2)  # the interest agent is not compared
    _close(stability(shaken, batch), [1.0, 1.0, NAN])


def test_constant_velocity_on_synthetic_scenes_matches_a_direct_computation() -> None:
    rng = np.random.default_rng(3)
    batch = random_batch(rng, batch_size=3, num_agents=(3, 6))
    out = constant_velocity(batch, num_modes=1)
    values = joint_metrics(out["trajectory"], out["logits"], batch, step=4)
    agent = batch["agent"]
    for b in range(3):
        errors = []
        for n in range(agent.batch_size[1]):
            if not (agent["predict"][b, n] and agent["mask"][b, n]):
                continue
            guess = agent["position"][b, n, 4] + 3.0 * agent["velocity"][b, n, 4]
            errors.append(float(torch.linalg.vector_norm(guess - agent["position"][b, n, 34])))
        assert errors  # agent 0 of every synthetic scene is predicted
        assert math.isclose(float(values["min_joint_fde"][b]), float(np.mean(errors)), rel_tol=1e-4)


def test_evaluate_averages_over_scored_scenes() -> None:
    batch = _batch()
    means = evaluate(constant_velocity, [batch, batch[:1]], step=0, progress=False)
    assert set(means) == {*JOINT_METRICS, "stability", *QUALITY_METRICS}
    # scenes 0 and 1 of the first batch, scene 0 again; scene 2 has no scored agent
    assert math.isclose(means["min_joint_ade"], (0.0 + 55 / 60 + 0.0) / 3, rel_tol=1e-5)
    # scene 1: agent 0's best endpoint is mode 1's (1 m, prior 0.15): (1 + 0.85² + 0.36) / 2
    brier_scene_1 = (1.0 + 0.85**2 + 0.36) / 2
    assert math.isclose(means["brier_min_fde"], (0.36 + brier_scene_1 + 0.36) / 3, rel_tol=1e-5)


def test_stability_of_the_speed_factor_modes() -> None:
    # From one step to the next the 0.7 and 1.3 modes of a 10 m/s car move 0.3 x 1 m apart,
    # the factor-1 mode not at all: 0 + 0.3 + 0.3 per pair.
    means = evaluate(lambda b: constant_velocity(b, num_modes=3), [_batch()], progress=False)
    assert math.isclose(means["stability"], 0.6, rel_tol=1e-4)


def test_accumulator_skips_nan_and_reduces() -> None:
    acc = MetricAccumulator()
    acc.update({"a": torch.tensor([1.0, NAN, 3.0]), "b": torch.tensor([NAN])})
    acc.update({"a": torch.tensor([5.0], dtype=torch.float64), "b": torch.tensor([NAN])})
    means = acc.compute()
    assert means["a"] == 3.0
    assert math.isnan(means["b"])
    seen: list[torch.Tensor] = []

    def other_rank(totals: torch.Tensor) -> torch.Tensor:
        seen.append(totals.clone())
        return totals + torch.tensor([[10.0, 4.0], [1.0, 2.0]], dtype=torch.float64)

    reduced = MetricAccumulator(reduce=other_rank)
    reduced.update({"b": torch.tensor([NAN]), "a": torch.tensor([1.0, 3.0, 5.0])})
    assert reduced.compute() == {"a": (9.0 + 10.0) / 4.0, "b": 2.0}
    assert seen[0].tolist() == [[9.0, 0.0], [3.0, 0.0]]
    assert seen[0].dtype == torch.float64 and seen[0].device == torch.device("cpu")
    acc.reset()
    assert acc.compute() == {}


def test_quality_of_the_speed_factor_modes() -> None:
    # Three modes of a 10 m/s car over 3 s: endpoints 30 m, 21 m and 39 m ahead, pairwise
    # 9, 9 and 18 m apart: mean spread 12 m. The priors (0.40, 0.15, 0.15) renormalised give
    # the top mode 0.4 / 0.7; it is the factor-1 mode, the best one: accuracy 1.
    means = evaluate(lambda b: constant_velocity(b, num_modes=3), [_batch()], progress=False)
    assert math.isclose(means["mode_spread"], 12.0, rel_tol=1e-4)
    assert math.isclose(means["top_probability"], 0.4 / 0.7, rel_tol=1e-5)
    assert means["top_accuracy"] == 1.0
    assert math.isclose(means["calibration_error"], 1.0 - 0.4 / 0.7, rel_tol=1e-5)


def test_calibration_error_of_the_evaluation_equals_the_direct_one() -> None:
    """The per-bin entries summed by summarize give expected_calibration_error over the scenes,
    for batches split anyhow."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    batches = [random_batch(rng, batch_size=4) for _ in range(3)]
    outputs = []
    for batch in batches:
        cv = constant_velocity(batch)
        logits = torch.randn(cv["logits"].shape) * 2.0
        outputs.append({"trajectory": cv["trajectory"], "logits": logits})
    forecasts = iter(outputs)
    means = evaluate(lambda _: next(forecasts), batches, progress=False)
    confidence, correct = [], []
    for batch, out in zip(batches, outputs, strict=True):
        quality = forecast_quality(out["trajectory"], out["logits"], batch)
        keep = ~quality["top_probability"].isnan()
        confidence.append(quality["top_probability"][keep])
        correct.append(quality["top_accuracy"][keep])
    direct = M.expected_calibration_error(torch.cat(confidence), torch.cat(correct))
    assert torch.cat(confidence).numel() >= 6
    assert math.isclose(means["calibration_error"], float(direct), rel_tol=1e-6)


def test_quality_is_nan_for_marginal_scores() -> None:
    batch = _batch()
    cv = constant_velocity(batch, num_modes=2)
    n = batch["agent", "mask"].shape[1]
    logits = cv["logits"].unsqueeze(2).expand(-1, -1, n, -1)
    quality = forecast_quality(cv["trajectory"], logits, batch)
    assert quality["top_probability"].isnan().all()
    assert not quality["mode_spread"][:2].isnan().any()
