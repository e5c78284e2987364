"""Edge features of prediction.geometry: hand-computed values and broadcasting."""

from __future__ import annotations

import math

import pytest
import torch

from prediction.geometry import edge_features, path_pose, rotate, stack_xy


def test_edge_features_hand_computed() -> None:
    # target at (1, 0) facing +y; source 1 m further along +y, facing -x, 0.5 s earlier
    features = edge_features(
        torch.tensor([[1.0, 1.0]]),
        torch.tensor([math.pi]),
        torch.tensor([[1.0, 0.0]]),
        torch.tensor([math.pi / 2]),
        torch.tensor([-0.5]),
    )
    # straight ahead of the target (x along its heading), turned +90 degrees relative to it
    expected = torch.tensor([[1.0, 1.0, 0.0, 0.0, 1.0, -0.5]])
    torch.testing.assert_close(features, expected, atol=1e-6, rtol=0)


def test_edge_features_zero_offset_has_no_direction() -> None:
    features = edge_features(
        torch.zeros(1, 2), torch.zeros(1), torch.zeros(1, 2), torch.tensor([0.7])
    )
    assert features[0, :3].tolist() == [0.0, 0.0, 0.0]


def test_broadcast_inputs_equal_expanded_ones() -> None:
    """Headings that broadcast to a larger shape than the positions give the features of the
    inputs expanded by hand."""
    torch.manual_seed(0)
    src_pos, dst_pos = torch.randn(3, 1, 2), torch.randn(3, 1, 2)
    src_head, dst_head = torch.randn(1, 4), torch.randn(3, 1)
    delta = torch.randn(3, 1)
    broadcast = edge_features(src_pos, src_head, dst_pos, dst_head, delta)
    expanded = edge_features(
        src_pos.expand(3, 4, 2),
        src_head.expand(3, 4),
        dst_pos.expand(3, 4, 2),
        dst_head.expand(3, 4),
        delta.expand(3, 4),
    )
    assert broadcast.shape == (3, 4, 6)
    assert torch.equal(broadcast, expanded)


def test_path_pose_direction_of_travel_and_standing_fallback() -> None:
    # a path along +y after a left turn: the central difference around point 2 points along +y
    path = torch.tensor([[1.0, 0.0], [2.0, 0.0], [2.0, 1.0], [2.0, 2.0]])
    point, angle = path_pose(path, 2)
    torch.testing.assert_close(point, torch.tensor([2.0, 1.0]))
    torch.testing.assert_close(angle, torch.tensor(math.pi / 2))
    # the first point's predecessor is the path frame's origin; the last point's difference
    # is one-sided
    assert torch.isclose(path_pose(path, 0)[1], torch.tensor(0.0))
    assert torch.isclose(path_pose(path[1:], 0)[1], torch.tensor(math.atan2(1.0, 2.0)))
    assert torch.isclose(path_pose(path, 3)[1], torch.tensor(math.pi / 2))
    # a standing path (jitter below the threshold) keeps the frame's orientation, 0
    jitter = torch.tensor([[0.0, 0.0], [0.01, 0.0], [0.02, 0.01], [0.0, 0.02]])
    assert path_pose(torch.full((4, 2), 3.0) + jitter, 1)[1] == 0.0
    assert torch.isclose(path_pose(10 * jitter, 1)[1], torch.tensor(math.atan2(0.1, 0.2)))
    assert path_pose(torch.zeros(5, 2), 2)[1] == 0.0
    # batched, and rotating the path rotates its direction of travel
    paths = torch.stack([path, rotate(path, torch.tensor(0.4))])
    angles = path_pose(paths, 2)[1]
    torch.testing.assert_close(angles, torch.tensor([math.pi / 2, math.pi / 2 + 0.4]))
    with pytest.raises(ValueError, match="index"):
        path_pose(path, 4)


def test_stack_xy_and_rotate_with_offset_match_their_plain_forms() -> None:
    """``stack_xy`` is ``torch.stack(..., -1)`` bit for bit, and ``rotate`` with an offset is the
    rotation plus the broadcast offset, with gradients through both."""
    generator = torch.Generator().manual_seed(0)
    x, y = torch.randn(3, 4, 5, generator=generator), torch.randn(3, 4, 5, generator=generator)
    assert torch.equal(stack_xy(x, y), torch.stack([x, y], dim=-1))
    vector = torch.randn(3, 4, 5, 2, generator=generator, requires_grad=True)
    angle = torch.randn(3, 1, 1, generator=generator)
    offset = torch.randn(3, 1, 1, 2, generator=generator)
    moved = rotate(vector, angle, offset)
    assert torch.equal(moved, rotate(vector, angle) + offset)
    moved.sum().backward()
    assert vector.grad is not None and torch.isfinite(vector.grad).all()
    # the rotation keeps lengths; the offset moves every vector alike
    assert torch.allclose((moved - offset).norm(dim=-1), vector.norm(dim=-1), atol=1e-5)
