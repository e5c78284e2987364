"""prediction.allocator: after keep_freed_memory, a large freed block stays in the heap.

Each case runs in a fresh interpreter (glibc's thresholds adapt to what a process has freed, and
the setting is process-wide): it mallocs and frees 16 MiB and reads ``mallinfo2`` before and
after (differences: importing the package has already filled the heap). With glibc's defaults
the block is mapped on its own and unmapped on free; kept, it comes from the heap and the heap
is not trimmed after it is freed. The heap grows by a little less than the block where free
space already at its top serves the block's first pages (8 KiB less on one CI machine), so the
heap's growth is compared with the block's size less ``TOP_SLACK``.
"""

from __future__ import annotations

import ctypes
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TOP_SLACK = 1 << 20
"""Bytes of the block that free space already at the heap's top may have served."""

PROBE = """
import ctypes, json, sys
from prediction.allocator import keep_freed_memory

class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
libc.malloc.restype = ctypes.c_void_p
libc.free.argtypes = [ctypes.c_void_p]
kept = keep_freed_memory() if sys.argv[1] == "keep" else None
size = 16 << 20
before = libc.mallinfo2()
block = libc.malloc(size)
ctypes.memset(block, 1, size)
during = libc.mallinfo2()
libc.free(block)
after = libc.mallinfo2()
print(json.dumps({
    "kept": kept,
    "mapped": during.hblkhd - before.hblkhd,
    "heap_kept": after.arena - before.arena,
}))
"""


def _glibc_with_mallinfo2() -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        ctypes.CDLL("libc.so.6").mallinfo2  # noqa: B018
    except (OSError, AttributeError):
        return False
    return True


def _probe(mode: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", PROBE, mode],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout)


@pytest.mark.skipif(not _glibc_with_mallinfo2(), reason="needs glibc >= 2.33 (mallinfo2)")
def test_kept_block_comes_from_the_heap_and_stays_there() -> None:
    size = 16 << 20
    default, kept = _probe("default"), _probe("keep")
    assert default["mapped"] >= size  # its own mapping, given back on free
    assert default["heap_kept"] < size - TOP_SLACK
    assert kept["kept"] is True
    assert kept["mapped"] < size  # from the heap
    assert kept["heap_kept"] >= size - TOP_SLACK  # freed, not trimmed: the next step reuses it
