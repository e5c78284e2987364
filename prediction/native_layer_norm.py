"""The inference layer norm as a compiled C loop (``hpnet_layer_norm`` of
:mod:`prediction.native`), for CPU float32.

PyTorch's CPU layer norm spends about 50 ns a row on rows as short as the small configuration's
32 (38 µs on ``[768, 32]``, a MARL step's shape, against 4 µs for an add of the same tensor), and
a streamed step makes 33 of them; the loop takes a quarter to two fifths of that.
:func:`prediction.layers.layer_norm` and the edge norms of :func:`prediction.layers.edge_terms`
call it without autograd.
"""

from __future__ import annotations

import torch

from prediction import native


def layer_norm(
    x: torch.Tensor, weight: torch.Tensor | None, bias: torch.Tensor | None, eps: float
) -> torch.Tensor | None:
    """``functional.layer_norm`` over the last dim by the library's loop, or None where it does
    not run (not available, ``x`` not contiguous float32 on the CPU, an affine that is not
    float32 of the last dim's size, contiguous): the same function to float rounding, a quarter
    to two fifths of the time on the small configuration's rows of 32 (9.7 against 25.6 µs on
    ``[768, 32]``, 26.5 against 96.3 µs on ``[3072, 32]``).

    Args:
        x: ``[..., D]``.
        weight, bias: ``[D]``, or both None: the normalisation alone.

    Returns:
        ``[..., D]`` contiguous.
    """
    if not native.available() or x.dtype != torch.float32 or not x.is_cpu or not x.is_contiguous():
        return None
    dim = x.shape[-1]
    affine = [t for t in (weight, bias) if t is not None]
    if len(affine) not in (0, 2) or any(
        t.dtype != torch.float32 or not t.is_cpu or t.shape != (dim,) or not t.is_contiguous()
        for t in affine
    ):
        return None
    out = torch.empty_like(x)
    native.library().hpnet_layer_norm(
        x.numel() // dim if dim else 0,
        dim,
        x.data_ptr(),
        None if weight is None else weight.data_ptr(),
        None if bias is None else bias.data_ptr(),
        eps,
        out.data_ptr(),
    )
    return out
