"""A scripted driver for demos, tests and benchmarks: lane keeping with emergency braking.

It reads only an agent's observation (:mod:`envs.sim.observation`), so it drives every
environment of :mod:`envs`; ``python -m envs.render`` and ``benchmarks/envs.py`` use it.
"""

from __future__ import annotations

import numpy as np

from envs.sim.observation import ObservationLayout


def lane_keeping_policy(
    obs: np.ndarray,
    layout: ObservationLayout,
    speed: float = 8.0,
    max_accel: float = 4.0,
    max_steer: float = 0.6,
    horizon: float = 2.0,
    clearance: float = 5.0,
    paths: np.ndarray | None = None,
    paths_valid: np.ndarray | None = None,
    neighbours: int = 0,
) -> np.ndarray:
    """Pure pursuit on the observed lane point 8 m ahead, a proportional speed controller, and
    full braking when a neighbour comes within ``clearance`` metres of where the agent will be
    (if it is not behind the agent) within ``horizon`` seconds: each observed neighbour
    extrapolated at constant velocity, or, with ``paths``, each given neighbour path (a
    forecast) instead. The agent's own future is straight ahead at its current speed.

    Args:
        obs: ``[C, size]`` observations.
        layout: their layout.
        speed: target speed, m/s.
        max_accel, max_steer: action bounds.
        horizon: seconds of look-ahead.  clearance: metres.
        paths: ``[C, P, F, 2]`` metres in each agent's frame (x forward), ``P`` neighbours'
            positions at ``0.1, 0.2, ..., F / 10`` seconds ahead (``F`` at least
            ``horizon / 0.1``); None: the observed neighbours at constant velocity.
        paths_valid: ``[C, P]`` bool, which paths are real neighbours (needed with ``paths``).
        neighbours: without ``paths``, brake for the nearest this many observed neighbours
            only (the observation lists them nearest first); 0: all of them.

    Returns:
        ``[C, 2]`` float32 actions.
    """
    f = layout.split(obs)
    target = f["lane_points"][:, min(3, layout.num_lane_points - 1)]  # about 8 m ahead
    dist2 = np.maximum((target**2).sum(-1), 1e-6)
    steer = np.arctan(2.0 * target[:, 1] / dist2 * f["length"])
    steps = round(horizon / 0.1)
    t = np.arange(1, steps + 1)[None, None, :] * 0.1  # [1, 1, H] seconds
    ego_x = f["speed"][:, None, None] * t  # straight ahead in the ego frame
    if paths is None:
        nx = f["neighbours_x"][..., None] + f["neighbours_vx"][..., None] * t
        ny = f["neighbours_y"][..., None] + f["neighbours_vy"][..., None] * t
        valid = f["neighbours_valid"] > 0
        if neighbours:
            nx, ny, valid = nx[:, :neighbours], ny[:, :neighbours], valid[:, :neighbours]
    else:
        if paths_valid is None:
            raise ValueError("lane_keeping_policy: paths need paths_valid")
        if paths.shape[2] < steps:
            raise ValueError(
                f"lane_keeping_policy: paths of {paths.shape[2]} steps, the horizon needs {steps}"
            )
        nx, ny = paths[:, :, :steps, 0], paths[:, :, :steps, 1]
        valid = np.asarray(paths_valid, dtype=bool)
    close = ((nx - ego_x) ** 2 + ny**2 < clearance**2) & (nx > ego_x - 1.0)
    danger = (close & valid[..., None]).any(axis=(1, 2))
    accel = np.where(danger, -max_accel, speed - f["speed"])
    return np.stack(
        [np.clip(accel, -max_accel, max_accel), np.clip(steer, -max_steer, max_steer)], -1
    ).astype(np.float32)
