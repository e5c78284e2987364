"""training/export.py: the weights-only export loads wherever weights are read."""

from __future__ import annotations

from pathlib import Path

import torch

from hpnet_marl.forecaster import HPNetForecaster
from tests.training.conftest import evaluate_checkpoint, write_tiny_config
from training import export, joint
from training.checkpoint import load_checkpoint


def test_export_keeps_the_weights_and_loads_for_evaluation(
    trained_run, tmp_path: Path, capsys
) -> None:
    config, run = trained_run
    out = tmp_path / "exported.pt"
    assert export.main([str(run / "best.pt"), str(out)]) == 0
    state = load_checkpoint(out)
    assert set(state) == {"format", "digest", *export.KEPT}
    source = load_checkpoint(run / "best.pt")
    for key, value in source["model"].items():
        assert torch.equal(state["model"][key], value)
    forecaster = HPNetForecaster.from_checkpoint(out)
    assert forecaster.model.config.to_dict() == source["model_config"]
    evaluation = tmp_path / "eval"
    assert evaluate_checkpoint(config, out, "--output", str(evaluation)) == 0
    assert (evaluation / "metrics_table.json").is_file()
    assert out.stat().st_size < (run / "best.pt").stat().st_size  # the optimiser is gone


def test_export_of_a_bad_file_is_one_error(tmp_path: Path, capsys) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("not a checkpoint")
    assert export.main([str(text), str(tmp_path / "out.pt")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "notes.txt" in err
    assert not (tmp_path / "out.pt").exists()


def test_evaluation_reuses_the_run_folders_cache(tmp_path: Path, tiny_root: Path) -> None:
    """--eval-only of a run without cache_dir reads <run>/cache instead of building its own."""
    config = write_tiny_config(tmp_path / "tiny.yaml", tiny_root, tmp_path / "run")
    assert joint.main(["--config", str(config), "epochs=1", "cache_dir=null"]) == 0
    before = sorted(p.name for p in (tmp_path / "run" / "cache").rglob("*.pt"))
    assert before
    assert evaluate_checkpoint(config, tmp_path / "run" / "best.pt", "cache_dir=null") == 0
    evaluation = tmp_path / "run" / "eval-001"
    assert (evaluation / "metrics_table.json").is_file()
    assert not (evaluation / "cache").exists()
    assert sorted(p.name for p in (tmp_path / "run" / "cache").rglob("*.pt")) == before
