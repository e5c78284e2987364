"""The inference attention as one compiled C kernel (``hpnet_attend`` of
:mod:`prediction.native`), for CPU float32.

:func:`prediction.layers._attend_without_grad` computes an attention in about ten tensor
operations: it sums the key and value terms into dense tensors, writes the scores, masks and
normalises them in place and contracts the weights with the values, a pass over memory each.
:func:`attend` computes the same in one pass that reads every term where it lies (a broadcast
term through a stride of 0, a streamed step's past keys and values through their ring-buffer
cells), with no tensor written but the output. It is the same function to float rounding (the
sums are taken in another order). It made a batched streamed step about a fifth faster
(``benchmarks/stream_step.py --switch kernel``: 0.81x of the step for eight streams).
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import torch

from prediction import native
from prediction.native import longs
from prediction.stream_store import Operand, RingRows

MAX_TERMS = 4
"""Key / value terms the kernel sums (``MAX_TERMS`` in the C source)."""

MAX_OUTER = 12
"""Query dims the kernel iterates over (``MAX_OUTER`` in the C source)."""


def _data(operand: Operand) -> torch.Tensor:
    """The tensor whose data the kernel reads (a ring buffer for :class:`RingRows`)."""
    return operand.buffer if isinstance(operand, RingRows) else operand


def _cells(operand: Operand) -> torch.Tensor | None:
    """The table of cells a term is read through, or None for a tensor."""
    return operand.cells if isinstance(operand, RingRows) else None


def _pointers(operands: Sequence[Operand | None]) -> ctypes.Array:
    return (ctypes.c_void_p * len(operands))(
        *(None if t is None else _data(t).data_ptr() for t in operands)
    )


def _strides(tensor: torch.Tensor, pattern: str, letters: str) -> list[int]:
    """Element strides of ``tensor`` (dims named by ``pattern``, then more) for the dims named
    by ``letters``: 0 for a letter it lacks or holds at size 1 (broadcast)."""
    shape, stride = tensor.shape, tensor.stride()
    out = []
    for letter in letters:
        dim = pattern.find(letter)
        out.append(0 if dim < 0 or shape[dim] == 1 else stride[dim])
    return out


def _operand_strides(operand: Operand, pattern: str, letters: str) -> list[int]:
    """:func:`_strides` of a term's data for ``letters``, then its head stride; for
    :class:`RingRows` those of the buffer's dims after the cell (the letters of ``pattern``
    after the cells' own, 0 for those of the cells)."""
    if not isinstance(operand, RingRows):
        return [*_strides(operand, pattern, letters), operand.stride(-2)]
    cell_dims = operand.cells.dim()
    row = operand.buffer[0, 0]  # [..., H, d]: the dims after the cell
    return [*_strides(row, pattern[cell_dims:], letters), row.stride(-2)]


def _broadcast_sizes(
    inputs: Sequence[tuple[tuple[int, ...], str]], letters: str, what: str
) -> list[int]:
    """The broadcast size of each of ``letters`` over ``(shape, pattern)`` inputs (1 where none
    has the letter)."""
    sizes = []
    for letter in letters:
        size = 1
        for shape, pattern in inputs:
            dim = pattern.find(letter)
            if dim < 0 or shape[dim] == 1:
                continue
            if size not in (1, shape[dim]):
                raise ValueError(
                    f"native_attention.attend: {what} dim {letter!r} has sizes {size} and "
                    f"{shape[dim]}, which do not broadcast"
                )
            size = shape[dim]
        sizes.append(size)
    return sizes


@dataclass(frozen=True)
class _Layout:
    """What a call of the kernel takes besides the data pointers, for one layout of inputs
    (patterns, shapes, strides): the sizes and element strides, as ctypes values."""

    outer_dims: ctypes.c_int64
    outer: ctypes.Array
    sources: ctypes.c_int64
    heads: ctypes.c_int64
    head_dim: ctypes.c_int64
    q_strides: ctypes.Array
    terms: ctypes.c_int64
    key_strides: ctypes.Array
    value_strides: ctypes.Array
    mask_strides: ctypes.Array | None
    cell_strides: ctypes.Array
    key_rows: ctypes.Array
    value_rows: ctypes.Array
    out_shape: tuple[int, ...]


