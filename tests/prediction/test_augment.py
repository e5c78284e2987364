"""Horizontal flip, lane occlusion and TrainAugment."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from prediction.augment import TrainAugment, horizontal_flip, lane_occlusion
from prediction.batch import RELATION_LEFT, RELATION_RIGHT, RELATION_SUCCESSOR
from prediction.data import collate_scenes, scene_to_sample
from prediction.synthetic import random_batch, random_lane_graph, random_scene


def _wrap(angle: torch.Tensor) -> torch.Tensor:
    return torch.atan2(torch.sin(angle), torch.cos(angle))


def _equal(a: TensorDict, b: TensorDict) -> bool:
    return all(torch.equal(a[k], b[k]) for k in a.keys(True, True)) and set(
        a.keys(True, True)
    ) == set(b.keys(True, True))


@pytest.fixture(scope="module")
def sample() -> TensorDict:
    rng = np.random.default_rng(5)
    return scene_to_sample(random_scene(rng, 6, lane_graph=random_lane_graph(rng, num_lanes=3)))


def test_flip_twice_is_identity_and_input_untouched(sample: TensorDict) -> None:
    before = sample.clone()
    flipped = horizontal_flip(sample)
    assert _equal(sample, before)
    assert not torch.equal(flipped["agent", "position"], sample["agent", "position"])
    assert _equal(horizontal_flip(flipped), sample)
    batch = random_batch(np.random.default_rng(0), 3, (2, 5))
    assert _equal(horizontal_flip(horizontal_flip(batch)), batch)


def test_flip_mirrors_y_and_negates_headings(sample: TensorDict) -> None:
    flipped = horizontal_flip(sample)
    for group, key in [
        ("agent", "position"),
        ("agent", "velocity"),
        ("agent", "target"),
        ("lane", "position"),
        ("lane", "points"),
    ]:
        torch.testing.assert_close(flipped[group, key][..., 0], sample[group, key][..., 0])
        torch.testing.assert_close(flipped[group, key][..., 1], -sample[group, key][..., 1])
    # mirrored, the left bound is on the right of the driving direction: the bounds swap
    for key, other in (("left_bound", "right_bound"), ("right_bound", "left_bound")):
        torch.testing.assert_close(flipped["lane", key][..., 0], sample["lane", other][..., 0])
        torch.testing.assert_close(flipped["lane", key][..., 1], -sample["lane", other][..., 1])
    torch.testing.assert_close(flipped["agent", "heading"], -sample["agent", "heading"])
    torch.testing.assert_close(flipped["lane", "heading"], -sample["lane", "heading"])
    torch.testing.assert_close(flipped["origin"], sample["origin"])
    assert torch.equal(flipped["agent", "valid"], sample["agent", "valid"])


def test_flip_negates_relative_angles_and_keeps_distances(sample: TensorDict) -> None:
    flipped = horizontal_flip(sample)
    t = 9
    valid = sample["agent", "valid"][:, t]
    pos_a, pos_b = sample["agent", "position"][valid, t], flipped["agent", "position"][valid, t]
    torch.testing.assert_close(torch.cdist(pos_a, pos_a), torch.cdist(pos_b, pos_b))
    lanes_a = sample["lane", "points"].reshape(-1, 2)
    lanes_b = flipped["lane", "points"].reshape(-1, 2)
    torch.testing.assert_close(torch.cdist(pos_a, lanes_a), torch.cdist(pos_b, lanes_b))

    def relative(td: TensorDict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        head = td["agent", "heading"][valid, t]
        pos = td["agent", "position"][valid, t]
        vel = td["agent", "velocity"][valid, t]
        rel_heading = _wrap(head[None, :] - head[:, None])  # [i, j]: j's heading in i's frame
        diff = pos[None, :] - pos[:, None]
        direction = _wrap(torch.atan2(diff[..., 1], diff[..., 0]) - head[:, None])
        vel_angle = _wrap(torch.atan2(vel[:, 1], vel[:, 0]) - head)  # velocity in own frame
        return rel_heading, direction, vel_angle

    for before, after in zip(relative(sample), relative(flipped), strict=True):
        off_pi = (before.abs() - math.pi).abs() > 1e-4  # +-pi is its own negation
        torch.testing.assert_close(after[off_pi], -before[off_pi], atol=1e-4, rtol=0)


def test_flip_swaps_left_and_right() -> None:
    rng = np.random.default_rng(1)
    graph = random_lane_graph(rng, num_lanes=2, num_segments=1, curvature=0.0)
    sample = scene_to_sample(random_scene(rng, 3, lane_graph=graph), lane_radius=None)
    # lanelets 1000 (right lane) and 1100 (left lane)
    assert sample["lane", "relation"].tolist() == [[0, RELATION_LEFT], [RELATION_RIGHT, 0]]
    flipped = horizontal_flip(sample)
    assert flipped["lane", "relation"].tolist() == [[0, RELATION_RIGHT], [RELATION_LEFT, 0]]


def _lane_sample(num_lanes: int) -> TensorDict:
    rng = np.random.default_rng(num_lanes)
    graph = random_lane_graph(rng, num_lanes=1, num_segments=num_lanes, segment_length=5.0)
    return scene_to_sample(random_scene(rng, 2, lane_graph=graph), lane_radius=None)


@pytest.mark.parametrize(
    ("num_lanes", "ratio", "dropped"),
    [(10, 0.2, 2), (7, 0.2, 1), (8, 0.2, 2), (5, 0.0, 0), (6, 1.0, 6)],
)
def test_lane_occlusion_drops_that_share(num_lanes: int, ratio: float, dropped: int) -> None:
    sample = _lane_sample(num_lanes)
    assert (sample["lane", "relation"] == RELATION_SUCCESSOR).sum() == num_lanes - 1
    out = lane_occlusion(sample, ratio, torch.Generator().manual_seed(0))
    assert sample["lane", "mask"].all()  # input untouched
    gone = ~out["lane", "mask"]
    assert int(gone.sum()) == dropped
    relation = out["lane", "relation"]
    assert relation[gone].abs().sum() == 0 and relation[:, gone].abs().sum() == 0
    kept = ~gone
    torch.testing.assert_close(relation[kept][:, kept], sample["lane", "relation"][kept][:, kept])
    torch.testing.assert_close(out["lane", "points"], sample["lane", "points"])


def test_lane_occlusion_on_a_batch_counts_real_lanes_only() -> None:
    batch = collate_scenes([_lane_sample(10), _lane_sample(5)])
    out = lane_occlusion(batch, 0.2, torch.Generator().manual_seed(3))
    assert out["lane", "mask"].sum(1).tolist() == [8, 4]
    assert not out["lane", "mask"][1, 5:].any()
    with pytest.raises(ValueError, match="ratio"):
        lane_occlusion(batch, 1.5)


def test_lane_occlusion_is_seeded() -> None:
    sample = _lane_sample(10)
    a = lane_occlusion(sample, 0.3, torch.Generator().manual_seed(7))["lane", "mask"]
    b = lane_occlusion(sample, 0.3, torch.Generator().manual_seed(7))["lane", "mask"]
    assert torch.equal(a, b)


def test_train_augment(sample: TensorDict) -> None:
    assert _equal(TrainAugment(flip_prob=1.0, lane_occlusion=0.0)(sample), horizontal_flip(sample))
    assert _equal(TrainAugment(flip_prob=0.0, lane_occlusion=0.0)(sample), sample)
    augment, again = TrainAugment(seed=4), TrainAugment(seed=4)
    outs = [augment(sample) for _ in range(40)]
    assert all(_equal(a, again(sample)) for a in outs)
    flips = [bool(torch.equal(o["lane", "heading"], -sample["lane", "heading"])) for o in outs]
    assert 5 < sum(flips) < 35  # p = 0.5 over 40 draws
    m = sample["lane"].batch_size[0]
    assert all(int((~o["lane", "mask"]).sum()) == int(0.2 * m + 0.5) for o in outs)
    with pytest.raises(ValueError, match="flip_prob"):
        TrainAugment(flip_prob=2.0)
