"""A scripted driver for demos, tests and benchmarks: lane keeping with emergency braking.

It reads only an agent's observation (:mod:`envs.sim.observation`), so it drives every
environment of :mod:`envs`; ``python -m envs.render`` and ``benchmarks/envs.py`` use it.
"""

from __future__ import annotations

import numpy as np

from envs.scene import DT, FUTURE_FRAMES
from envs.sim.observation import ObservationLayout

PLAN_HORIZONS = {"straight": 2.0, "route": 3.0}
"""The agent's own futures the braking rule can check (:func:`lane_keeping_policy`) -> the
look-ahead, seconds, each uses by default (the best of 2 and 3 s for each with the scripted
drivers of ``docs/marl.md``)."""


LOOK_AHEAD = 6.0
"""Metres ahead along the lane of the point the lane keeper steers to. 8 m (the value before the
eleventh session) cut the junction's right turns at 7-8 m/s: 11 % of the route-plan driver's
agent-episodes on ``priority_crossing`` left the road there, 1.7 m inside the turn, against none
at 6 m (``docs/marl.md``)."""


def check_look_ahead(
    look_ahead: float, layout: ObservationLayout, name: str = "look_ahead"
) -> None:
    """Raises ``ValueError`` naming ``name`` unless ``0 < look_ahead <=`` the observed lane
    points' reach (``num_lane_points * lane_spacing`` metres)."""
    reach = layout.num_lane_points * layout.lane_spacing
    if not 0.0 < look_ahead <= reach:
        raise ValueError(
            f"{name} must be in (0, {reach:g}] metres (the observed lane points), got {look_ahead}"
        )


def check_horizon(horizon: float | None, name: str = "horizon") -> None:
    """Raises ``ValueError`` naming ``name`` unless ``horizon`` is None (the plan's) or a whole
    number of frames (:data:`envs.scene.DT`) from 1 to the forecasts'
    :data:`envs.scene.FUTURE_FRAMES`."""
    if horizon is None:
        return
    frames = horizon / DT
    if not (0 < round(frames) <= FUTURE_FRAMES and abs(frames - round(frames)) < 1e-6):
        raise ValueError(
            f"{name} must be a multiple of {DT:g} in (0, {FUTURE_FRAMES * DT:g}] seconds (the "
            f"forecasts' frames), got {horizon}"
        )


def check_plan(plan: str, name: str = "plan") -> None:
    """Raises ``ValueError`` naming ``name`` unless ``plan`` is a key of :data:`PLAN_HORIZONS`."""
    if plan not in PLAN_HORIZONS:
        raise ValueError(f"{name} must be one of {', '.join(PLAN_HORIZONS)}, got {plan!r}")


