"""A NaN or inf prediction is never a hit: every metric counts it as a miss and a collision
(issue 12, probe 1: NaN weights gave minJointMR = MR = CrossCollisionRate = 0)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from prediction import metrics
from prediction.baselines import constant_velocity
from prediction.evaluation import MetricAccumulator, joint_metrics, stability
from prediction.synthetic import random_batch


def _scene(bad: float) -> dict[str, torch.Tensor]:
    """One scene, two agents far apart, K = 2 modes: mode 0 exact, mode 1 exact but agent 0's
    last point is ``bad``."""
    gt = torch.zeros(1, 2, 30, 2)
    gt[0, 0, :, 0] = torch.arange(30) * 1.0
    gt[0, 1, :, 1] = 50.0 + torch.arange(30) * 1.0
    pred = gt.unsqueeze(1).repeat(1, 2, 1, 1, 1)
    pred[0, 1, 0, -1, 0] = bad
    return {
        "pred": pred,
        "gt": gt,
        "mask": torch.ones(1, 2, dtype=torch.bool),
        "heading": torch.zeros(1, 2),
        "speed": torch.full((1, 2), 10.0),
        "length": torch.full((1, 2), 4.5),
        "width": torch.full((1, 2), 1.8),
    }


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_mode_is_missed_and_collides(bad: float) -> None:
    s = _scene(bad)
    only_bad = s["pred"][:, 1:]
    assert (
        metrics.min_joint_mr(only_bad, s["gt"], s["heading"], s["speed"], s["mask"]).item() == 0.5
    )
    assert metrics.min_joint_fde(only_bad, s["gt"], s["mask"]).item() == math.inf
    assert metrics.min_joint_ade(only_bad, s["gt"], s["mask"]).item() == math.inf
    assert metrics.min_fde(only_bad, s["gt"], s["mask"]).item() == math.inf
    assert metrics.miss_rate(only_bad, s["gt"], s["mask"]).item() == 0.5
    collide = metrics.mode_collisions(s["pred"], s["length"], s["width"], s["mask"])
    assert collide.tolist() == [[False, True]]
    assert metrics.cross_collision_rate(s["pred"], s["length"], s["width"], s["mask"]).item() == 0.5
    # the finite mode still wins the min-over-modes metrics
    assert metrics.min_joint_fde(s["pred"], s["gt"], s["mask"]).item() == 0.0
    consistent = metrics.consistent_min_joint_mr(
        only_bad, s["gt"], s["heading"], s["speed"], s["length"], s["width"], s["mask"]
    )
    assert consistent.item() == 1.0  # its only mode collides


def test_non_finite_padding_is_still_ignored() -> None:
    s = _scene(0.0)
    s["pred"][0, :, 1] = math.nan
    mask = torch.tensor([[True, False]])
    assert metrics.min_joint_fde(s["pred"], s["gt"], mask).item() == 0.0
    assert not metrics.mode_collisions(s["pred"], s["length"], s["width"], mask).any()


def test_nan_model_output_scores_worst_not_best() -> None:
    """Probe 1: all-NaN trajectories and logits through joint_metrics and the accumulator give
    miss rates and collision rates of 1 and infinite errors, not 0."""
    batch = random_batch(np.random.default_rng(0), batch_size=3, num_agents=(3, 5))
    cv = constant_velocity(batch, num_modes=6)
    trajectory = torch.full_like(cv["trajectory"], math.nan)
    logits = torch.full_like(cv["logits"], math.nan)
    acc = MetricAccumulator()
    values = joint_metrics(trajectory, logits, batch)
    values["stability"] = stability(trajectory, batch)
    acc.update(values)
    result = acc.compute()
    for name in ("min_joint_mr", "miss_rate", "cross_collision_rate", "consistent_min_joint_mr"):
        assert result[name] == 1.0, name
    for name in (
        "min_joint_ade",
        "min_joint_fde",
        "min_ade",
        "min_fde",
        "brier_min_fde",
        "stability",
    ):
        assert result[name] == math.inf, name
    finite = joint_metrics(cv["trajectory"], cv["logits"], batch)
    assert all(torch.isfinite(v[~v.isnan()]).all() for v in finite.values())


def test_stability_inf_for_non_finite_nan_for_unscored() -> None:
    prev = torch.zeros(2, 2, 1, 30, 2)
    cur = prev.clone()
    cur[0, 0, 0, 3, 0] = math.nan
    mask = torch.tensor([[True], [False]])
    out = metrics.prediction_stability(prev, cur, mask)
    assert out[0].item() == math.inf and math.isnan(out[1].item())
