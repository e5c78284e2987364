"""training/joint.py end to end on tiny synthetic data: outputs, resume equality, bad input."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest
import torch

from tests.file_tree import file_tree
from tests.training.conftest import evaluate_checkpoint
from training import joint
from training.checkpoint import load_checkpoint
from training.quickstart_data import write_route_cases


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as file:
        return list(csv.DictReader(file))


def test_tiny_run_writes_every_output(tiny_config: Path, tmp_path: Path, capsys) -> None:
    assert joint.main(["--config", str(tiny_config)]) == 0
    run = tmp_path / "run"
    rows = _rows(run / "metrics.csv")
    assert [r["epoch"] for r in rows] == ["1", "2"]
    assert all(float(r["train_loss"]) > 0 and float(r["val_minJointFDE"]) > 0 for r in rows)
    steps = _rows(run / "train_steps.csv")
    assert [s["step"] for s in steps] == ["1", "2", "3", "4"]  # 8 scenes / batch 4, 2 epochs
    # The schedule: 1 warm-up step (lr/2), then cosine to 0 over the 3 remaining steps.
    assert [float(s["lr"]) for s in steps] == pytest.approx([1e-3, 7.5e-4, 2.5e-4, 0.0])
    last = torch.load(run / "last.pt", weights_only=True)
    assert last["epoch"] == 2 and last["step"] == 4
    assert last["model_config"]["hidden_dim"] == 8 and last["train_config"]["seed"] == 3
    best = load_checkpoint(run / "best.pt")
    fdes = [float(r["val_minJointFDE"]) for r in rows]
    assert best["best"]["epoch"] == 1 + fdes.index(min(fdes))
    table = json.loads((run / "metrics_table.json").read_text())
    assert set(table["results"]) == {"HPNet", "constant velocity"}
    assert table["results"]["HPNet"]["minJointFDE"] == pytest.approx(min(fdes))
    for name in (
        "minJointADE",
        "minJointMR",
        "CrossCollisionRate",
        "ConsistentMinJointMR",
        "minADE",
        "minFDE",
        "MR",
        "brier-minFDE",
        "stability",
    ):
        assert name in table["results"]["constant velocity"]
    assert sorted(p.name for p in (run / "plots").iterdir()) == ["scene_00.png", "scene_01.png"]
    assert (run / "plots" / "scene_00.png").read_bytes()[:4] == b"\x89PNG"
    out = capsys.readouterr().out
    assert "minJointFDE" in out and "constant velocity" in out


def _dies_on_call(monkeypatch, name: str, call: int) -> None:
    """Make ``training.joint.<name>`` raise KeyboardInterrupt on its ``call``-th call."""
    real = getattr(joint, name)
    calls = []

    def wrapper(*args, **kwargs):
        calls.append(1)
        if len(calls) == call:
            raise KeyboardInterrupt("killed")
        return real(*args, **kwargs)

    monkeypatch.setattr(joint, name, wrapper)


def _same_run(a: Path, b: Path) -> None:
    assert _rows(a / "train_steps.csv") == _rows(b / "train_steps.csv")
    drop = {"train_seconds", "train_scenes_per_s"}
    assert [{k: v for k, v in r.items() if k not in drop} for r in _rows(a / "metrics.csv")] == [
        {k: v for k, v in r.items() if k not in drop} for r in _rows(b / "metrics.csv")
    ]
    last_a, last_b = load_checkpoint(a / "last.pt"), load_checkpoint(b / "last.pt")
    for name, tensor in last_a["model"].items():
        assert torch.equal(tensor, last_b["model"][name]), name


def test_resume_continues_exactly(tiny_config: Path, tmp_path: Path, monkeypatch) -> None:
    whole = tmp_path / "whole"
    assert joint.main(["--config", str(tiny_config), "--output", str(whole)]) == 0

    # Killed as epoch 2 starts: resumes from the epoch-1 checkpoint.
    killed = tmp_path / "killed"
    with monkeypatch.context() as patch:
        _dies_on_call(patch, "train_epoch", 2)
        with pytest.raises(KeyboardInterrupt):
            joint.main(["--config", str(tiny_config), "--output", str(killed)])
    assert load_checkpoint(killed / "last.pt")["epoch"] == 1
    # Without --resume the run refuses to overwrite the killed one.
    assert joint.main(["--config", str(tiny_config), "--output", str(killed)]) == 2
    assert joint.main(["--config", str(tiny_config), "--output", str(killed), "--resume"]) == 0
    _same_run(whole, killed)

    # Killed within epoch 2 (step 4), with a checkpoint after every step: resumes at step 4.
    mid = tmp_path / "mid"
    with monkeypatch.context() as patch:
        _dies_on_call(patch, "joint_loss", 4)
        with pytest.raises(KeyboardInterrupt):
            joint.main(["--config", str(tiny_config), "--output", str(mid), "checkpoint_every=1"])
    state = load_checkpoint(mid / "last.pt")
    assert (state["epoch"], state["step"]) == (1, 3)
    assert (
        joint.main(
            ["--config", str(tiny_config), "--output", str(mid), "--resume", "checkpoint_every=1"]
        )
        == 0
    )
    _same_run(whole, mid)


def test_other_config_or_bad_checkpoint_is_refused(trained_run, tmp_path: Path, capsys) -> None:
    config, run = trained_run
    before = file_tree(run)
    assert joint.main(["--config", str(config), "epochs=1", "--resume", "model.hidden_dim=16"]) == 2
    assert "hidden_dim: checkpoint 8 vs run 16" in capsys.readouterr().err
    assert joint.main(["--config", str(config), "epochs=1", "--resume", "lr=0.5"]) == 2
    assert "lr: checkpoint 0.001 vs run 0.5" in capsys.readouterr().err
    assert evaluate_checkpoint(config, run / "best.pt", "model.num_tfa_layers=2") == 2
    assert "num_tfa_layers: checkpoint 1 vs run 2" in capsys.readouterr().err
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes((run / "best.pt").read_bytes()[:1000])
    assert joint.main(["--config", str(config), "--eval-only", "--checkpoint", str(corrupt)]) == 2
    assert "not a readable checkpoint" in capsys.readouterr().err
    assert file_tree(run) == before


def test_bad_data_roots_change_nothing(
    tiny_config: Path, tiny_root: Path, tmp_path: Path, capsys
) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "keep.txt").write_text("precious")
    assert joint.main(["--config", str(tiny_config), "data_root=/no/such/folder"]) == 2
    assert "no such folder" in capsys.readouterr().err
    empty = tmp_path / "empty"
    (empty / "maps").mkdir(parents=True)
    assert joint.main(["--config", str(tiny_config), f"data_root={empty}"]) == 2
    assert "no cases data for split 'train'" in capsys.readouterr().err
    no_map = tmp_path / "no_map"
    shutil.copytree(tiny_root, no_map)
    shutil.rmtree(no_map / "maps")
    assert joint.main(["--config", str(tiny_config), f"data_root={no_map}"]) == 2
    assert "no map for scenario 'quickstart_intersection'" in capsys.readouterr().err
    assert joint.main(["--config", str(tiny_config), "epochs=two"]) == 2
    assert "expected an integer" in capsys.readouterr().err
    assert file_tree(run) == {"keep.txt": b"precious"}


def test_train_roots_add_training_scenes(tiny_config: Path, tmp_path: Path, capsys) -> None:
    extra = tmp_path / "extra_root"
    write_route_cases(extra, "intersection", num_cases=10, seed=2)
    assert joint.main(["--config", str(tiny_config), "epochs=1", f"train_roots=[{extra}]"]) == 0
    out = capsys.readouterr().out
    # the tiny root trains on 8 cases; the extra root's 8 train cases join them, val stays 2
    assert "16 training and 2 validation scenes" in out


def test_overlapping_or_bad_train_roots_change_nothing(
    tiny_config: Path, tiny_root: Path, tmp_path: Path, capsys
) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "keep.txt").write_text("precious")
    args = ["--config", str(tiny_config)]
    assert joint.main([*args, f"train_roots=[{tiny_root}]"]) == 2
    assert "read twice" in capsys.readouterr().err
    copy = tmp_path / "copy"
    shutil.copytree(tiny_root, copy)
    assert joint.main([*args, f"train_roots=[{copy}]"]) == 2
    assert "the same recording twice" in capsys.readouterr().err
    assert joint.main([*args, f"train_roots=[{tmp_path / 'nowhere'}]"]) == 2
    assert "no such folder" in capsys.readouterr().err
    empty = tmp_path / "empty"
    (empty / "maps").mkdir(parents=True)
    assert joint.main([*args, f"train_roots=[{empty}]"]) == 2
    assert "no cases data for split 'train'" in capsys.readouterr().err
    no_map = tmp_path / "no_map"
    write_route_cases(no_map, "intersection", num_cases=10, seed=4)
    shutil.rmtree(no_map / "maps")
    assert joint.main([*args, f"train_roots=[{no_map}]"]) == 2
    assert "no map for scenario" in capsys.readouterr().err
    assert file_tree(run) == {"keep.txt": b"precious"}