class _Inputs(NamedTuple):
    """One call's inputs, as :func:`attend` takes them."""

    q: torch.Tensor
    terms: Sequence[tuple[str, tuple[Operand, Operand]]]
    mask: torch.Tensor | None
    query_pattern: str
    mask_pattern: str


_LAYOUTS: dict[tuple, _Layout | None] = {}
"""The layouts seen so far (None: one the kernel does not compute), keyed by
:func:`_layout_key` (:func:`prediction.native.cached_layout`)."""


def _layout_key(inputs: _Inputs) -> tuple:
    """Everything a :class:`_Layout` depends on: the patterns and each input's shape, strides,
    dtype and whether it lies on the CPU (for :class:`RingRows`, those of the buffer and the
    cells)."""
    q, terms, mask, query_pattern, mask_pattern = inputs
    key: list = [query_pattern, mask_pattern, *(pattern for pattern, _ in terms)]
    for operand in (q, *(t for _, pair in terms for t in pair)):
        if isinstance(operand, RingRows):
            operand, cells = operand.buffer, operand.cells
            key += (cells.shape, cells.stride(), cells.dtype)
        key += (operand.shape, operand.stride(), operand.dtype, operand.is_cpu)
    if mask is not None:
        key += (mask.shape, mask.stride(), mask.dtype)
    return tuple(key)


def _declines(inputs: _Inputs) -> bool:
    """Whether the kernel does not compute these inputs (see :func:`attend`; a term's key and
    value are both tensors or both rows of the same cells, as :func:`attend` checks)."""
    q, terms, mask, query_pattern, mask_pattern = inputs
    outer_dims = len(query_pattern)
    if (
        not terms
        or len(terms) > MAX_TERMS
        or outer_dims > MAX_OUTER
        or q.dim() != outer_dims + 2
        or (mask is not None and (mask.dim() != len(mask_pattern) or mask.dtype != torch.bool))
    ):
        return True
    for pattern, (key, value) in terms:
        if isinstance(key, RingRows):
            if key.cells.dtype != torch.int64:
                return True
            for rows in (key, value):  # a flat cell must step whole slots
                buffer = rows.buffer
                if buffer.stride(0) != buffer.shape[1] * buffer.stride(1):
                    return True
        if any(len(t.shape) != len(pattern) + 2 for t in (key, value)):
            return True
    tensors = [q, *(_data(t) for _, pair in terms for t in pair)]
    return any(
        t.dtype != torch.float32
        or t.device.type != "cpu"
        or (t.stride(-1) != 1 and t.shape[-1] > 1)
        for t in tensors
    )


def _plan(inputs: _Inputs) -> _Layout | None:
    """The kernel's sizes and strides for these inputs, or None where it does not run them (see
    :func:`attend`)."""
    if _declines(inputs):
        return None
    q, terms, mask, query_pattern, mask_pattern = inputs
    named = query_pattern + "s"
    patterns = [pattern for pattern, _ in terms] + ([] if mask is None else [mask_pattern])
    for pattern in patterns:
        if any(letter not in named for letter in pattern):
            raise ValueError(
                f"native_attention.attend: pattern {pattern!r} names a dim that is neither the "
                f"source 's' nor one of the queries' {query_pattern!r}"
            )
    inputs = [(tuple(q.shape), query_pattern)]
    inputs += [(tuple(t.shape), pattern) for pattern, pair in terms for t in pair]
    if mask is not None:
        inputs.append((tuple(mask.shape), mask_pattern))
    outer = _broadcast_sizes(inputs, query_pattern, "a query")
    (sources,) = _broadcast_sizes(inputs[1:], "s", "the source")
    heads, head_dim = q.shape[-2:]
    key_strides, value_strides, cell_strides, key_rows, value_rows = [], [], [], [], []
    for pattern, (key, value) in terms:
        key_strides += _operand_strides(key, pattern, named)
        value_strides += _operand_strides(value, pattern, named)
        if isinstance(key, RingRows):
            cell_strides += _strides(key.cells, pattern[: key.cells.dim()], named)
            key_rows.append(key.buffer.stride(1))
            value_rows.append(value.buffer.stride(1))
        else:
            cell_strides += [0] * len(named)
            key_rows.append(0)
            value_rows.append(0)
    return _Layout(
        outer_dims=ctypes.c_int64(len(query_pattern)),
        outer=longs(outer),
        sources=ctypes.c_int64(sources),
        heads=ctypes.c_int64(heads),
        head_dim=ctypes.c_int64(head_dim),
        q_strides=longs([*_strides(q, query_pattern, query_pattern), q.stride(-2)]),
        terms=ctypes.c_int64(len(terms)),
        key_strides=longs(key_strides),
        value_strides=longs(value_strides),
        mask_strides=None if mask is None else longs(_strides(mask, mask_pattern, named)),
        cell_strides=longs(cell_strides),
        key_rows=longs(key_rows),
        value_rows=longs(value_rows),
        out_shape=(*outer, heads, head_dim),
    )


