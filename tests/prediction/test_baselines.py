"""The constant-velocity baseline: exact on straight constant-speed motion, rotation-equivariant."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from prediction.baselines import CV_MODES, constant_velocity, constant_velocity_paths

DT = 0.1


def _straight_batch(frames: int = 40, with_target: bool = True) -> TensorDict:
    """B = 2 scenes, N = 2 agents driving straight at constant velocity (scene 1: agent 1 is
    padding, all zeros)."""
    start = torch.tensor([[[2.0, -1.0], [-5.0, 3.0]], [[0.5, 0.5], [0.0, 0.0]]])  # [B, N, 2]
    velocity = torch.tensor([[[3.0, 4.0], [-6.0, 0.0]], [[0.0, -2.0], [0.0, 0.0]]])
    time = torch.arange(frames, dtype=torch.float32) * DT  # [T_all]
    position = start[:, :, None] + velocity[:, :, None] * time[:, None]  # [B, N, T_all, 2]
    mask = torch.tensor([[True, True], [True, False]])
    position = position * mask[..., None, None]
    agent = {
        "position": position,
        "velocity": velocity[:, :, None].expand(2, 2, frames, 2) * mask[..., None, None],
        "valid": mask[..., None].expand(2, 2, frames).clone(),
        "mask": mask,
    }
    if with_target:
        index = torch.arange(10)[:, None] + 1 + torch.arange(30)[None, :]  # [T, F]
        agent["target"] = position[:, :, index]
    return TensorDict({"agent": TensorDict(agent, batch_size=[2, 2])}, batch_size=[2])


def test_output_keys_and_shapes() -> None:
    out = constant_velocity(_straight_batch())
    assert out.batch_size == torch.Size([2])
    assert out["trajectory"].shape == (2, 10, 6, 2, 30, 2)
    assert out["logits"].shape == (2, 10, 6)
    priors = torch.tensor([m[2] for m in CV_MODES])
    torch.testing.assert_close(out["logits"].softmax(-1)[1, 4], priors / priors.sum())
    assert constant_velocity(_straight_batch(), num_modes=3)["trajectory"].shape[2] == 3
    history_only = constant_velocity(_straight_batch(frames=7, with_target=False))
    assert history_only["trajectory"].shape == (2, 7, 6, 2, 30, 2)
    with pytest.raises(ValueError, match="num_modes"):
        constant_velocity(_straight_batch(), num_modes=7)


def test_factor_one_mode_forecasts_straight_motion_exactly() -> None:
    batch = _straight_batch()
    out = constant_velocity(batch)["trajectory"]  # [B, T, K, N, F, 2]
    target = batch["agent", "target"].permute(0, 2, 1, 3, 4)  # [B, T, N, F, 2]
    torch.testing.assert_close(out[:, :, 0], target, atol=1e-4, rtol=0)
    # the other straight modes scale the displacement, the last one stands still
    start = batch["agent", "position"][:, :, :10].permute(0, 2, 1, 3)[..., None, :]
    torch.testing.assert_close(out[:, :, 1] - start, 0.7 * (target - start), atol=1e-4, rtol=0)
    torch.testing.assert_close(out[:, :, 2] - start, 1.3 * (target - start), atol=1e-4, rtol=0)
    torch.testing.assert_close(out[:, :, 5], start.expand_as(target), atol=0, rtol=0)
    # padding stays at zero
    assert (out[1, :, :, 1] == 0).all()


def test_turning_modes_follow_circles_of_radius_speed_over_yaw_rate() -> None:
    position = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
    velocity = torch.tensor([[0.0, 5.0]], dtype=torch.float64)  # north, 5 m/s
    paths = constant_velocity_paths(
        position, velocity, torch.tensor([1.0, 1.0]), torch.tensor([0.5, -0.5])
    )[0]  # [K=2, F, 2]
    radius = 5.0 / 0.5
    left_centre = torch.tensor([1.0 - radius, 2.0], dtype=torch.float64)  # left of north is west
    right_centre = torch.tensor([1.0 + radius, 2.0], dtype=torch.float64)
    distance_left = torch.linalg.vector_norm(paths[0] - left_centre, dim=-1)
    distance_right = torch.linalg.vector_norm(paths[1] - right_centre, dim=-1)
    torch.testing.assert_close(distance_left, torch.full((30,), radius, dtype=torch.float64))
    torch.testing.assert_close(distance_right, torch.full((30,), radius, dtype=torch.float64))
    # after 3 s the heading turned by 1.5 rad: the angle swept around the centre
    swept = torch.atan2(paths[0, -1, 1] - 2.0, paths[0, -1, 0] - left_centre[0])
    assert math.isclose(float(swept), 1.5, abs_tol=1e-9)


@pytest.mark.parametrize("angle", [0.7, -2.0, math.pi])
def test_rotating_the_scene_rotates_the_forecast(angle: float) -> None:
    batch = _straight_batch()
    rotation = torch.tensor(
        [[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]]
    )
    rotated = batch.clone()
    rotated["agent", "position"] = batch["agent", "position"] @ rotation.T
    rotated["agent", "velocity"] = batch["agent", "velocity"] @ rotation.T
    out = constant_velocity(batch)
    out_rotated = constant_velocity(rotated)
    torch.testing.assert_close(
        out_rotated["trajectory"], out["trajectory"] @ rotation.T, atol=1e-4, rtol=0
    )
    torch.testing.assert_close(out_rotated["logits"], out["logits"])
