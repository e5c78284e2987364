"""The inference attention as one compiled C kernel (``native_attention.c``), for CPU float32.

:func:`prediction.layers._attend_without_grad` computes an attention in about ten tensor
operations: it sums the key and value terms into dense tensors, writes the scores, masks and
normalises them in place and contracts the weights with the values, a pass over memory each.
:func:`attend` computes the same in one pass that reads every term where it lies (a broadcast
term through a stride of 0), with no tensor written but the output. It is the same function to
float rounding (the sums are taken in another order). It makes a batched streamed step about a
fifth faster (``benchmarks/stream_step.py --switch kernel``: 0.81x of the step for eight streams).
The same library holds the inference layer norm (:func:`layer_norm`): PyTorch's CPU kernel spends
about 50 ns a row on the small configuration's rows of 32, the library's loop about a quarter.

The kernel is built on first use with the system's C compiler (``$CC``, else ``cc``; a second
or two) into a cache folder keyed by the source, the flags and the CPU (``$HPNET_NATIVE_CACHE``,
else ``$XDG_CACHE_HOME/hpnet-marl/native``, else ``~/.cache/hpnet-marl/native``), written
atomically; the fastest of :data:`_BUILDS` that the compiler accepts is kept. Where none
builds or the library does not load, a warning says why, once, and the PyTorch path runs:
results do not depend on the kernel beyond float rounding. ``HPNET_NATIVE_ATTENTION=0``
switches it off (the attention and the layer norm).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import os
import platform
import shlex
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from prediction.stream_store import Operand, RingRows

SWITCH = "HPNET_NATIVE_ATTENTION"
"""Environment variable; ``0`` switches the kernel off."""

CACHE = "HPNET_NATIVE_CACHE"
"""Environment variable naming the folder of built kernels."""

SOURCE = Path(__file__).with_suffix(".c")

MAX_TERMS = 4
"""Key / value terms the kernel sums (``MAX_TERMS`` in the C source)."""

MAX_OUTER = 12
"""Query dims the kernel iterates over (``MAX_OUTER`` in the C source)."""

_BUILDS = (
    # fast-math: the head-dim sums reassociated and the exponential vectorised (glibc's libmvec).
    # The object is compiled with it and linked without: linked with it, gcc adds start-up code
    # that flushes denormals to zero in the whole process.
    (("-O3", "-fPIC", "-march=native", "-ffast-math"), ("-lmvec", "-lm")),
    (("-O3", "-fPIC", "-march=native"), ("-lm",)),
    (("-O3", "-fPIC"), ("-lm",)),
)
"""Compile flags and link libraries, tried in order until one builds."""


def _cpu_signature() -> str:
    """The CPU a ``-march=native`` build is tied to (model and feature flags, where known)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return f"{platform.machine()} {platform.processor()}"
    keys = ("model name", "flags", "Features", "CPU part")
    found = {line.split(":")[0].strip(): line for line in lines if ":" in line}
    return "\n".join(found[key] for key in keys if key in found) or platform.machine()


def _cache_folder() -> Path:
    if os.environ.get(CACHE):
        return Path(os.environ[CACHE])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "hpnet-marl" / "native"


def _run(command: Sequence[str]) -> str | None:
    """Run a compiler command; None, or its complaint."""
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as error:
        return str(error)
    return None if done.returncode == 0 else (done.stderr.strip() or f"exit {done.returncode}")


def build() -> Path:
    """The built kernel's path, building it first where the cache lacks it.

    Raises:
        RuntimeError: no C compiler, or every build failed (the compiler's messages included).
    """
    compiler = shlex.split(os.environ.get("CC", "")) or [shutil.which("cc") or "gcc"]
    source = SOURCE.read_bytes()
    folder = _cache_folder()
    folder.mkdir(parents=True, exist_ok=True)
    targets = []
    for flags, libraries in _BUILDS:
        stamp = "\n".join([*compiler, *flags, *libraries, _cpu_signature()]).encode()
        digest = hashlib.sha256(source + stamp).hexdigest()[:16]
        targets.append((flags, libraries, folder / f"hpnet_attention_{digest}.so"))
    for *_, target in targets:  # the best build already made
        if target.is_file():
            return target
    complaints = []
    for flags, libraries, target in targets:
        with tempfile.TemporaryDirectory(dir=folder) as scratch:
            obj, built = Path(scratch) / "attention.o", Path(scratch) / target.name
            complaint = _run([*compiler, *flags, "-c", str(SOURCE), "-o", str(obj)]) or _run(
                [*compiler, "-shared", str(obj), "-o", str(built), *libraries]
            )
            if complaint is None:
                os.replace(built, target)  # atomic: a reader sees no half-written library
                return target
        complaints.append(f"{' '.join(compiler)} {' '.join(flags)}: {complaint}")
    raise RuntimeError("building the kernel failed:\n" + "\n".join(complaints))


