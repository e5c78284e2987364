"""AdamW with weight decay on weight matrices only, and a linear warm-up + cosine LR schedule."""

from __future__ import annotations

import math

import torch
from torch import nn

NO_DECAY_MODULES: tuple[type[nn.Module], ...] = (
    nn.LayerNorm,
    nn.GroupNorm,
    nn.BatchNorm1d,
    nn.BatchNorm2d,
    nn.InstanceNorm1d,
    nn.Embedding,
)
"""Modules none of whose parameters are decayed (norms and embeddings)."""


def split_decay_parameters(model: nn.Module) -> tuple[list[nn.Parameter], list[nn.Parameter]]:
    """Split trainable parameters into ``(decay, no_decay)``.

    No decay: biases, every parameter of a norm or embedding module (:data:`NO_DECAY_MODULES`, or
    any module whose class name contains ``"Norm"`` or ``"Embedding"``), and any 1-D parameter
    (gains, learned scales, mode/positional query vectors).  Everything else (weight matrices)
    is decayed.  Every trainable parameter lands in exactly one list.
    """
    decay: list[nn.Parameter] = []
    no_decay: list[nn.Parameter] = []
    seen: set[int] = set()
    for module in model.modules():
        exempt = isinstance(module, NO_DECAY_MODULES) or any(
            word in type(module).__name__ for word in ("Norm", "Embedding")
        )
        for name, param in module.named_parameters(recurse=False):
            if not param.requires_grad or id(param) in seen:
                continue
            seen.add(id(param))
            if exempt or name.endswith("bias") or param.ndim <= 1:
                no_decay.append(param)
            else:
                decay.append(param)
    return decay, no_decay


def build_optimizer(model: nn.Module, lr: float, weight_decay: float) -> torch.optim.AdamW:
    """AdamW with two parameter groups: ``weight_decay`` on weight matrices, 0 on the rest."""
    decay, no_decay = split_decay_parameters(model)
    groups = [
        {"params": decay, "weight_decay": weight_decay},
        {"params": no_decay, "weight_decay": 0.0},
    ]
    return torch.optim.AdamW(groups, lr=lr)


def warmup_cosine_factor(step: int, warmup_steps: int, total_steps: int, min_ratio: float) -> float:
    """LR multiplier at optimiser step ``step`` (0-based).

    Linear from ``1 / (warmup_steps + 1)`` up to 1 over the first ``warmup_steps`` steps, then a
    cosine from 1 down to ``min_ratio`` at ``total_steps``; ``min_ratio`` afterwards.
    """
    if step < warmup_steps:
        return (step + 1) / (warmup_steps + 1)
    decay_steps = max(1, total_steps - warmup_steps)
    progress = min(1.0, (step - warmup_steps) / decay_steps)
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def build_scheduler(
    optimizer: torch.optim.Optimizer, warmup_steps: int, total_steps: int, min_ratio: float = 0.0
) -> torch.optim.lr_scheduler.LambdaLR:
    """A per-step :class:`~torch.optim.lr_scheduler.LambdaLR` of :func:`warmup_cosine_factor`.

    Its ``state_dict`` is plain data (the multiplier is a closure, which LambdaLR does not store),
    so a checkpoint of it loads with ``weights_only=True``.
    """

    def factor(step: int) -> float:
        return warmup_cosine_factor(step, warmup_steps, total_steps, min_ratio)

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
