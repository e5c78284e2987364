"""Loading HPNet checkpoints written by ``training/joint.py``, and the ones in the package.

A checkpoint is read with ``torch.load(path, weights_only=True)`` (no pickled code runs), its
digest (or, for files without one, its zip CRC-32s) checked by
:func:`prediction.checkpoint_file.read_checkpoint`, and must hold ``"model"`` (the ``state_dict``
of :class:`prediction.HPNet`) and ``"model_config"`` (:meth:`prediction.HPNetConfig.to_dict`), the
keys of :mod:`training.checkpoint`; other keys (optimiser, RNG states...) are ignored.
"""

from __future__ import annotations

from pathlib import Path

import torch

from prediction import HPNet, HPNetConfig
from prediction.checkpoint_file import (
    CheckpointError,
    check_finite_weights,
    describe,
    read_checkpoint,
)

ASSETS = Path(__file__).parent / "assets"

SHIPPED_CHECKPOINTS: dict[str, Path] = {
    "interaction": ASSETS / "hpnet_small_interaction.pt",
    "procedural": ASSETS / "hpnet_small_intersection.pt",
}
"""The checkpoints in the package, by name: ``"interaction"``, the small HPNet trained on real
INTERACTION recordings (``docs/model.md``, "Shipped checkpoints", gives its command and
metrics), and ``"procedural"``, the small HPNet trained on the project's own procedural
intersection traffic (``docs/marl.md`` gives the command that reproduces it)."""

DEFAULT_CHECKPOINT = SHIPPED_CHECKPOINTS["procedural"]
"""The procedural-traffic checkpoint: the default on the procedural maps."""

REAL_MAP_ENVIRONMENTS = frozenset({"interaction_v0"})
"""Environments on real INTERACTION maps, whose default forecaster is the real-data one."""


def shipped_checkpoint(name: str) -> Path:
    """The path of the shipped checkpoint ``name`` (:data:`SHIPPED_CHECKPOINTS`).

    Raises:
        ValueError: an unknown name (the message lists the known ones).
    """
    if name not in SHIPPED_CHECKPOINTS:
        raise ValueError(
            f"no shipped checkpoint named {name!r}; expected one of {sorted(SHIPPED_CHECKPOINTS)}"
        )
    return SHIPPED_CHECKPOINTS[name]


def default_checkpoint_name(env_name: str | None = None) -> str:
    """``"interaction"`` for an environment on real maps (:data:`REAL_MAP_ENVIRONMENTS`),
    else ``"procedural"``."""
    return "interaction" if env_name in REAL_MAP_ENVIRONMENTS else "procedural"


def load_hpnet(path: str | Path, map_location: str | torch.device = "cpu") -> HPNet:
    """The HPNet of a checkpoint, weights loaded, in eval mode.

    Raises:
        CheckpointError: (a ``ValueError``) the file is missing, unreadable, corrupted, lacks
            ``model`` / ``model_config`` or has them malformed, or its weights do not fit its
            config; the message names the file, the field and the problem.
    """
    path = Path(path)
    state = read_checkpoint(path, map_location)
    missing = [key for key in ("model", "model_config") if key not in state]
    if missing:
        raise CheckpointError(
            f"{path}: checkpoint has no {' / '.join(missing)} (keys found: {sorted(state)}); "
            "expected what training/joint.py saves"
        )
    for key in ("model", "model_config"):
        if not isinstance(state[key], dict):
            raise CheckpointError(
                f"{path}: field {key!r}: expected a dict, got {describe(state[key])}"
            )
    try:
        config = HPNetConfig.from_dict(dict(state["model_config"]))
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: field 'model_config': {error}") from error
    model = HPNet(config)
    try:
        model.load_state_dict(state["model"])
    except (RuntimeError, TypeError, KeyError, AttributeError) as error:
        detail = " ".join(str(error).split())
        if len(detail) > 600:
            detail = detail[:600] + " ..."
        raise CheckpointError(
            f"{path}: field 'model': weights do not fit the stored model_config (made by "
            f"another version of prediction.HPNet?): {detail}"
        ) from error
    check_finite_weights(path, state["model"])
    return model.eval()