_switched_on = os.environ.get(SWITCH, "1") != "0"


@contextlib.contextmanager
def switched(on: bool) -> Iterator[None]:
    """Within the block :func:`attend` runs the kernel (``on``, where it is available) or
    returns None (``not on``, the PyTorch path): for comparisons in one process."""
    global _switched_on
    before, _switched_on = _switched_on, on
    try:
        yield
    finally:
        _switched_on = before


@functools.cache
def _library() -> ctypes.CDLL | None:
    """The loaded library, or None (not buildable or loadable: warned once)."""
    try:
        library = ctypes.CDLL(str(build()))
    except (OSError, RuntimeError) as error:
        warnings.warn(
            f"prediction.native_attention: the compiled attention is not available, the PyTorch "
            f"path runs instead ({error}); set {SWITCH}=0 to silence this",
            RuntimeWarning,
            stacklevel=4,
        )
        return None
    for function in (library.hpnet_attend, library.hpnet_layer_norm, library.hpnet_edge_features):
        function.restype = ctypes.c_int
    library.hpnet_layer_norm.argtypes = [
        ctypes.c_int64,
        ctypes.c_int64,
        ctypes.c_void_p,
        ctypes.c_void_p,
        ctypes.c_void_p,
        ctypes.c_float,
        ctypes.c_void_p,
    ]
    return library


def _kernel() -> ctypes._CFuncPtr | None:
    """The loaded attention kernel, or None (see :func:`_library`)."""
    library = _library()
    return None if library is None else library.hpnet_attend


def available() -> bool:
    """Whether :func:`attend` runs the kernel: switched on, and built and loaded (on the first
    call)."""
    return _switched_on and _kernel() is not None


def _longs(values: Sequence[int]) -> ctypes.Array:
    return (ctypes.c_int64 * len(values))(*values)


def _data(operand: Operand) -> torch.Tensor:
    """The tensor whose data the kernel reads (a ring buffer for :class:`RingRows`)."""
    return operand.buffer if isinstance(operand, RingRows) else operand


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


_LAYOUTS: dict[tuple, _Layout | None] = {}
"""The layouts seen so far (None: one the kernel does not compute), keyed by
:func:`_layout_key`; cleared when it holds :data:`_MAX_LAYOUTS`."""

_MAX_LAYOUTS = 1024


def _layout_key(
    operands: Sequence[Operand],
    patterns: Sequence[str],
    mask: torch.Tensor | None,
    query_pattern: str,
    mask_pattern: str,
) -> tuple:
    """Everything a :class:`_Layout` depends on: the patterns and each input's shape, strides,
    dtype and whether it lies on the CPU (for :class:`RingRows`, those of the buffer and the
    cells)."""
    key: list = [query_pattern, mask_pattern, *patterns]
    for operand in operands:
        if isinstance(operand, RingRows):
            operand, cells = operand.buffer, operand.cells
            key += (cells.shape, cells.stride(), cells.dtype)
        key += (operand.shape, operand.stride(), operand.dtype, operand.is_cpu)
    if mask is not None:
        key += (mask.shape, mask.stride(), mask.dtype)
    return tuple(key)


def _declines(
    q: torch.Tensor,
    terms: Sequence[tuple[str, tuple[Operand, Operand]]],
    mask: torch.Tensor | None,
    query_pattern: str,
    mask_pattern: str,
) -> bool:
    """Whether the kernel does not compute these inputs (see :func:`attend`)."""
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
        if isinstance(key, RingRows) != isinstance(value, RingRows):
            return True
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


