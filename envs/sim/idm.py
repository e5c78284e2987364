"""The Intelligent Driver Model (Treiber et al., 2000), vectorised over vehicles."""

from __future__ import annotations

import numpy as np

from envs.sim.scalars import ONE, ZERO, const

_TENTH = const(0.1)


def idm_acceleration(
    speed: np.ndarray,
    desired_speed: np.ndarray,
    gap: np.ndarray,
    leader_speed: np.ndarray,
    *,
    max_accel: np.ndarray | float,
    comfort_decel: np.ndarray | float,
    time_headway: np.ndarray | float,
    min_gap: np.ndarray | float,
    max_decel: float = 9.0,
    exponent: float = 4.0,
    root: np.ndarray | float | None = None,
) -> np.ndarray:
    """IDM acceleration of ``N`` followers, m/s².

    Args:
        speed: ``[N]`` m/s.
        desired_speed: ``[N]`` m/s, > 0.
        gap: ``[N]`` metres bumper to bumper to the obstacle ahead; ``inf`` for a free road.
        leader_speed: ``[N]`` m/s of the obstacle ahead (ignored where ``gap`` is inf).
        max_accel: m/s² (``a`` of IDM), scalar or ``[N]``.
        comfort_decel: m/s² (``b``), positive.
        time_headway: seconds (``T``).
        min_gap: metres (``s0``), the standstill gap.
        max_decel: physical braking limit, m/s²; the result is clipped to ``>= -max_decel``.
        exponent: ``delta`` of IDM.
        root: ``2 * sqrt(max_accel * comfort_decel)`` if the caller keeps it.

    Returns:
        ``[N]`` accelerations in ``[-max_decel, max_accel]``.
    """
    if root is None:
        root = 2.0 * np.sqrt(max_accel * comfort_decel)
    free = ONE - (speed / desired_speed) ** np.asarray(exponent)
    closing = speed - leader_speed
    s_star = min_gap + np.maximum(ZERO, speed * time_headway + speed * closing / root)
    safe_gap = np.maximum(gap, _TENTH)
    interaction = np.where(np.isfinite(gap), (s_star / safe_gap) ** 2, ZERO)
    accel = np.maximum(max_accel * (free - interaction), np.asarray(-max_decel))
    return np.minimum(accel, max_accel)