def attend(
    q: torch.Tensor,
    terms: Sequence[tuple[str, tuple[Operand, Operand]]],
    mask: torch.Tensor | None,
    query_pattern: str,
    mask_pattern: str,
) -> torch.Tensor | None:
    """Masked softmax attention of queries over summed key / value terms, by the kernel, in the
    layout of :func:`prediction.layers._attend_without_grad` (dims named by letters, ``s`` the
    source); None where the kernel does not run (not available, not float32 on the CPU, a head
    dim that is not contiguous, no term or more than :data:`MAX_TERMS`, more than
    :data:`MAX_OUTER` query dims, a tensor with other dims than its pattern names, a mask that
    is not bool, a term's key and value not both :class:`RingRows` of the same cells or both
    tensors).

    ``out[o, h] = sum_s softmax_s(q[o, h] . sum_t key_t[o, s, h]) * sum_t value_t[o, s, h]``
    over the sources ``s`` where ``mask[o, s]`` (``o`` the query dims); zeros where no source
    is. Every dim but the head dim may be broadcast (size 1); the inputs are read where they
    lie, through their strides, and :class:`RingRows` through their cells (the letters of the
    term's pattern name the cells' dims, then the buffer's after the cell). The sizes and
    strides of a layout are worked out once (:class:`_Layout`): a streamed frame makes the
    same ten calls every step.

    Args:
        q: queries ``[*query, H, d]`` (dims named by ``query_pattern``).
        terms: ``(pattern, (key, value))``, each ``[*pattern, H, d]``; every letter of
            ``pattern`` is ``s`` or one of ``query_pattern``.
        mask: bool ``[*mask]`` (dims named by ``mask_pattern``, letters as a term's), or None:
            every source attends.

    Returns:
        ``[*query, H, d]`` contiguous, the query dims broadcast over the inputs.

    Raises:
        ValueError: a pattern names a letter the queries do not have, or sizes that do not
            broadcast.
    """
    if not native.available():
        return None
    keys = [key for _, (key, _) in terms]
    values = [value for _, (_, value) in terms]
    if any(_cells(key) is not _cells(value) for key, value in zip(keys, values, strict=True)):
        return None  # the kernel reads a term's key and value through the same cells, or none
    inputs = _Inputs(q, terms, mask, query_pattern, mask_pattern)
    layout = native.cached_layout(_LAYOUTS, _layout_key(inputs), lambda: _plan(inputs))
    if layout is None:
        return None
    out = q.new_empty(layout.out_shape)
    cells = [_cells(key) for key in keys]
    status = native.library().hpnet_attend(
        layout.outer_dims,
        layout.outer,
        layout.sources,
        layout.heads,
        layout.head_dim,
        ctypes.c_void_p(q.data_ptr()),
        layout.q_strides,
        layout.terms,
        _pointers(keys),
        layout.key_strides,
        _pointers(values),
        layout.value_strides,
        None if mask is None else ctypes.c_void_p(mask.data_ptr()),  # bool: one byte, 0 or 1
        layout.mask_strides,
        _pointers(cells),
        layout.cell_strides,
        layout.key_rows,
        layout.value_rows,
        ctypes.c_void_p(out.data_ptr()),
    )
    if status != 0:
        raise RuntimeError(f"prediction.native_attention: the kernel returned {status}")
    return out
