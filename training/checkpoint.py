"""Checkpoints: written atomically, read with ``torch.load(weights_only=True)``.

A checkpoint is a dict of plain data and tensors only, so loading it runs no pickled code:

================== ===============================================================
key                content
================== ===============================================================
``format``         :data:`FORMAT` (an int), bumped when the layout changes
``model``          the model's ``state_dict``
``optimizer``      the optimiser's ``state_dict`` (absent in a weights-only export)
``scheduler``      the LR scheduler's ``state_dict``
``scaler``         the fp16 gradient scaler's ``state_dict`` (or None)
``epoch``          epochs completed
``step``           optimiser steps completed
``rng``            :func:`rng_state`: torch CPU / CUDA, numpy and Python RNG states
``train_config``   :meth:`training.config.TrainConfig.to_dict`
``model_config``   :meth:`prediction.HPNetConfig.to_dict`
``best``           ``{"minJointFDE": float, "epoch": int}`` of the best epoch so far
``digest``         ``"sha256:<hex>"`` of everything above
                   (:func:`prediction.checkpoint_file.content_digest`)
================== ===============================================================

:func:`load_checkpoint` recomputes the digest and refuses a file whose content changed after it
was written. Checkpoints written before the digest existed (and the weights-only exports of
``hpnet_marl/assets``, which hold only ``model`` and ``model_config``) have none and still load;
their zip members' CRC-32s are checked instead. :func:`check_training_state` checks every field a
resumed run uses.
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from prediction import HPNetConfig
from prediction.checkpoint_file import (
    DIGEST_KEY,
    CheckpointError,
    content_digest,
    describe,
    read_checkpoint,
)

__all__ = [
    "FORMAT",
    "CheckpointError",
    "check_model_config",
    "check_training_state",
    "load_checkpoint",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
]

FORMAT = 1


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically.

    The data goes to a temporary file in the same folder, is flushed to disk, then replaces
    ``path`` with :func:`os.replace`; a failure at any point leaves an existing ``path`` untouched
    and removes the temporary file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        content = {"format": FORMAT, **{k: v for k, v in state.items() if k != DIGEST_KEY}}
        content[DIGEST_KEY] = content_digest(content)
        with os.fdopen(handle, "wb") as file:
            torch.save(content, file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise


def load_checkpoint(
    path: str | Path, map_location: str | torch.device = "cpu", *, allow_export: bool = False
) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True`` and check its digest
    (:func:`prediction.checkpoint_file.read_checkpoint`).

    Args:
        path: the file.
        map_location: where tensors go.
        allow_export: also accept a weights-only export without ``format`` (``model`` and
            ``model_config`` only, as ``hpnet_marl/assets`` ships).

    Raises:
        CheckpointError: the file is missing, unreadable, corrupted (digest or CRC), or not a
            checkpoint of this format.
    """
    state = read_checkpoint(path, map_location)
    if allow_export and "format" not in state and {"model", "model_config"} <= set(state):
        return state
    if state.get("format") != FORMAT:
        raise CheckpointError(
            f"{path}: expected a checkpoint of format {FORMAT}, found {state.get('format')!r}"
        )
    return state


def check_model_config(path: str | Path, state: dict[str, Any], model_config: dict) -> None:
    """Raise :class:`CheckpointError` naming each model field that differs from ``model_config``
    (a field the checkpoint lacks, being older than the field, counts as its default)."""
    stored = state.get("model_config")
    if not isinstance(stored, dict):
        raise CheckpointError(f"{path}: the checkpoint holds no model_config")
    # A field added to HPNetConfig after the checkpoint was written has its default there.
    defaults = HPNetConfig().to_dict()
    stored = {**{k: v for k, v in defaults.items() if k in model_config}, **stored}
    keys = sorted(set(stored) | set(model_config))
    missing = "<missing>"
    differ = [
        f"{k}: checkpoint {stored.get(k, missing)!r} vs run {model_config.get(k, missing)!r}"
        for k in keys
        if stored.get(k, missing) != model_config.get(k, missing)
    ]
    if differ:
        raise CheckpointError(
            f"{path}: the checkpoint was made with another model config; differences: "
            + "; ".join(differ)
        )


