"""A folder's whole content, to check that a refused command left it exactly as it was."""

from __future__ import annotations

from pathlib import Path


def file_tree(folder: Path) -> dict[str, bytes | None]:
    """Every path under ``folder`` (relative, as text) with its bytes, None for folders; {} when
    ``folder`` is absent."""
    if not folder.exists():
        return {}
    return {
        str(p.relative_to(folder)): None if p.is_dir() else p.read_bytes()
        for p in sorted(folder.rglob("*"))
    }
