"""Model properties: rotation/translation equivariance of the predictions and invariance of the
scores, and causality in time; in both refinement frames (``refine_frame``), with and without
the lane bounds and multi-hop lane relations."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from prediction import HPNet, HPNetConfig
from prediction.geometry import rotate
from prediction.synthetic import random_batch


@pytest.fixture(
    params=[
        ("current", False, "none"),
        ("midpoint", False, "none"),
        ("current", True, "constant_velocity_modes"),
        ("midpoint", True, "constant_velocity"),
    ],
    ids=["current", "midpoint", "current+lanes+cv_modes", "midpoint+lanes+cv_prior"],
)
def frame_model(request: pytest.FixtureRequest, tiny_config: HPNetConfig) -> HPNet:
    """A seeded tiny model in eval mode: stage 2 in each refinement frame, with and without the
    lane bounds and 3-hop lane relations and the constant-velocity prior (issue 11)."""
    refine_frame, lanes, prior = request.param
    torch.manual_seed(0)
    config = dataclasses.replace(tiny_config, refine_frame=refine_frame, trajectory_prior=prior)
    if lanes:
        config = dataclasses.replace(config, lane_boundaries=True, lane_hops=3)
    return HPNet(config).eval()


def _transform(batch: TensorDict, angle: float, shift: tuple[float, float]) -> TensorDict:
    """The batch with every position (lane bounds included), velocity and heading rotated by
    ``angle`` about the origin, then translated by ``shift`` (metres)."""
    out = batch.clone()
    a = torch.tensor(angle)
    c = torch.tensor(shift)
    agent, lane = out["agent"], out["lane"]
    agent["position"] = rotate(agent["position"], a) + c
    agent["velocity"] = rotate(agent["velocity"], a)
    agent["heading"] = agent["heading"] + a
    for key in ("position", "points", "left_bound", "right_bound"):
        lane[key] = rotate(lane[key], a) + c
    lane["heading"] = lane["heading"] + a
    return out


@pytest.mark.parametrize(("angle", "shift"), [(0.7, (35.0, -12.0)), (2.9, (-480.0, 260.0))])
def test_rigid_motion_moves_predictions_and_keeps_scores(
    frame_model: HPNet, angle: float, shift: tuple[float, float]
) -> None:
    batch = random_batch(np.random.default_rng(4), batch_size=2, num_agents=(3, 6))
    moved = _transform(batch, angle, shift)
    with torch.no_grad():
        out, out_moved = frame_model(batch), frame_model(moved)
    valid = out["valid"][:, :, None, :, None, None]
    expected = (rotate(out["trajectory"], torch.tensor(angle)) + torch.tensor(shift)) * valid
    assert (out_moved["trajectory"] - expected).abs().max() < 1e-3
    expected = (rotate(out["proposal"], torch.tensor(angle)) + torch.tensor(shift)) * valid
    assert (out_moved["proposal"] - expected).abs().max() < 1e-3
    assert torch.allclose(out_moved["logits"], out["logits"], atol=1e-4)
    # the check is not vacuous: the predictions did move
    assert (out_moved["trajectory"] - out["trajectory"]).abs().max() > 1.0


def test_standing_proposal_keeps_the_midpoint_frame_equivariant(tiny_config: HPNetConfig) -> None:
    """An agent whose proposal stands still (all points at its position, plus jitter below the
    threshold) has no direction of travel: its midpoint frame takes the agent's heading, and the
    refinement still rotates with the scene."""
    torch.manual_seed(0)
    model = HPNet(dataclasses.replace(tiny_config, refine_frame="midpoint")).eval()
    jitter = 0.004 * torch.randn(
        tiny_config.future_steps * 2, generator=torch.Generator().manual_seed(1)
    )

    def standing(module: torch.nn.Module, args: tuple, output: torch.Tensor) -> torch.Tensor:
        output = output.clone()
        output[..., 0, :, :] = jitter  # agent 0, every step and mode, in its own frame
        return output

    model.proposal_stage.decoder.register_forward_hook(standing)
    batch = random_batch(np.random.default_rng(4), batch_size=1, num_agents=4)
    angle, shift = 2.3, (-40.0, 75.0)
    with torch.no_grad():
        out, out_moved = model(batch), model(_transform(batch, angle, shift))
    valid = out["valid"][:, :, None, :, None, None]
    expected = (rotate(out["trajectory"], torch.tensor(angle)) + torch.tensor(shift)) * valid
    assert (out_moved["trajectory"] - expected).abs().max() < 1e-3
    assert torch.allclose(out_moved["logits"], out["logits"], atol=1e-4)
    refinement = (out["trajectory"] - out["proposal"])[:, :, :, 0]
    assert refinement.abs().max() > 1e-2  # agent 0 is refined, not left at its proposal


def test_heading_wrap_does_not_matter(frame_model: HPNet) -> None:
    batch = random_batch(np.random.default_rng(6), batch_size=1, num_agents=4)
    wrapped = batch.clone()
    wrapped["agent", "heading"] = batch["agent", "heading"] + 2 * math.pi
    wrapped["lane", "heading"] = batch["lane", "heading"] - 2 * math.pi
    with torch.no_grad():
        a, b = frame_model(batch), frame_model(wrapped)
    assert (a["trajectory"] - b["trajectory"]).abs().max() < 1e-3
    assert torch.allclose(a["logits"], b["logits"], atol=1e-4)


@pytest.mark.parametrize("cut", [0, 4, 8])
def test_causality_later_frames_change_nothing_before(frame_model: HPNet, cut: int) -> None:
    batch = random_batch(np.random.default_rng(8), batch_size=1, num_agents=5, num_frames=10)
    changed = batch.clone()
    gen = torch.Generator().manual_seed(cut)
    later = slice(cut + 1, None)
    agent = changed["agent"]
    agent["position"][:, :, later] += 5 * torch.randn(
        agent["position"][:, :, later].shape, generator=gen
    )
    agent["velocity"][:, :, later] *= -1.0
    agent["heading"][:, :, later] += 1.0
    agent["valid"][:, 0, later] = False  # one agent leaves ...
    agent["valid"][:, 1, later] = True  # ... another is (or stays) observed
    with torch.no_grad():
        a, b = frame_model(batch), frame_model(changed)
    for key in ("proposal", "trajectory", "logits"):
        assert torch.allclose(a[key][:, : cut + 1], b[key][:, : cut + 1], atol=1e-5), key
        assert not torch.allclose(a[key][:, cut + 1 :], b[key][:, cut + 1 :], atol=1e-3), key


@settings(
    max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    angle=st.floats(-math.pi, math.pi),
    dx=st.floats(-300.0, 300.0),
    dy=st.floats(-300.0, 300.0),
)
def test_rigid_motion_property(frame_model: HPNet, angle: float, dx: float, dy: float) -> None:
    batch = random_batch(np.random.default_rng(12), batch_size=1, num_agents=4, num_frames=12)
    moved = _transform(batch, angle, (dx, dy))
    with torch.no_grad():
        out, out_moved = frame_model(batch), frame_model(moved)
    valid = out["valid"][:, :, None, :, None, None]
    expected = (rotate(out["trajectory"], torch.tensor(angle)) + torch.tensor([dx, dy])) * valid
    assert (out_moved["trajectory"] - expected).abs().max() < 1e-3
    assert torch.allclose(out_moved["logits"], out["logits"], atol=1e-4)