def check_training_state(path: str | Path, state: dict[str, Any]) -> None:
    """Check every field a resumed run reads (types, ranges, and that ``rng`` can be restored).

    Raises:
        CheckpointError: naming the first missing or malformed field.
    """

    def bad(field: str, expected: str) -> CheckpointError:
        got = describe(state[field]) if field in state else "nothing (the field is missing)"
        return CheckpointError(f"{path}: field {field!r}: expected {expected}, got {got}")

    for field in ("model", "optimizer", "scheduler", "train_config", "model_config", "rng", "best"):
        if not isinstance(state.get(field), dict):
            raise bad(field, "a dict")
    if not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state["model"].items()
    ):
        raise bad("model", "a state_dict of named tensors")
    optimizer = state["optimizer"]
    if not (
        isinstance(optimizer.get("state"), dict)
        and isinstance(optimizer.get("param_groups"), list)
        and all(isinstance(g, dict) for g in optimizer["param_groups"])
    ):
        raise bad("optimizer", "an optimizer state_dict with 'state' and 'param_groups'")
    if "scaler" in state and state["scaler"] is not None and not isinstance(state["scaler"], dict):
        raise bad("scaler", "None or a GradScaler state_dict")
    for field in ("epoch", "step"):
        value = state.get(field)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise bad(field, "an integer >= 0")
    last_epoch = state["scheduler"].get("last_epoch")
    if (
        not isinstance(last_epoch, int)
        or isinstance(last_epoch, bool)
        or (last_epoch != state["step"])
    ):
        raise CheckpointError(
            f"{path}: field 'scheduler': expected a scheduler state_dict whose "
            f"last_epoch equals step {state['step']}, got "
            f"{describe(last_epoch)}"
        )
    sums = state.get("sums")
    if not (
        isinstance(sums, torch.Tensor)
        and sums.dtype == torch.float64
        and sums.shape == (5,)
        and bool(torch.isfinite(sums).all())
    ):
        raise bad("sums", "a finite float64 tensor of shape [5]")
    best = state["best"]
    fde, epoch = best.get("minJointFDE"), best.get("epoch")
    if not (
        isinstance(fde, float)
        and not math.isnan(fde)
        and isinstance(epoch, int)
        and not isinstance(epoch, bool)
        and 0 <= epoch <= state["epoch"]
    ):
        raise bad("best", "{'minJointFDE': a number, 'epoch': an epoch done}")
    try:
        with _rng_preserved():
            set_rng_state(state["rng"])
    except Exception as error:  # any malformed part of the state
        raise CheckpointError(
            f"{path}: field 'rng': expected the RNG states of rng_state(), "
            f"which cannot be restored: {type(error).__name__}: "
            f"{str(error).splitlines()[0] if str(error) else ''}"
        ) from None


@contextlib.contextmanager
def _rng_preserved() -> Iterator[None]:
    """Restore every global RNG's state on exit."""
    saved = rng_state()
    try:
        yield
    finally:
        set_rng_state(saved)


def rng_state() -> dict[str, Any]:
    """Every global RNG's state as tensors and plain data (``weights_only`` loadable)."""
    np_state = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": np_state[0],
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": _python_state_to_plain(random.getstate()),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore the states :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    np_state = state["numpy"]
    np.random.set_state(
        (
            np_state["kind"],
            np_state["keys"].numpy().astype(np.uint32),
            np_state["pos"],
            np_state["has_gauss"],
            np_state["cached_gaussian"],
        )
    )
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _python_state_to_plain(state: tuple) -> list:
    version, internal, gauss = state
    return [version, list(internal), gauss]
