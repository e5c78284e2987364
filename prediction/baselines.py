"""Model-free forecasts with the model's output keys and shapes, for reference figures.

:func:`constant_velocity` forecasts every agent at every history step by ``K`` joint modes of
constant speed and constant yaw rate, started from the agent's observed position and velocity at
that step. It is evaluated by the same functions as the model (:mod:`prediction.evaluation`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict
from torch import Tensor

from prediction.batch import FUTURE_STEPS, HISTORY_STEPS
from prediction.geometry import stack_xy

FRAME_SECONDS = 0.1
"""Seconds between two frames (``envs.scene.DT``)."""

CV_MODES: tuple[tuple[float, float, float], ...] = (
    (1.0, 0.0, 0.40),
    (0.7, 0.0, 0.15),
    (1.3, 0.0, 0.15),
    (1.0, 0.3, 0.12),
    (1.0, -0.3, 0.12),
    (0.0, 0.0, 0.06),
)
"""The default modes, most likely first: ``(speed factor, yaw rate rad/s, prior probability)``.

Mode 0 keeps the observed velocity; modes 1 and 2 slow to 70 % / speed up to 130 % of the
observed speed; modes 3 and 4 keep the speed and turn left / right at 0.3 rad/s (0.9 rad,
about 52 degrees, over 3 s); mode 5 stops where the agent is. The scene-level logits are the
logarithms of the priors (their softmax gives back the priors after renormalising the first
``num_modes``)."""


def constant_velocity_paths(
    position: Tensor,
    velocity: Tensor,
    speed_factor: Tensor,
    yaw_rate: Tensor,
    num_future: int = FUTURE_STEPS,
    dt: float = FRAME_SECONDS,
) -> Tensor:
    """Constant-speed, constant-yaw-rate paths from the given states.

    The agent moves at ``speed_factor * |velocity|`` along a heading that starts at the
    direction of ``velocity`` and turns at ``yaw_rate`` (positive: counter-clockwise), exactly
    (the closed-form arc, not a numerical integration).

    Args:
        position: ``[..., 2]`` metres.
        velocity: ``[..., 2]`` m/s.
        speed_factor: ``[K]``, dimensionless.
        yaw_rate: ``[K]``, rad/s.
        num_future: ``F``, frames forecast after the start.
        dt: seconds between frames.

    Returns:
        ``[..., K, F, 2]`` positions at times ``dt, 2 dt, ..., F dt`` after the start, metres.
    """
    dtype = position.dtype
    time = torch.arange(1, num_future + 1, dtype=dtype, device=position.device) * dt  # [F]
    speed = torch.linalg.vector_norm(velocity, dim=-1)[..., None, None]  # [..., 1, 1]
    start = torch.atan2(velocity[..., 1], velocity[..., 0])[..., None, None]
    factor = speed_factor.to(dtype)[:, None]  # [K, 1]
    omega = yaw_rate.to(dtype)[:, None]
    turn = omega * time  # [K, F]
    straight = omega.abs() < 1e-9
    safe = torch.where(straight, torch.ones_like(omega), omega)
    # Distance along x and y in the frame of the starting heading: the arc's chord, or a line.
    along = torch.where(straight, time, torch.sin(turn) / safe)
    across = torch.where(straight, torch.zeros_like(turn), (1.0 - torch.cos(turn)) / safe)
    cos, sin = torch.cos(start), torch.sin(start)
    dx = speed * factor * (along * cos - across * sin)
    dy = speed * factor * (along * sin + across * cos)
    start_at = position[..., None, None, :]
    return stack_xy(start_at[..., 0] + dx, start_at[..., 1] + dy)


def constant_velocity(
    batch: TensorDict,
    num_modes: int = 6,
    modes: Sequence[tuple[float, float, float]] = CV_MODES,
) -> TensorDict:
    """The constant-velocity joint baseline for every history step of a scene batch.

    Agent ``n`` at history step ``t`` starts from ``batch["agent", "position"][:, n, t]`` and
    ``batch["agent", "velocity"][:, n, t]``; mode ``k`` follows ``modes[k]`` (see
    :data:`CV_MODES`) for ``F = 30`` frames. Agents not observed at step ``t`` (and padding)
    get the forecast of their stored zeros: the zero position, standing still.

    The history steps are ``T = batch["agent", "target"].shape[2]`` when the batch has targets,
    else ``min(T_all, 10)``.

    Args:
        batch: a scene batch (:mod:`prediction.batch`), batch size ``[B]``.
        num_modes: ``K``, the first ``K`` entries of ``modes`` are used.
        modes: ``(speed factor, yaw rate rad/s, prior probability)`` per mode.

    Returns:
        A TensorDict of batch size ``[B]`` with ``"trajectory"`` ``[B, T, K, N, F, 2]`` (metres,
        scene frame) and ``"logits"`` ``[B, T, K]`` (log prior probabilities, the same at every
        step and scene).
    """
    if not 1 <= num_modes <= len(modes):
        raise ValueError(f"num_modes: expected 1 .. {len(modes)} (modes given), got {num_modes}")
    chosen = modes[:num_modes]
    agent = batch["agent"]
    position, velocity = agent["position"], agent["velocity"]  # [B, N, T_all, 2]
    has_target = "target" in agent
    steps = agent["target"].shape[2] if has_target else min(position.shape[2], HISTORY_STEPS)
    dtype, device = position.dtype, position.device
    factor = torch.tensor([m[0] for m in chosen], dtype=dtype, device=device)
    yaw = torch.tensor([m[1] for m in chosen], dtype=dtype, device=device)
    paths = constant_velocity_paths(position[:, :, :steps], velocity[:, :, :steps], factor, yaw)
    trajectory = paths.permute(0, 2, 3, 1, 4, 5)  # [B, N, T, K, F, 2] -> [B, T, K, N, F, 2]
    b = position.shape[0]
    log_prior = torch.tensor([math.log(m[2]) for m in chosen], dtype=dtype, device=device)
    logits = log_prior.expand(b, steps, num_modes).clone()
    return TensorDict(
        {"trajectory": trajectory.contiguous(), "logits": logits}, batch_size=[b], device=device
    )