def _plan(
    q: torch.Tensor,
    terms: Sequence[tuple[str, tuple[Operand, Operand]]],
    mask: torch.Tensor | None,
    query_pattern: str,
    mask_pattern: str,
) -> _Layout | None:
    """The kernel's sizes and strides for these inputs, or None where it does not run them (see
    :func:`attend`)."""
    if _declines(q, terms, mask, query_pattern, mask_pattern):
        return None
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
        outer=_longs(outer),
        sources=ctypes.c_int64(sources),
        heads=ctypes.c_int64(heads),
        head_dim=ctypes.c_int64(head_dim),
        q_strides=_longs([*_strides(q, query_pattern, query_pattern), q.stride(-2)]),
        terms=ctypes.c_int64(len(terms)),
        key_strides=_longs(key_strides),
        value_strides=_longs(value_strides),
        mask_strides=None if mask is None else _longs(_strides(mask, mask_pattern, named)),
        cell_strides=_longs(cell_strides),
        key_rows=_longs(key_rows),
        value_rows=_longs(value_rows),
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
    if not available():
        return None
    keys = [key for _, (key, _) in terms]
    values = [value for _, (_, value) in terms]
    if any(
        isinstance(key, RingRows)
        and (not isinstance(value, RingRows) or key.cells is not value.cells)
        for key, value in zip(keys, values, strict=True)
    ):
        return None  # the kernel reads a term's key and value through the same cells
    cache_key = _layout_key(
        [q, *keys, *values], [pattern for pattern, _ in terms], mask, query_pattern, mask_pattern
    )
    if cache_key in _LAYOUTS:
        layout = _LAYOUTS[cache_key]
    else:
        layout = _plan(q, terms, mask, query_pattern, mask_pattern)
        if len(_LAYOUTS) >= _MAX_LAYOUTS:
            _LAYOUTS.clear()
        _LAYOUTS[cache_key] = layout
    if layout is None:
        return None
    out = q.new_empty(layout.out_shape)
    cells = [key.cells if isinstance(key, RingRows) else None for key in keys]
    status = _kernel()(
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


def layer_norm(
    x: torch.Tensor, weight: torch.Tensor | None, bias: torch.Tensor | None, eps: float
) -> torch.Tensor | None:
    """``functional.layer_norm`` over the last dim by the library's loop, or None where it does
    not run (not available, ``x`` not contiguous float32 on the CPU, an affine that is not
    float32 of the last dim's size, contiguous): the same function to float rounding, about a
    quarter of the time on the small configuration's rows of 32 (PyTorch's CPU kernel spends
    about 50 ns a row).

    Args:
        x: ``[..., D]``.
        weight, bias: ``[D]``, or both None: the normalisation alone.

    Returns:
        ``[..., D]`` contiguous.
    """
    if not available() or x.dtype != torch.float32 or not x.is_cpu or not x.is_contiguous():
        return None
    dim = x.shape[-1]
    affine = [t for t in (weight, bias) if t is not None]
    if len(affine) not in (0, 2) or any(
        t.dtype != torch.float32 or not t.is_cpu or t.shape != (dim,) or not t.is_contiguous()
        for t in affine
    ):
        return None
    out = torch.empty_like(x)
    _library().hpnet_layer_norm(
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
        outer=_longs(list(outer)),
        strides=_longs([s for field in fields for s in field]),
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
        not available()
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
    if key in _FEATURE_LAYOUTS:
        layout = _FEATURE_LAYOUTS[key]
    else:
        layout = _feature_layout(positions, angles, time_delta)
        if len(_FEATURE_LAYOUTS) >= _MAX_LAYOUTS:
            _FEATURE_LAYOUTS.clear()
        _FEATURE_LAYOUTS[key] = layout
    if layout is None:
        return None
    out = src_position.new_empty(layout.out_shape)
    pointers = []
    for position, (cos, sin) in zip(positions, (angles[:2], angles[2:]), strict=True):
        x = position.data_ptr()
        pointers += [x, x + position.element_size() * position.stride(-1), cos.data_ptr()]
        pointers.append(sin.data_ptr())
    pointers.append(None if time_delta is None else time_delta.data_ptr())
    status = _library().hpnet_edge_features(
        layout.outer_dims,
        layout.outer,
        (ctypes.c_void_p * 9)(*pointers),
        layout.strides,
        ctypes.c_void_p(out.data_ptr()),
    )
    if status != 0:
        raise RuntimeError(f"prediction.native_attention: the edge features returned {status}")
    return out
