"""Kinematic bicycle: hand-computed steps and exact inversion."""

from __future__ import annotations

import numpy as np
import pytest

from envs.sim.kinematics import bicycle_step, inverse_bicycle


def test_straight_step_moves_by_new_speed() -> None:
    pos, hdg, spd = bicycle_step(
        np.array([[1.0, 2.0]]),
        np.array([np.pi / 2]),
        np.array([10.0]),
        np.array([2.0]),
        np.array([0.0]),
        np.array([4.0]),
        0.1,
    )
    assert spd[0] == pytest.approx(10.2)
    np.testing.assert_allclose(pos[0], [1.0, 2.0 + 1.02], atol=1e-12)
    assert hdg[0] == pytest.approx(np.pi / 2)


def test_constant_steering_drives_a_circle_of_the_model_radius() -> None:
    # centre radius = (L / 2) / sin(beta), beta = atan(tan(delta) / 2)
    length, delta, v, dt = 4.0, 0.3, 5.0, 0.01
    beta = np.arctan(0.5 * np.tan(delta))
    radius = 0.5 * length / np.sin(beta)
    pos, hdg, spd = np.zeros((1, 2)), np.zeros(1), np.array([v])
    pts = []
    for _ in range(2000):
        pos, hdg, spd = bicycle_step(
            pos, hdg, spd, np.zeros(1), np.array([delta]), np.array([length]), dt
        )
        pts.append(pos[0])
    pts = np.array(pts)
    # the centre moves along (cos beta, sin beta) at first: the circle's centre is to its left
    centre = radius * np.array([-np.sin(beta), np.cos(beta)])
    dist = np.linalg.norm(pts - centre, axis=1)
    np.testing.assert_allclose(dist, radius, rtol=0.01)


def test_speed_never_negative_and_capped() -> None:
    _, _, spd = bicycle_step(
        np.zeros((2, 2)),
        np.zeros(2),
        np.array([0.1, 9.9]),
        np.array([-4.0, 4.0]),
        np.zeros(2),
        np.full(2, 4.0),
        0.1,
        v_max=10.0,
    )
    np.testing.assert_allclose(spd, [0.0, 10.0])


def test_inverse_reproduces_a_smooth_path_exactly() -> None:
    t = np.arange(31) * 0.1
    path = np.stack([8.0 * t, 0.6 * t**2 + np.sin(t)], -1)
    heading0 = np.arctan2(path[1, 1] - path[0, 1], path[1, 0] - path[0, 0])
    actions = inverse_bicycle(path, heading0, 8.0, 4.5, 0.1)
    pos, hdg, spd = path[:1].copy(), np.array([heading0]), np.array([8.0])
    for a, d in actions:
        pos, hdg, spd = bicycle_step(
            pos, hdg, spd, np.array([a]), np.array([d]), np.array([4.5]), 0.1
        )
    np.testing.assert_allclose(pos[0], path[-1], atol=1e-9)
