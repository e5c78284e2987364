"""Checkpoint files on disk: a digest of their content, and a checked read.

A checkpoint is a ``dict`` of tensors and plain data written with ``torch.save``. The writer
(:func:`training.checkpoint.save_checkpoint`) stores :func:`content_digest` of everything else
under :data:`DIGEST_KEY`; :func:`read_checkpoint` recomputes it, so a file whose tensors were
changed after writing (a flipped byte, which ``torch.load`` does not notice) is refused.

Files without a digest (written before it existed, such as the weights-only export shipped
as the procedural checkpoint until issue 14) still load: for them the zip archive's own CRC-32
of every member is checked instead, which catches the same corruption of the bytes (not a
deliberate rewrite).
"""

from __future__ import annotations

import hashlib
import math
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

DIGEST_KEY = "digest"
"""The key holding ``"sha256:<hex>"`` of :func:`content_digest`."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: unreadable, corrupted, malformed, or made for another
    config. The message names the file and, where there is one, the field."""


def _chunks(value: Any, where: str) -> Iterator[bytes]:
    """Canonical bytes of ``value`` (tensors by dtype, shape and raw bytes; plain data by type
    and ``repr``), depth first in insertion order."""
    stack: list[tuple[str, Any]] = [(where, value)]
    while stack:
        key, item = stack.pop()
        if isinstance(item, torch.Tensor):
            data = item.detach().cpu().contiguous()
            yield f"{key}:tensor:{data.dtype}:{list(data.shape)}:".encode()
            yield data.reshape(-1).view(torch.uint8).numpy().tobytes()
        elif isinstance(item, dict):
            yield f"{key}:dict:{len(item)}:".encode()
            stack.extend((f"{key}/{k!r}", v) for k, v in reversed(list(item.items())))
        elif isinstance(item, list | tuple):
            yield f"{key}:{type(item).__name__}:{len(item)}:".encode()
            stack.extend((f"{key}[{i}]", v) for i, v in reversed(list(enumerate(item))))
        else:
            yield f"{key}:{type(item).__name__}:{item!r}:".encode()


def content_digest(state: dict[str, Any]) -> str:
    """``"sha256:<hex>"`` of every entry of ``state`` except :data:`DIGEST_KEY`."""
    digest = hashlib.sha256()
    for chunk in _chunks({k: v for k, v in state.items() if k != DIGEST_KEY}, ""):
        digest.update(chunk)
    return f"sha256:{digest.hexdigest()}"


def _first_line(error: BaseException) -> str:
    """``"<type>: <first line of the message>"`` (torch's messages run over many lines)."""
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0]}" if text else type(error).__name__


def _check_zip(path: Path) -> None:
    """Refuse a zip checkpoint with a member whose CRC-32 does not match its bytes."""
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except Exception as error:  # zipfile raises many types for damaged headers
        raise CheckpointError(
            f"{path}: not a readable checkpoint (corrupted or truncated "
            f"file?): {_first_line(error)}"
        ) from None
    if bad is not None:
        raise CheckpointError(
            f"{path}: corrupted checkpoint: member {bad!r} fails its CRC-32 "
            "check (the bytes changed after the file was written)"
        )


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """A checkpoint's dict, read with ``torch.load(weights_only=True)`` and checked.

    With a :data:`DIGEST_KEY` entry the content must match it; without one, the zip members must
    match their CRC-32s.

    Raises:
        CheckpointError: a missing file, anything ``torch.load`` cannot read (a text file, a CSV,
            a truncated or corrupted archive, pickled code), a content that is not a dict, a
            malformed digest, or content that does not match it.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    if zipfile.is_zipfile(path):
        _check_zip(path)
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:  # torch.load raises many types for bad bytes
        raise CheckpointError(
            f"{path}: not a readable checkpoint (corrupted or truncated file, "
            f"or not a torch checkpoint?): {_first_line(error)}"
        ) from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: expected a checkpoint dict, found {type(state).__name__}")
    if DIGEST_KEY in state:
        stored = state[DIGEST_KEY]
        if not isinstance(stored, str) or not stored.startswith("sha256:"):
            raise CheckpointError(
                f"{path}: field 'digest': expected 'sha256:<hex>', got {_short(stored)}"
            )
        if content_digest(state) != stored:
            raise CheckpointError(
                f"{path}: corrupted checkpoint: its content does not match "
                "its digest (changed after the file was written)"
            )
    return state


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def describe(value: Any) -> str:
    """A short description of a malformed value for messages: its type and (cut) repr."""
    if isinstance(value, torch.Tensor):
        return f"a tensor of shape {list(value.shape)} and dtype {value.dtype}"
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    return f"{type(value).__name__} {_short(value)}"


def check_finite_weights(path: str | Path, weights: dict[str, Any]) -> None:
    """Refuse a ``state_dict`` with a NaN or inf in a floating-point tensor (a diverged run).

    Raises:
        CheckpointError: naming the file and the first such tensor.
    """
    for name, tensor in weights.items():
        if (
            isinstance(tensor, torch.Tensor)
            and tensor.is_floating_point()
            and not bool(torch.isfinite(tensor).all())
        ):
            raise CheckpointError(
                f"{path}: field 'model': tensor {name!r} holds NaN or inf "
                "values (expected finite weights; did the run diverge?)"
            )
