"""The inference layer norm and relative edge features as compiled C loops
(``hpnet_layer_norm``, ``hpnet_edge_features`` of :mod:`prediction.native`), for CPU float32.

Both are small arithmetic done in many small tensor operations on the PyTorch path: PyTorch's
CPU layer norm spends about 50 ns a row on rows as short as the small configuration's 32 (the
loop a quarter to two fifths of that), and :func:`prediction.geometry.edge_features` takes
some thirty operations an edge set. Each is the same function as the PyTorch path to float rounding;
:func:`prediction.layers.layer_norm`, the edge norms of :func:`prediction.layers.edge_terms`
and :func:`prediction.geometry.edge_features` call them without autograd.
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from prediction import native
from prediction.native import MAX_OUTER, longs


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


@dataclass(frozen=True)
class _FeatureLayout:
    """The broadcast sizes and each field's strides of one :func:`edge_features` layout."""

    outer_dims: ctypes.c_int64
    outer: ctypes.Array
    strides: ctypes.Array
    out_shape: tuple[int, ...]


_FEATURE_LAYOUTS: dict[tuple, _FeatureLayout | None] = {}
"""The layouts seen so far (:func:`prediction.native.cached_layout`)."""


def _field_strides(shape: Sequence[int], stride: Sequence[int], outer: Sequence[int]) -> list[int]:
    """The element strides over the broadcast dims ``outer`` of a field of ``shape`` (aligned on
    the right, as broadcasting does): 0 where it lacks the dim or holds it at size 1."""
    lead = len(outer) - len(shape)
    return [0 if p < lead or shape[p - lead] == 1 else stride[p - lead] for p in range(len(outer))]


def _feature_layout(
    positions: Sequence[torch.Tensor], angles: Sequence[torch.Tensor], time: torch.Tensor | None
) -> _FeatureLayout | None:
    """The layout of two ``[..., 2]`` positions (source, target), four ``[...]`` heading
    cosines / sines (source cos, sin, target cos, sin) and a time difference (or None)."""
    scalars = [*angles, *([] if time is None else [time])]
    try:
        outer = torch.broadcast_shapes(
            *(p.shape[:-1] for p in positions), *(t.shape for t in scalars)
        )
    except RuntimeError:
        return None  # let geometry's path raise its own error
    if len(outer) > MAX_OUTER:
        return None
    source, target = (_field_strides(p.shape[:-1], p.stride()[:-1], outer) for p in positions)
    fields = [source, source, *(_field_strides(t.shape, t.stride(), outer) for t in angles[:2])]
    fields += [target, target, *(_field_strides(t.shape, t.stride(), outer) for t in angles[2:])]
    fields.append(
        [0] * len(outer) if time is None else _field_strides(time.shape, time.stride(), outer)
    )
    return _FeatureLayout(
        outer_dims=ctypes.c_int64(len(outer)),
        outer=longs(list(outer)),
        strides=longs([s for field in fields for s in field]),
        out_shape=(*outer, 5 if time is None else 6),
    )


def edge_features(
    src_position: torch.Tensor,
    src_heading: torch.Tensor,
    dst_position: torch.Tensor,
    dst_heading: torch.Tensor,
    time_delta: torch.Tensor | None = None,
) -> torch.Tensor | None:
    """:func:`prediction.geometry.edge_features` by the library, in one pass over the
    broadcast inputs (the same function to float rounding: the relative heading's cosine and
    sine come from the headings' by the angle-difference identities); None where it does not
    run (not available, an input not float32 on the CPU, positions whose last dim is not 2,
    shapes that do not broadcast or more than :data:`MAX_OUTER` dims)."""
    inputs = (src_position, src_heading, dst_position, dst_heading)
    inputs += () if time_delta is None else (time_delta,)
    if (
        not native.available()
        or any(t.dtype != torch.float32 or not t.is_cpu for t in inputs)
        or src_position.shape[-1:] != (2,)
        or dst_position.shape[-1:] != (2,)
    ):
        return None
    angles = [
        torch.cos(src_heading),
        torch.sin(src_heading),
        torch.cos(dst_heading),
        torch.sin(dst_heading),
    ]
    positions = (src_position, dst_position)
    key = tuple((t.shape, t.stride()) for t in (*positions, *angles))
    key += () if time_delta is None else ((time_delta.shape, time_delta.stride()),)
    layout = native.cached_layout(
        _FEATURE_LAYOUTS, key, lambda: _feature_layout(positions, angles, time_delta)
    )
    if layout is None:
        return None
    out = src_position.new_empty(layout.out_shape)
    pointers = []
    for position, (cos, sin) in zip(positions, (angles[:2], angles[2:]), strict=True):
        x = position.data_ptr()
        pointers += [x, x + position.element_size() * position.stride(-1), cos.data_ptr()]
        pointers.append(sin.data_ptr())
    pointers.append(None if time_delta is None else time_delta.data_ptr())
    status = native.library().hpnet_edge_features(
        layout.outer_dims,
        layout.outer,
        (ctypes.c_void_p * 9)(*pointers),
        layout.strides,
        ctypes.c_void_p(out.data_ptr()),
    )
    if status != 0:
        raise RuntimeError(f"prediction.native_ops: the edge features returned {status}")
    return out
