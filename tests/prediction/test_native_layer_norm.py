"""The compiled inference layer norm (prediction.native_layer_norm): PyTorch's results to float
rounding, PyTorch's layer norm where it does not apply."""

from __future__ import annotations

import pytest
import torch

from prediction import native, native_layer_norm
from tests.prediction.native_support import require_library

require_library()


@pytest.mark.parametrize("dim", [32, 128, 5])
@pytest.mark.parametrize("affine", [True, False])
def test_layer_norm_matches_pytorch(dim: int, affine: bool) -> None:
    torch.manual_seed(0)
    x = torch.randn(3, 7, dim) * 4 + 2
    weight, bias = (torch.randn(dim), torch.randn(dim)) if affine else (None, None)
    got = native_layer_norm.layer_norm(x, weight, bias, 1e-5)
    assert got is not None and got.shape == x.shape
    expected = torch.nn.functional.layer_norm(x, (dim,), weight, bias, 1e-5)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


def test_layer_norm_declines_what_it_does_not_compute() -> None:
    """A row layout that is not contiguous, float64, an affine of another size or half an
    affine: None (the PyTorch path runs)."""
    x = torch.randn(4, 8)
    weight, bias = torch.ones(8), torch.zeros(8)
    assert native_layer_norm.layer_norm(x.t().contiguous().t(), weight, bias, 1e-5) is None
    assert native_layer_norm.layer_norm(x.double(), weight.double(), bias.double(), 1e-5) is None
    assert native_layer_norm.layer_norm(x, torch.ones(4), torch.zeros(4), 1e-5) is None
    assert native_layer_norm.layer_norm(x, weight, None, 1e-5) is None
    with native.switched(False):
        assert native_layer_norm.layer_norm(x, weight, bias, 1e-5) is None


def test_model_layer_norms_use_the_library_without_autograd_only(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """prediction.layers.layer_norm: the library's loop without autograd (the same values to
    float rounding), PyTorch's with autograd (gradients reach the affine)."""
    from prediction.layers import layer_norm

    computed = []
    library = native_layer_norm.layer_norm

    def spy(*args: object) -> torch.Tensor | None:
        out = library(*args)
        computed.append(out is not None)
        return out

    monkeypatch.setattr(native_layer_norm, "layer_norm", spy)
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
