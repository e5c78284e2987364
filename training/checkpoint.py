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
================== ===============================================================
"""

from __future__ import annotations

import os
import pickle
import random
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

FORMAT = 1


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: unreadable, corrupted, or made for another config."""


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
        with os.fdopen(handle, "wb") as file:
            torch.save({"format": FORMAT, **state}, file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``.

    Raises:
        CheckpointError: the file is missing, truncated or not a checkpoint of this format.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, OSError) as error:
        raise CheckpointError(
            f"{path}: not a readable checkpoint (corrupted or truncated file?): {error}"
        ) from error
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(f"{path}: expected a checkpoint of format {FORMAT}, found {found!r}")
    return state


def check_model_config(path: str | Path, state: dict[str, Any], model_config: dict) -> None:
    """Raise :class:`CheckpointError` naming each model field that differs from ``model_config``."""
    stored = state.get("model_config")
    if not isinstance(stored, dict):
        raise CheckpointError(f"{path}: the checkpoint holds no model_config")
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
