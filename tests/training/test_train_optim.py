"""Optimiser parameter groups and the warm-up + cosine schedule."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from training.optim import build_optimizer, build_scheduler, warmup_cosine_factor


class _Toy(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.embed = nn.Embedding(4, 3)
        self.linear = nn.Linear(3, 5)
        self.norm = nn.LayerNorm(5)
        self.query = nn.Parameter(torch.zeros(6, 5))
        self.scale = nn.Parameter(torch.ones(5))


def test_decay_only_on_weight_matrices() -> None:
    model = _Toy()
    optimizer = build_optimizer(model, lr=1e-3, weight_decay=1e-4)
    decay, no_decay = optimizer.param_groups
    names = {id(p): n for n, p in model.named_parameters()}
    assert decay["weight_decay"] == 1e-4 and no_decay["weight_decay"] == 0.0
    assert sorted(names[id(p)] for p in decay["params"]) == ["linear.weight", "query"]
    assert sorted(names[id(p)] for p in no_decay["params"]) == [
        "embed.weight",
        "linear.bias",
        "norm.bias",
        "norm.weight",
        "scale",
    ]


def test_warmup_then_cosine_values() -> None:
    # 3 warm-up steps: 1/4, 2/4, 3/4; then cosine over 10 steps to 0.1.
    assert [warmup_cosine_factor(s, 3, 13, 0.1) for s in range(3)] == [0.25, 0.5, 0.75]
    assert warmup_cosine_factor(3, 3, 13, 0.1) == pytest.approx(1.0)
    assert warmup_cosine_factor(8, 3, 13, 0.1) == pytest.approx(0.1 + 0.9 * 0.5)
    assert warmup_cosine_factor(13, 3, 13, 0.1) == pytest.approx(0.1)
    assert warmup_cosine_factor(50, 3, 13, 0.1) == pytest.approx(0.1)
    mid = 0.5 * (1 + math.cos(math.pi * 0.2))
    assert warmup_cosine_factor(5, 3, 13, 0.0) == pytest.approx(mid)


def test_scheduler_state_round_trips_with_weights_only(tmp_path) -> None:
    model = _Toy()
    optimizer = build_optimizer(model, lr=1.0, weight_decay=0.0)
    scheduler = build_scheduler(optimizer, warmup_steps=2, total_steps=10)
    for _ in range(4):
        optimizer.step()
        scheduler.step()
    torch.save(scheduler.state_dict(), tmp_path / "s.pt")
    state = torch.load(tmp_path / "s.pt", weights_only=True)
    fresh_opt = build_optimizer(model, lr=1.0, weight_decay=0.0)
    fresh = build_scheduler(fresh_opt, warmup_steps=2, total_steps=10)
    fresh.load_state_dict(state)
    assert fresh.get_last_lr() == pytest.approx(scheduler.get_last_lr())
    fresh_opt.step()
    fresh.step()
    assert fresh.get_last_lr()[0] == pytest.approx(warmup_cosine_factor(5, 2, 10, 0.0))
