"""Fixtures of the trainer tests: a tiny official-layout data root, a tiny run config, and one
trained tiny run shared by the tests that only read it."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from training import joint
from training.quickstart_data import write_route_cases

TINY_MODEL = {
    "hidden_dim": 8,
    "num_heads": 2,
    "num_tfa_layers": 1,
    "ff_multiplier": 1,
    "dropout": 0.1,
}
"""A model small enough for a training step in a fraction of a second."""


def evaluate_checkpoint(
    config: Path, checkpoint: Path | str, *arguments: str, mode: str = "--eval-only"
) -> int:
    """``training/joint.py --config CONFIG MODE --checkpoint CHECKPOINT ARGUMENTS``: its exit
    status (``mode``: ``--eval-only``, or ``--test`` for a submission)."""
    return joint.main(["--config", str(config), mode, "--checkpoint", str(checkpoint), *arguments])


def write_tiny_config(path: Path, root: Path, output: Path) -> Path:
    """A run config for ``root``: 2 epochs of 2 steps (8 training scenes, batch 4), tiny model."""
    path.write_text(
        yaml.safe_dump(
            {
                "model_config": "configs/model/small.yaml",
                "model": TINY_MODEL,
                "data_source": "cases",
                "data_root": str(root),
                "output": str(output),
                "cache_dir": str(root.parent / f"{root.name}_cache"),
                "epochs": 2,
                "batch_size": 4,
                "eval_batch_size": 8,
                "lr": 1e-3,
                "warmup_epochs": 0.5,
                "num_plots": 2,
                "seed": 3,
            }
        )
    )
    return path


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """maps/, train/ (8 cases), val/ and test_multi-agent/ (2 cases) of route-following traffic
    on the procedural intersection (:func:`training.quickstart_data.write_route_cases`)."""
    root = tmp_path_factory.mktemp("tiny_root")
    write_route_cases(root, "intersection", num_cases=10, seed=1)
    return root


@pytest.fixture()
def tiny_config(tmp_path: Path, tiny_root: Path) -> Path:
    """The tiny config with output ``tmp_path / "run"``."""
    return write_tiny_config(tmp_path / "tiny.yaml", tiny_root, tmp_path / "run")


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory: pytest.TempPathFactory, tiny_root: Path) -> tuple[Path, Path]:
    """``(config, run folder)`` of one finished 1-epoch tiny run. Tests must not modify it."""
    folder = tmp_path_factory.mktemp("trained")
    config = write_tiny_config(folder / "tiny.yaml", tiny_root, folder / "run")
    assert joint.main(["--config", str(config), "epochs=1"]) == 0
    return config, folder / "run"
