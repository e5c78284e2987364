"""The compiled inference layer norm and edge features (prediction.native_ops): the PyTorch
paths' results to float rounding, the PyTorch paths where they do not apply."""

from __future__ import annotations

import pytest
import torch

from prediction import native, native_ops
from tests.prediction.native_support import require_library

require_library()


@pytest.mark.parametrize("dim", [32, 128, 5])
@pytest.mark.parametrize("affine", [True, False])
def test_layer_norm_matches_pytorch(dim: int, affine: bool) -> None:
    torch.manual_seed(0)
    x = torch.randn(3, 7, dim) * 4 + 2
    weight, bias = (torch.randn(dim), torch.randn(dim)) if affine else (None, None)
    got = native_ops.layer_norm(x, weight, bias, 1e-5)
    assert got is not None and got.shape == x.shape
    expected = torch.nn.functional.layer_norm(x, (dim,), weight, bias, 1e-5)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


def test_layer_norm_declines_what_it_does_not_compute() -> None:
    """A row layout that is not contiguous, float64, an affine of another size or half an
    affine: None (the PyTorch path runs)."""
    x = torch.randn(4, 8)
    weight, bias = torch.ones(8), torch.zeros(8)
    assert native_ops.layer_norm(x.t().contiguous().t(), weight, bias, 1e-5) is None
    assert native_ops.layer_norm(x.double(), weight.double(), bias.double(), 1e-5) is None
    assert native_ops.layer_norm(x, torch.ones(4), torch.zeros(4), 1e-5) is None
    assert native_ops.layer_norm(x, weight, None, 1e-5) is None
    with native.switched(False):
        assert native_ops.layer_norm(x, weight, bias, 1e-5) is None


def test_model_layer_norms_use_the_library_without_autograd_only(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """prediction.layers.layer_norm: the library's loop without autograd (the same values to
    float rounding), PyTorch's with autograd (gradients reach the affine)."""
    from prediction.layers import layer_norm

    computed = []
    library = native_ops.layer_norm

    def spy(*args: object) -> torch.Tensor | None:
        out = library(*args)
        computed.append(out is not None)
        return out

    monkeypatch.setattr(native_ops, "layer_norm", spy)
    torch.manual_seed(0)
    norm = torch.nn.LayerNorm(32)
    torch.nn.init.normal_(norm.weight)
    x = torch.randn(5, 32)
    with torch.no_grad():
        fast = layer_norm(norm, x)
        assert computed == [True]
        with native.switched(False):
            slow = layer_norm(norm, x)
    torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)
    layer_norm(norm, x).sum().backward()
    assert computed == [True, False]  # with autograd it is not even asked
    assert norm.weight.grad is not None


def _geometry_features(*inputs: torch.Tensor | None) -> torch.Tensor:
    """prediction.geometry.edge_features by its PyTorch path."""
    from prediction.geometry import edge_features

    with native.switched(False):
        return edge_features(*inputs)


@pytest.mark.parametrize("with_time", [False, True])
def test_edge_features_match_the_geometry_on_broadcast_inputs(with_time: bool) -> None:
    """The complete edge sets' layout (a lane per batch and source, an agent per batch, step
    and target, broadcast over [B, T, N, S]), a source at its target and one nearer than 1e-6 m
    (no direction), and a target heading read through a transposed view."""
    torch.manual_seed(0)
    src_position = torch.randn(2, 1, 1, 7, 2) * 20  # lanes "bs"
    src_heading = torch.randn(2, 1, 1, 7) * 3
    dst_position = torch.randn(2, 1, 5, 1, 2) * 20  # agents "btn"
    dst_heading = torch.randn(1, 2, 5).transpose(0, 1).unsqueeze(-1) * 3  # strided "btn"
    src_position[1, 0, 0, 2] = dst_position[1, 0, 3, 0]
    dst_position[0, 0, 1, 0] = torch.tensor([0.5, 0.5])
    src_position[0, 0, 0, 4] = torch.tensor([0.5 + 3e-7, 0.5])  # nearer than 1e-6 m
    time = -torch.arange(7.0) * 0.1 if with_time else None
    inputs = (src_position, src_heading, dst_position, dst_heading, time)
    with torch.no_grad():
        got = native_ops.edge_features(*inputs)
    assert got is not None and got.shape == (2, 1, 5, 7, 6 if with_time else 5)
    expected = _geometry_features(*inputs)
    torch.testing.assert_close(got, expected, atol=1e-4, rtol=1e-5)
    assert torch.equal(got[1, 0, 3, 2, 1:3], torch.zeros(2))
    assert 0 < got[0, 0, 1, 4, 0] < 1e-6 and torch.equal(got[0, 0, 1, 4, 1:3], torch.zeros(2))


def test_edge_features_match_the_geometry_on_gathered_edges() -> None:
    torch.manual_seed(1)
    inputs = (torch.randn(40, 2) * 30, torch.randn(40), torch.randn(40, 2) * 30, torch.randn(40))
    got = native_ops.edge_features(*inputs)
    torch.testing.assert_close(got, _geometry_features(*inputs), atol=1e-4, rtol=1e-5)


def test_edge_features_decline_what_they_do_not_compute() -> None:
    position, heading = torch.randn(4, 2), torch.randn(4)
    double = (position.double(), heading.double(), position.double(), heading.double())
    assert native_ops.edge_features(*double) is None
    three = torch.randn(4, 3)
    assert native_ops.edge_features(three, heading, three, heading) is None
    assert native_ops.edge_features(position, torch.randn(5), position, heading) is None
    with native.switched(False):
        assert native_ops.edge_features(position, heading, position, heading) is None
