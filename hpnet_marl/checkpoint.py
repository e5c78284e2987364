"""Loading HPNet checkpoints written by ``training/joint.py``, and the packaged default one.

A checkpoint is read with ``torch.load(path, weights_only=True)`` (no pickled code runs) and must
hold ``"model"`` (the ``state_dict`` of :class:`prediction.HPNet`) and ``"model_config"``
(:meth:`prediction.HPNetConfig.to_dict`), the keys of :mod:`training.checkpoint`; other keys
(optimiser, RNG states...) are ignored.
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path

import torch

from prediction import HPNet, HPNetConfig

DEFAULT_CHECKPOINT = Path(__file__).parent / "assets" / "hpnet_small_intersection.pt"
"""The small HPNet the project trained on its own procedural intersection traffic
(``docs/marl.md`` gives the command that reproduces it)."""


def load_hpnet(path: str | Path, map_location: str | torch.device = "cpu") -> HPNet:
    """The HPNet of a checkpoint, weights loaded, in eval mode.

    Raises:
        ValueError: the file is missing, unreadable, lacks ``model`` / ``model_config``, or its
            weights do not fit its config; the message names the file and the problem.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such checkpoint file")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile) as error:
        raise ValueError(f"{path}: not a readable torch checkpoint: {error}") from error
    if not isinstance(state, dict):
        raise ValueError(f"{path}: expected a dict checkpoint, found {type(state).__name__}")
    missing = [key for key in ("model", "model_config") if key not in state]
    if missing:
        raise ValueError(
            f"{path}: checkpoint has no {' / '.join(missing)} (keys found: {sorted(state)}); "
            "expected what training/joint.py saves"
        )
    try:
        config = HPNetConfig.from_dict(dict(state["model_config"]))
    except (TypeError, ValueError) as error:
        raise ValueError(f"{path}: model_config: {error}") from error
    model = HPNet(config)
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as error:
        detail = str(error)
        if len(detail) > 600:
            detail = detail[:600] + " ..."
        raise ValueError(
            f"{path}: weights do not fit the stored model_config (made by another version of "
            f"prediction.HPNet?): {detail}"
        ) from error
    return model.eval()
