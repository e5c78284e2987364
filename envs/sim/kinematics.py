"""Kinematic bicycle model at the datasets' 10 Hz, forward and inverse.

The reference point is the vehicle's centre; the wheelbase is taken as the vehicle's length and
the centre lies half-way between the axles. With steering angle ``delta`` the slip angle of the
centre is ``beta = atan(tan(delta) / 2)``. One step of ``dt`` seconds (semi-implicit Euler: the
new speed moves the vehicle)::

    v'   = clip(v + a * dt, 0, v_max)
    x'   = x + v' * cos(psi + beta) * dt
    y'   = y + v' * sin(psi + beta) * dt
    psi' = psi + v' * sin(beta) / (L / 2) * dt

:func:`inverse_bicycle` inverts exactly this step: from a sequence of positions it computes the
actions that make the forward model pass through them (up to the action bounds).
"""

from __future__ import annotations

import numpy as np

from envs.angles import wrap_angle


def bicycle_step(
    position: np.ndarray,
    heading: np.ndarray,
    speed: np.ndarray,
    accel: np.ndarray,
    steer: np.ndarray,
    wheelbase: np.ndarray,
    dt: float,
    v_max: float = np.inf,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Advance ``N`` bicycles by one step.

    Args:
        position: ``[N, 2]`` metres.
        heading: ``[N]`` radians.
        speed: ``[N]`` m/s, non-negative.
        accel: ``[N]`` m/s².
        steer: ``[N]`` front-wheel steering angle, radians, ``|steer| < pi/2``.
        wheelbase: ``[N]`` metres.
        dt: step in seconds.
        v_max: speed cap in m/s.

    Returns:
        ``(position [N, 2], heading [N], speed [N])`` after the step; heading wrapped.
    """
    # min/max: np.clip's Python wrapper is slower (docs/envs.md, Speed)
    new_speed = np.minimum(np.maximum(speed + accel * dt, 0.0), v_max)
    beta = np.arctan(0.5 * np.tan(steer))
    direction = heading + beta
    dist = new_speed * dt
    new_position = position.copy()
    new_position[:, 0] += dist * np.cos(direction)
    new_position[:, 1] += dist * np.sin(direction)
    new_heading = wrap_angle(heading + new_speed * np.sin(beta) / (0.5 * wheelbase) * dt)
    return new_position, new_heading, new_speed


def inverse_bicycle(
    positions: np.ndarray,
    heading0: float,
    speed0: float,
    wheelbase: float,
    dt: float,
    min_step: float = 1e-3,
) -> np.ndarray:
    """Actions that drive :func:`bicycle_step` through a given sequence of positions.

    The heading the model will have is integrated alongside (it is not read from the log), so
    with unbounded actions the forward model reproduces ``positions`` exactly. Where the vehicle
    moves less than ``min_step`` metres in a step the steering is held at zero.

    Args:
        positions: ``[T + 1, 2]`` metres, the start position then one per step.
        heading0: radians, the heading at the start position.
        speed0: m/s, the speed at the start position.
        wheelbase: metres.
        dt: seconds per step.
        min_step: metres.

    Returns:
        ``[T, 2]`` float64 actions: acceleration (m/s²) and steering angle (radians).
    """
    positions = np.asarray(positions, dtype=np.float64)
    delta = np.diff(positions, axis=0)
    dist = np.linalg.norm(delta, axis=-1)
    speeds = dist / dt
    accel = np.diff(np.concatenate([[speed0], speeds])) / dt
    steer = np.zeros(len(delta))
    heading = float(heading0)
    limit = 0.5 * np.pi - 1e-3
    for t in range(len(delta)):  # sequential by nature: each heading depends on the last
        if dist[t] < min_step:
            continue
        beta = float(
            np.clip(wrap_angle(np.arctan2(delta[t, 1], delta[t, 0]) - heading), -limit, limit)
        )
        steer[t] = np.arctan(2.0 * np.tan(beta))
        heading = float(wrap_angle(heading + speeds[t] * np.sin(beta) / (0.5 * wheelbase) * dt))
    return np.stack([accel, steer], axis=-1)
