"""Map frame <-> agent frame."""

from __future__ import annotations

import math

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from hpnet_marl.frames import to_agent_frame, to_map_frame


def test_point_ahead_and_left_of_a_north_facing_agent() -> None:
    origin = np.array([10.0, 5.0])
    heading = np.array(math.pi / 2)  # facing +y
    points = np.array([[10.0, 8.0], [7.0, 5.0], [11.0, 5.0]])
    local = to_agent_frame(points, origin, heading)
    np.testing.assert_allclose(local, [[3.0, 0.0], [0.0, 3.0], [0.0, -1.0]], atol=1e-12)


def test_per_pose_batches_in_torch() -> None:
    origin = torch.tensor([[0.0, 0.0], [1.0, 1.0]], dtype=torch.float64)
    heading = torch.tensor([0.0, math.pi], dtype=torch.float64)
    points = torch.tensor([[[[2.0, 1.0]]], [[[2.0, 1.0]]]], dtype=torch.float64)  # [2, 1, 1, 2]
    local = to_agent_frame(points, origin, heading)
    assert local.shape == (2, 1, 1, 2)
    torch.testing.assert_close(local[0, 0, 0], torch.tensor([2.0, 1.0], dtype=torch.float64))
    torch.testing.assert_close(local[1, 0, 0], torch.tensor([-1.0, 0.0], dtype=torch.float64))


@settings(max_examples=50, deadline=None)
@given(
    x=st.floats(-100, 100),
    y=st.floats(-100, 100),
    h=st.floats(-10, 10),
    px=st.floats(-100, 100),
    py=st.floats(-100, 100),
)
def test_round_trip_and_distance_preserved(x: float, y: float, h: float, px: float, py: float):
    origin, heading = np.array([x, y]), np.array(h)
    point = np.array([[px, py]])
    local = to_agent_frame(point, origin, heading)
    np.testing.assert_allclose(to_map_frame(local, origin, heading), point, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(local), np.linalg.norm(point - origin), atol=1e-9)


def test_shape_errors_name_the_shapes() -> None:
    import pytest

    with pytest.raises(ValueError, match="heading shape"):
        to_agent_frame(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(2))
    with pytest.raises(ValueError, match="end in a dimension of 2"):
        to_agent_frame(np.zeros((3, 2)), np.zeros(3), np.zeros(()))
