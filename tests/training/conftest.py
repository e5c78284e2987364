"""Fixtures of the trainer tests: a tiny official-layout data root and a tiny run config."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from training.quickstart_data import write_route_cases

TINY_MODEL = {"hidden_dim": 8, "num_heads": 2, "num_tfa_layers": 1, "ff_multiplier": 1,
              "dropout": 0.1}
"""A model small enough for a training step in a fraction of a second."""


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """maps/, train/ (8 cases), val/ and test_multi-agent/ (2 cases) of route-following traffic
    on the procedural intersection (:func:`training.quickstart_data.write_route_cases`)."""
    root = tmp_path_factory.mktemp("tiny_root")
    write_route_cases(root, "intersection", num_cases=10, seed=1)
    return root


@pytest.fixture()
def tiny_config(tmp_path: Path, tiny_root: Path) -> Path:
    """A run config for ``tiny_root``: 2 epochs of 2 steps, the tiny model."""
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump({
        "model_config": "configs/model/small.yaml", "model": TINY_MODEL,
        "data_source": "cases", "data_root": str(tiny_root), "output": str(tmp_path / "run"),
        "cache_dir": str(tiny_root.parent / "tiny_cache"),
        "epochs": 2, "batch_size": 4, "eval_batch_size": 8, "lr": 1e-3, "warmup_epochs": 0.5,
        "num_plots": 2, "seed": 3,
    }))
    return path