def lane_keeping_policy(
    obs: np.ndarray,
    layout: ObservationLayout,
    speed: float = 8.0,
    max_accel: float = 4.0,
    max_steer: float = 0.6,
    horizon: float | None = None,
    clearance: float = 5.0,
    paths: np.ndarray | None = None,
    paths_valid: np.ndarray | None = None,
    neighbours: int = 0,
    plan: str = "straight",
    look_ahead: float = LOOK_AHEAD,
) -> np.ndarray:
    """Pure pursuit on the observed lane point ``look_ahead`` metres ahead (the nearest of the
    observation's points, every ``lane_spacing`` m), a proportional speed controller, and
    full braking when a neighbour comes within ``clearance`` metres of where the agent will be
    (if it is not behind the agent) within ``horizon`` seconds: each observed neighbour
    extrapolated at constant velocity, or, with ``paths``, each given neighbour path (a
    forecast) instead. The agent's own future (``plan``) is straight ahead at its current speed
    (``"straight"``), or along its route at the speed it would reach by not braking
    (``"route"``: the speed controller's, from the current speed towards ``speed``), so that a
    waiting agent looks for a gap it could drive through, not one where it stands.

    Args:
        obs: ``[C, size]`` observations.
        layout: their layout.
        speed: target speed, m/s.
        max_accel, max_steer: action bounds.
        horizon: seconds of look-ahead; None: the plan's (:data:`PLAN_HORIZONS`).
        clearance: metres.
        paths: ``[C, P, F, 2]`` metres in each agent's frame (x forward), ``P`` neighbours'
            positions at ``0.1, 0.2, ..., F / 10`` seconds ahead (``F`` at least
            ``horizon / 0.1``); None: the observed neighbours at constant velocity.
        paths_valid: ``[C, P]`` bool, which paths are real neighbours (needed with ``paths``).
        neighbours: without ``paths``, brake for the nearest this many observed neighbours
            only (the observation lists them nearest first); 0: all of them.
        plan: one of :data:`PLAN_HORIZONS`.
        look_ahead: metres (:data:`LOOK_AHEAD`; 8 before the eleventh session).

    Returns:
        ``[C, 2]`` float32 actions.
    """
    f = layout.split(obs)
    check_look_ahead(look_ahead, layout, "lane_keeping_policy: look_ahead")
    point = min(max(round(look_ahead / layout.lane_spacing) - 1, 0), layout.num_lane_points - 1)
    target = f["lane_points"][:, point]
    dist2 = np.maximum((target**2).sum(-1), 1e-6)
    steer = np.arctan(2.0 * target[:, 1] / dist2 * f["length"])
    check_plan(plan, "lane_keeping_policy: plan")
    check_horizon(horizon, "lane_keeping_policy: horizon")
    steps = round((PLAN_HORIZONS[plan] if horizon is None else horizon) / DT)
    t = np.arange(1, steps + 1) * DT  # [H] seconds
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
    if plan == "straight":
        ego = np.zeros((len(obs), steps, 2))
        ego[..., 0] = f["speed"][:, None] * t  # straight ahead in the ego frame
        heading = np.broadcast_to(np.array([1.0, 0.0]), ego.shape)
    else:
        distance = _distance_driven(f["speed"], speed, max_accel, steps)
        ego, heading = _along_route(f["lane_points"], layout.lane_spacing, distance)
    neighbours_xy = np.stack([nx, ny], -1)  # [C, P, H, 2] metres
    danger = _meets_a_neighbour(ego, heading, neighbours_xy, valid, clearance)
    accel = np.where(danger, -max_accel, speed - f["speed"])
    return np.stack(
        [np.clip(accel, -max_accel, max_accel), np.clip(steer, -max_steer, max_steer)], -1
    ).astype(np.float32)


def _distance_driven(speed: np.ndarray, target: float, max_accel: float, steps: int) -> np.ndarray:
    """``[C, H]`` metres an agent covers in ``0.1, ..., H / 10`` s from ``speed`` ``[C]`` (m/s)
    under the speed controller (acceleration ``target - speed`` clipped to ``max_accel``)."""
    v = np.asarray(speed, dtype=np.float64).copy()
    travelled = np.zeros_like(v)
    out = np.empty((len(v), steps))
    for k in range(steps):
        v = np.maximum(v + 0.1 * np.clip(target - v, -max_accel, max_accel), 0.0)
        travelled = travelled + 0.1 * v
        out[:, k] = travelled
    return out


def _along_route(
    lane_points: np.ndarray, spacing: float, distance: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Points ``distance`` ``[C, H]`` metres along the route and the route's unit direction
    there, both ``[C, H, 2]`` in the ego frame: linear between the agent (at the origin) and its
    lane points ``[C, K, 2]`` (``spacing, 2 spacing, ...`` m along), straight on along the last
    segment beyond them."""
    c, k = lane_points.shape[:2]
    points = np.concatenate([np.zeros((c, 1, 2)), lane_points.astype(np.float64)], axis=1)
    index = np.clip(np.floor(distance / spacing).astype(int), 0, k - 1)  # [C, H]
    start = np.take_along_axis(points, index[..., None], axis=1)
    segment = np.take_along_axis(points, index[..., None] + 1, axis=1) - start
    fraction = (distance / spacing - index)[..., None]  # beyond 1 past the last point
    length = np.maximum(np.linalg.norm(segment, axis=-1, keepdims=True), 1e-6)
    return start + fraction * segment, segment / length


def _meets_a_neighbour(
    ego: np.ndarray,
    heading: np.ndarray,
    neighbours: np.ndarray,
    valid: np.ndarray,
    clearance: float,
) -> np.ndarray:
    """``[C]`` bool: at some step a valid neighbour ``[C, P, H, 2]`` is within ``clearance``
    metres of the agent's future ``ego`` ``[C, H, 2]`` and not behind it (more than 1 m back
    along its direction ``heading`` ``[C, H, 2]``)."""
    d = neighbours - ego[:, None]  # [C, P, H, 2]
    ahead = (d * heading[:, None]).sum(-1)
    close = ((d**2).sum(-1) < clearance**2) & (ahead > -1.0) & valid[..., None]
    return close.any(axis=(1, 2))
