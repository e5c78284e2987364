"""Edge features of prediction.geometry: hand-computed values and broadcasting."""

from __future__ import annotations

import math

import torch

from prediction.geometry import edge_features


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
