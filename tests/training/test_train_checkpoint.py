"""Checkpoints: atomic writes, weights_only loading, clear errors, RNG state round trip."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
import torch

from training import checkpoint as ckpt


def _state(value: float) -> dict:
    return {
        "model": {"w": torch.full((3,), value)},
        "epoch": 2,
        "model_config": {"hidden_dim": 8},
        "rng": ckpt.rng_state(),
    }


def test_round_trip_with_weights_only(tmp_path: Path) -> None:
    path = tmp_path / "run" / "last.pt"
    ckpt.save_checkpoint(path, _state(1.5))
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == ckpt.FORMAT and raw["epoch"] == 2
    assert torch.equal(ckpt.load_checkpoint(path)["model"]["w"], torch.full((3,), 1.5))
    assert [p.name for p in path.parent.iterdir()] == ["last.pt"]


def test_failed_write_leaves_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "last.pt"
    ckpt.save_checkpoint(path, _state(1.0))
    before = path.read_bytes()
    real_save = torch.save

    def failing_save(obj, file):  # writes part of the file, then dies
        real_save(obj, file)
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", failing_save)
    with pytest.raises(OSError, match="disk full"):
        ckpt.save_checkpoint(path, _state(2.0))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]


def test_corrupted_and_foreign_files_raise_clearly(tmp_path: Path) -> None:
    good = tmp_path / "good.pt"
    ckpt.save_checkpoint(good, _state(1.0))
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:200])
    with pytest.raises(ckpt.CheckpointError, match=r"truncated\.pt: not a readable checkpoint"):
        ckpt.load_checkpoint(truncated)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(1)}, foreign)
    with pytest.raises(ckpt.CheckpointError, match="expected a checkpoint of format 1"):
        ckpt.load_checkpoint(foreign)
    with pytest.raises(ckpt.CheckpointError, match="no such checkpoint"):
        ckpt.load_checkpoint(tmp_path / "missing.pt")


def test_other_model_config_is_named(tmp_path: Path) -> None:
    state = {"model_config": {"hidden_dim": 8, "num_heads": 2}}
    ckpt.check_model_config("c.pt", state, {"hidden_dim": 8, "num_heads": 2})
    with pytest.raises(ckpt.CheckpointError, match="hidden_dim: checkpoint 8 vs run 16"):
        ckpt.check_model_config("c.pt", state, {"hidden_dim": 16, "num_heads": 2})


def test_rng_state_round_trip(tmp_path: Path) -> None:
    torch.manual_seed(3)
    np.random.seed(4)
    random.seed(5)
    ckpt.save_checkpoint(tmp_path / "r.pt", {"rng": ckpt.rng_state()})
    expected = (torch.rand(3), np.random.rand(3), random.random())
    ckpt.set_rng_state(ckpt.load_checkpoint(tmp_path / "r.pt")["rng"])
    assert torch.equal(torch.rand(3), expected[0])
    assert np.array_equal(np.random.rand(3), expected[1])
    assert random.random() == expected[2]
