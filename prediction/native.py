"""The compiled inference kernels (``native.c``): built on first use, cached, loaded.

Two kernels make a streamed HPNet step cheaper without autograd, each the same function as the
PyTorch path to float rounding: the attention over summed key / value terms
(:mod:`prediction.native_attention`) and the layer norm of short rows
(:mod:`prediction.native_layer_norm`). Training never uses them.

The library is built on first use with the system's C compiler (``$CC``, else ``cc``; a second
or two) into a cache folder keyed by the source, the flags and the CPU (``$HPNET_NATIVE_CACHE``,
else ``$XDG_CACHE_HOME/hpnet-marl/native``, else ``~/.cache/hpnet-marl/native``), written
atomically; the fastest of :data:`_BUILDS` that the compiler accepts is kept, and it is loaded
with ``ctypes`` (no torch headers, no build step at install). Where none builds or the library
does not load, a warning says why, once, and the PyTorch paths run. ``HPNET_NATIVE_ATTENTION=0``
switches every kernel off (:func:`switched` within a block).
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
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TypeVar

SWITCH = "HPNET_NATIVE_ATTENTION"
"""Environment variable; ``0`` switches the kernels off."""

CACHE = "HPNET_NATIVE_CACHE"
"""Environment variable naming the folder of built kernels."""

SOURCE = Path(__file__).with_suffix(".c")
"""The library's C source."""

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
    """The built library's path, building it first where the cache lacks it.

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
        targets.append((flags, libraries, folder / f"hpnet_native_{digest}.so"))
    for *_, target in targets:  # the best build already made
        if target.is_file():
            return target
    complaints = []
    for flags, libraries, target in targets:
        with tempfile.TemporaryDirectory(dir=folder) as scratch:
            obj, built = Path(scratch) / "native.o", Path(scratch) / target.name
            complaint = _run([*compiler, *flags, "-c", str(SOURCE), "-o", str(obj)]) or _run(
                [*compiler, "-shared", str(obj), "-o", str(built), *libraries]
            )
            if complaint is None:
                os.replace(built, target)  # atomic: a reader sees no half-written library
                return target
        complaints.append(f"{' '.join(compiler)} {' '.join(flags)}: {complaint}")
    raise RuntimeError("building the native library failed:\n" + "\n".join(complaints))


_switched_on = os.environ.get(SWITCH, "1") != "0"


@contextlib.contextmanager
def switched(on: bool) -> Iterator[None]:
    """Within the block the kernels run (``on``, where the library is available) or their
    wrappers return None (``not on``: the PyTorch paths run), for comparisons in one process."""
    global _switched_on
    before, _switched_on = _switched_on, on
    try:
        yield
    finally:
        _switched_on = before


@functools.cache
def library() -> ctypes.CDLL | None:
    """The loaded library, or None (not buildable or loadable: warned once); each function
    returns 0, or a status the wrappers raise on."""
    try:
        loaded = ctypes.CDLL(str(build()))
    except (OSError, RuntimeError) as error:
        warnings.warn(
            f"prediction.native: the compiled inference kernels are not available, the PyTorch "
            f"paths run instead ({error}); set {SWITCH}=0 to silence this",
            RuntimeWarning,
            stacklevel=4,
        )
        return None
    for function in (loaded.hpnet_attend, loaded.hpnet_layer_norm):
        function.restype = ctypes.c_int
    loaded.hpnet_layer_norm.argtypes = [
        ctypes.c_int64,
        ctypes.c_int64,
        ctypes.c_void_p,
        ctypes.c_void_p,
        ctypes.c_void_p,
        ctypes.c_float,
        ctypes.c_void_p,
    ]
    return loaded


def available() -> bool:
    """Whether the kernels run: switched on, and the library built and loaded (on the first
    call)."""
    return _switched_on and library() is not None


def longs(values: Sequence[int]) -> ctypes.Array:
    """``values`` as a C array of int64."""
    return (ctypes.c_int64 * len(values))(*values)


MAX_LAYOUTS = 1024
"""Layouts each kernel's wrapper keeps (its sizes and strides per input layout); it forgets
them all when it holds this many."""

_LayoutT = TypeVar("_LayoutT")


def cached_layout(
    layouts: dict[tuple, _LayoutT | None], key: tuple, plan: Callable[[], _LayoutT | None]
) -> _LayoutT | None:
    """``layouts[key]``, made by ``plan()`` the first time (None: inputs the kernel does not
    compute); ``layouts`` is emptied when it holds :data:`MAX_LAYOUTS`."""
    if key in layouts:
        return layouts[key]
    layout = plan()
    if len(layouts) >= MAX_LAYOUTS:
        layouts.clear()
    layouts[key] = layout
    return layout
