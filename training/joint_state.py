"""The state of a ``training/joint.py`` run between steps: the running loss sums of the epoch
in progress, what a checkpoint holds, and the checks and loading of a checkpoint to resume or
evaluate.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from prediction import HPNet, HPNetConfig
from prediction.checkpoint_file import check_finite_weights
from training import checkpoint as ckpt
from training.config import TrainConfig
from training.distributed import all_reduce_sum
from training.optim import build_optimizer, build_scheduler

RESUME_MAY_CHANGE = frozenset(
    {
        "output",
        "data_root",
        "cache_dir",
        "num_workers",
        "device",
        "time_budget_min",
        "num_plots",
        "eval_batch_size",
        "checkpoint_every",
    }
)
"""Config fields a resumed run may set differently from the checkpoint's (none of them changes
the optimisation)."""


def check_resumable(path: Path, state: dict[str, Any], config: TrainConfig) -> None:
    """A resumed run must optimise as the checkpoint's run did (fields outside
    :data:`RESUME_MAY_CHANGE` equal)."""
    stored = state.get("train_config", {})
    current = config.to_dict()
    differ = [
        f"{k}: checkpoint {stored.get(k)!r} vs run {current[k]!r}"
        for k in current
        if k not in RESUME_MAY_CHANGE and stored.get(k) != current[k]
    ]
    if differ:
        raise ckpt.CheckpointError(
            f"{path}: cannot resume a run made with another config; "
            f"differences: {'; '.join(differ)}"
        )


def load_weights(model: torch.nn.Module, path: Path, state: dict[str, Any]) -> None:
    """Load ``state["model"]`` into ``model``; refuse weights that do not fit or are not finite."""
    weights = state.get("model")
    if not isinstance(weights, dict):
        raise ckpt.CheckpointError(
            f"{path}: field 'model': expected a state_dict, got {type(weights).__name__}"
        )
    try:
        model.load_state_dict(weights)
    except (RuntimeError, KeyError, TypeError, AttributeError) as error:
        detail = " ".join(str(error).split())
        raise ckpt.CheckpointError(
            f"{path}: field 'model': the weights do not fit this model: {detail[:600]}"
        ) from None
    check_finite_weights(path, weights)


def load_resume_state(path: Path, config: TrainConfig, model_config: HPNetConfig) -> dict[str, Any]:
    """``last.pt`` of a run to resume, every field checked, and the weights, optimiser and
    scheduler states tried on a model of ``model_config`` (so a bad one fails now, before
    anything is written)."""
    state = ckpt.load_checkpoint(path)
    ckpt.check_model_config(path, state, model_config.to_dict())
    ckpt.check_training_state(path, state)
    check_resumable(path, state, config)
    trial = HPNet(model_config)
    load_weights(trial, path, state)
    optimizer = build_optimizer(trial, config.lr, config.weight_decay)
    for field, target in (
        ("optimizer", optimizer),
        ("scheduler", build_scheduler(optimizer, 0, 1, config.min_lr_ratio)),
    ):
        try:
            target.load_state_dict(state[field])
        except (ValueError, KeyError, TypeError, RuntimeError, IndexError) as error:
            detail = " ".join(str(error).split())
            raise ckpt.CheckpointError(
                f"{path}: field {field!r}: does not fit this run's {field}: {detail[:300]}"
            ) from None
    return state


LOSS_TERMS = ("loss", "reg_proposal", "reg_refine", "cls")
"""The loss terms of :func:`prediction.losses.joint_loss` that an epoch's row averages."""


@dataclass
class RunningSums:
    """Sums over the steps of the epoch in progress (this process's, until
    :meth:`all_reduced`): each loss term of :data:`LOSS_TERMS` and the number of steps.

    A checkpoint stores them as :meth:`as_tensor` (float64 ``[5]``, in this order), so a run
    resumed within an epoch continues its sums.
    """

    loss: float = 0.0
    reg_proposal: float = 0.0
    reg_refine: float = 0.0
    cls: float = 0.0
    steps: float = 0.0

    def add(self, values: dict[str, float]) -> None:
        """Add one step's losses (``values[term]`` for every term) and count the step."""
        for term in LOSS_TERMS:
            setattr(self, term, getattr(self, term) + values[term])
        self.steps += 1.0

    def as_tensor(self) -> torch.Tensor:
        """``[loss, reg_proposal, reg_refine, cls, steps]``, float64."""
        return torch.tensor(
            [getattr(self, f.name) for f in dataclasses.fields(self)], dtype=torch.float64
        )

    @classmethod
    def from_tensor(cls, sums: torch.Tensor) -> RunningSums:
        """The inverse of :meth:`as_tensor`."""
        return cls(*sums.tolist())

    def all_reduced(self) -> RunningSums:
        """The sums over all processes (one all-reduce of :meth:`as_tensor`)."""
        return RunningSums.from_tensor(all_reduce_sum(self.as_tensor()))

    def means(self) -> dict[str, float]:
        """``train_<term>``: each term's mean over the steps (0 before the first step)."""
        steps = max(self.steps, 1.0)
        return {f"train_{term}": getattr(self, term) / steps for term in LOSS_TERMS}


@dataclass
class Progress:
    """How far a run is: optimiser steps done, the best epoch so far (by validation
    minJointFDE), and the running sums of the epoch in progress."""

    step: int = 0
    best: dict[str, float] = dataclasses.field(
        default_factory=lambda: {"minJointFDE": math.inf, "epoch": 0}
    )
    sums: RunningSums = dataclasses.field(default_factory=RunningSums)
