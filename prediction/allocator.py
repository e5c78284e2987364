"""Keep freed memory in the process: glibc ``malloc`` settings for PyTorch on CPU.

PyTorch's CPU tensors come from ``malloc``. With its defaults glibc serves a request above the
mmap threshold with fresh pages from the kernel and unmaps them on free, and gives the top of
its heap back to the kernel once more than the trim threshold is free. A streamed HPNet step
allocates and frees a few hundred tensors, several of them above 128 KiB (a batched step's
per-mode history keys are about 1.4 MB), so until glibc has raised its threshold (it does so
each time it frees a mapped block, up to 32 MiB) each step pays again for page faults and zeroed
pages. :func:`keep_freed_memory` fixes both thresholds high from the start: freed blocks stay in
the heap and the next step reuses them. Outputs do not change (only where memory comes from);
the process keeps up to ``trim_threshold`` bytes of freed memory it could have returned. It
helps a process that has not yet freed such blocks (a fresh one that only streams) and changes
nothing once glibc's own threshold has risen.

Measured in ``docs/marl.md`` ("The allocator, whom the agents hit, a lane keeper that stays on
the road"); ``benchmarks/model.py --malloc default`` and ``benchmarks/forecast_env.py --malloc
default`` measure without it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1
"""glibc ``mallopt`` parameter: free bytes at the heap's top before it is given back."""
M_MMAP_THRESHOLD = -3
"""glibc ``mallopt`` parameter: requests of at least this many bytes are served by ``mmap``."""

MMAP_THRESHOLD = 32 << 20
"""32 MiB, the largest threshold glibc's own dynamic adjustment reaches on 64-bit machines."""
TRIM_THRESHOLD = 256 << 20
"""256 MiB of freed memory kept for reuse before the heap's top is trimmed."""


def keep_freed_memory(
    mmap_threshold: int = MMAP_THRESHOLD, trim_threshold: int = TRIM_THRESHOLD
) -> bool:
    """Set glibc's mmap and trim thresholds for this process (see the module docstring).

    Args:
        mmap_threshold: bytes; smaller requests come from the heap.
        trim_threshold: bytes of free memory at the heap's top kept before trimming.

    Returns:
        True where both were set; False where the C library is not glibc (macOS, musl), which
        is left as it is.
    """
    if not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c") or "libc.so.6"
    try:
        libc = ctypes.CDLL(name)
        libc.gnu_get_libc_version  # noqa: B018 - only glibc has it
    except (OSError, AttributeError):
        return False
    libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    done = libc.mallopt(M_MMAP_THRESHOLD, mmap_threshold) == 1
    return libc.mallopt(M_TRIM_THRESHOLD, trim_threshold) == 1 and done
