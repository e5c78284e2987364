"""The inference attention as one compiled C kernel (``native_attention.c``), for CPU float32.

:func:`prediction.layers._attend_without_grad` computes an attention in about ten tensor
operations: it sums the key and value terms into dense tensors, writes the scores, masks and
normalises them in place and contracts the weights with the values, a pass over memory each.
:func:`attend` computes the same in one pass that reads every term where it lies (a broadcast
term through a stride of 0), with no tensor written but the output. It is the same function to
float rounding (the sums are taken in another order). It makes a batched streamed step about a
fifth faster (``benchmarks/stream_step.py --switch kernel``: 0.81x of the step for eight streams).

The kernel is built on first use with the system's C compiler (``$CC``, else ``cc``; a second
or two) into a cache folder keyed by the source, the flags and the CPU (``$HPNET_NATIVE_CACHE``,
else ``$XDG_CACHE_HOME/hpnet-marl/native``, else ``~/.cache/hpnet-marl/native``), written
atomically; the fastest of :data:`_BUILDS` that the compiler accepts is kept. Where none
builds or the library does not load, a warning says why, once, and the PyTorch path runs:
results do not depend on the kernel beyond float rounding. ``HPNET_NATIVE_ATTENTION=0``
switches it off.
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
from pathlib import Path

import torch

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
def _kernel() -> ctypes._CFuncPtr | None:
    """The loaded kernel function, or None (not buildable or loadable: warned once)."""
    try:
        library = ctypes.CDLL(str(build()))
    except (OSError, RuntimeError) as error:
        warnings.warn(
            f"prediction.native_attention: the compiled attention is not available, the PyTorch "
            f"path runs instead ({error}); set {SWITCH}=0 to silence this",
            RuntimeWarning,
            stacklevel=3,
        )
        return None
    function = library.hpnet_attend
    function.restype = ctypes.c_int
    return function


def available() -> bool:
    """Whether :func:`attend` runs the kernel: switched on, and built and loaded (on the first
    call)."""
    return _switched_on and _kernel() is not None


def _longs(values: Sequence[int]) -> ctypes.Array:
    return (ctypes.c_int64 * len(values))(*values)


def _pointers(tensors: Sequence[torch.Tensor]) -> ctypes.Array:
    return (ctypes.c_void_p * len(tensors))(*(t.data_ptr() for t in tensors))


def _broadcast(sizes: Sequence[int]) -> int:
    """The broadcast size of one dim's ``sizes`` (each 1 or the same size; 0 wins)."""
    return 0 if 0 in sizes else max(sizes)


def attend(
    q: torch.Tensor,
    keys: Sequence[torch.Tensor],
    values: Sequence[torch.Tensor],
    mask: torch.Tensor | None,
) -> torch.Tensor | None:
    """Masked softmax attention of queries over summed key / value terms, by the kernel; None
    where the kernel does not run (not available, not float32 on the CPU, a head dim that is not
    contiguous, no term or more than :data:`MAX_TERMS`, more than :data:`MAX_OUTER` outer dims,
    a mask that is not bool).

    ``out[o, h] = sum_s softmax_s(q[o, h] . sum_t keys[t][o, s, h]) * sum_t values[t][o, s, h]``
    over the sources ``s`` where ``mask[o, s]``; zeros where no source is.

    Args:
        q: queries ``[*O, H, d]`` (``O``: the outer dims).
        keys, values: per term ``[*O, S, H, d]``; every dim but the head dim may be broadcast
            (size 1, or a stride of 0).
        mask: bool ``[*O, S]`` (broadcast like the terms), or None: every source attends.

    Returns:
        ``[*O, H, d]`` contiguous, ``O`` broadcast over the inputs.
    """
    tensors = [q, *keys, *values]
    outer_dims = q.dim() - 2
    if (
        not keys
        or len(keys) > MAX_TERMS
        or len(keys) != len(values)
        or outer_dims > MAX_OUTER
        or any(t.dtype != torch.float32 or t.device.type != "cpu" for t in tensors)
        or any(t.stride(-1) != 1 and t.shape[-1] > 1 for t in tensors)
        or (mask is not None and mask.dtype != torch.bool)
        or not available()
    ):
        return None
    shapes = [t.shape for t in tensors]
    if mask is not None:
        shapes.append(mask.shape)
    # broadcast by hand (torch.broadcast_shapes costs tens of microseconds a call); expand()
    # below refuses sizes that do not broadcast
    outer = [
        _broadcast(sizes) for sizes in zip(*(shape[:outer_dims] for shape in shapes), strict=True)
    ]
    sources = _broadcast([t.shape[outer_dims] for t in (*keys, *values)])
    heads, head_dim = q.shape[-2:]
    queries = q.expand(*outer, heads, head_dim)
    keys = [t.expand(*outer, sources, heads, head_dim) for t in keys]
    values = [t.expand(*outer, sources, heads, head_dim) for t in values]
    out = q.new_empty((*outer, heads, head_dim))
    mask_pointer, mask_strides = None, None
    if mask is not None:
        flags = mask.expand(*outer, sources).view(torch.uint8)
        mask_pointer, mask_strides = ctypes.c_void_p(flags.data_ptr()), _longs(flags.stride())
    status = _kernel()(
        ctypes.c_int64(outer_dims),
        _longs(outer),
        ctypes.c_int64(sources),
        ctypes.c_int64(heads),
        ctypes.c_int64(head_dim),
        ctypes.c_void_p(queries.data_ptr()),
        _longs(queries.stride()[:-1]),
        ctypes.c_int64(len(keys)),
        _pointers(keys),
        _longs([s for t in keys for s in t.stride()[:-1]]),
        _pointers(values),
        _longs([s for t in values for s in t.stride()[:-1]]),
        mask_pointer,
        mask_strides,
        ctypes.c_void_p(out.data_ptr()),
    )
    if status != 0:
        raise RuntimeError(f"prediction.native_attention: the kernel returned {status}")
    return out
