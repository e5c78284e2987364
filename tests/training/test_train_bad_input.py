"""Issue 12's probes of the trainer, each a named regression test: bad input ends in one
``error:`` line (exit status 2) and leaves the output folder as it was."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from envs.cases import read_cases, write_cases
from envs.errors import InteractionDataError
from envs.maps import load_lane_graph
from hpnet_marl.checkpoint import DEFAULT_CHECKPOINT
from hpnet_marl.forecaster import HPNetForecaster
from prediction.checkpoint_file import CheckpointError
from tests.file_tree import file_tree
from tests.training.conftest import evaluate_checkpoint
from training import checkpoint as ckpt
from training import joint
from training.submission import (
    CasePrediction,
    read_submission,
    submission_header,
    write_submission,
)


def _error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, err
    assert err.strip().splitlines()[-1] == lines[0], "the error is one line, last"
    return lines[0]


def _flip_tensor_bytes(path: Path, out: Path) -> None:
    """Copy ``path`` to ``out`` with 64 bytes inverted inside its largest tensor."""
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as archive:
        info = max(
            (
                i
                for i in archive.infolist()
                if "/data/" in i.filename and not i.filename.endswith(".pkl")
            ),
            key=lambda i: i.file_size,
        )
    name_len = int.from_bytes(data[info.header_offset + 26 : info.header_offset + 28], "little")
    extra_len = int.from_bytes(data[info.header_offset + 28 : info.header_offset + 30], "little")
    start = info.header_offset + 30 + name_len + extra_len + info.file_size // 4
    for i in range(64):
        data[start + i] ^= 0xFF
    out.write_bytes(bytes(data))


def _huge_value_root(tiny_root: Path, tmp_path: Path, column: str, value: str) -> Path:
    """A copy of the tiny root whose first car track has ``column = value`` on every row."""
    root = tmp_path / "huge_root"
    shutil.copytree(tiny_root, root)
    path = root / "train" / "quickstart_intersection_train.csv"
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    first = lines[1].split(",")
    for i in range(1, len(lines)):
        cells = lines[i].split(",")
        if cells[:2] == first[:2]:
            cells[header.index(column)] = value
            lines[i] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    return root


# --------------------------------------------------------------------------- probe 1


@pytest.mark.parametrize(("column", "value"), [("x", "1e308"), ("x", "1e39"), ("length", "1e308")])
def test_probe1_huge_finite_value_stops_before_training(
    tiny_config: Path, tiny_root: Path, tmp_path: Path, capsys, column: str, value: str
) -> None:
    root = _huge_value_root(tiny_root, tmp_path, column, value)
    out = tmp_path / "out"
    assert (
        joint.main(
            [
                "--config",
                str(tiny_config),
                f"data_root={root}",
                f"output={out}",
                f"cache_dir={tmp_path / 'cache'}",
            ]
        )
        == 2
    )
    message = _error(capsys)
    assert f"field '{column}'" in message and "line 2" in message and repr(value) in message
    assert not out.exists() and not (tmp_path / "cache").exists()


def test_probe1_non_finite_loss_stops_at_its_step(
    tiny_config: Path, tmp_path: Path, capsys, monkeypatch
) -> None:
    calls = {"n": 0}
    real = joint.joint_loss

    def poisoned(*args, **kwargs):
        losses = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 2:
            losses["loss"] = losses["loss"] * math.nan
        return losses

    monkeypatch.setattr(joint, "joint_loss", poisoned)
    out = tmp_path / "run"
    assert joint.main(["--config", str(tiny_config)]) == 2
    message = _error(capsys)
    assert "training stopped at step 2 (epoch 1)" in message and "not finite" in message
    assert not (out / "metrics_table.json").exists() and not (out / "best.pt").exists()
    steps = (out / "train_steps.csv").read_text().splitlines()
    assert len(steps) == 2, "only step 1 was logged"


def test_probe1_non_finite_gradient_stops(
    tiny_config: Path, tmp_path: Path, capsys, monkeypatch
) -> None:
    real = torch.nn.utils.clip_grad_norm_
    monkeypatch.setattr(
        torch.nn.utils, "clip_grad_norm_", lambda params, norm: real(params, norm) * math.inf
    )
    assert joint.main(["--config", str(tiny_config)]) == 2
    assert "step 1 (epoch 1): the gradient is not finite" in _error(capsys)


def test_probe1_nan_weights_refused_by_eval_and_forecaster(
    trained_run, tmp_path: Path, capsys
) -> None:
    config, run = trained_run
    state = ckpt.load_checkpoint(run / "best.pt")
    for tensor in state["model"].values():
        if tensor.is_floating_point():
            tensor.fill_(math.nan)
    bad = tmp_path / "nan.pt"
    ckpt.save_checkpoint(bad, state)
    out = tmp_path / "eval"
    assert (
        joint.main(
            ["--config", str(config), "--eval-only", "--checkpoint", str(bad), "--output", str(out)]
        )
        == 2
    )
    assert "field 'model'" in _error(capsys) and not out.exists()
    with pytest.raises(CheckpointError, match="holds NaN or inf"):
        HPNetForecaster.from_checkpoint(bad)


# --------------------------------------------------------------------------- probe 2


def test_probe2_flipped_bytes_refused_by_resume_and_forecaster(
    trained_run, tmp_path: Path, capsys
) -> None:
    config, run = trained_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    _flip_tensor_bytes(run / "last.pt", copy / "last.pt")
    before = file_tree(copy)
    assert joint.main(["--config", str(config), "epochs=1", "--resume", "--output", str(copy)]) == 2
    assert "corrupted checkpoint" in _error(capsys)
    assert file_tree(copy) == before
    with pytest.raises(CheckpointError, match="corrupted checkpoint"):
        HPNetForecaster.from_checkpoint(copy / "last.pt")


def test_probe2_digest_mismatch_refused(trained_run, tmp_path: Path) -> None:
    """A rewritten file (valid zip, CRCs right) whose tensors differ from its digest."""
    _, run = trained_run
    state = torch.load(run / "last.pt", weights_only=True)
    assert state["digest"].startswith("sha256:")
    name = next(k for k, v in state["model"].items() if v.is_floating_point())
    state["model"][name] = state["model"][name] + 1.0
    forged = tmp_path / "forged.pt"
    torch.save(state, forged)
    for load in (ckpt.load_checkpoint, HPNetForecaster.from_checkpoint):
        with pytest.raises(CheckpointError, match="does not match its digest"):
            load(forged)


def test_checkpoint_without_digest_still_loads(trained_run, tmp_path: Path) -> None:
    _, run = trained_run
    state = torch.load(run / "last.pt", weights_only=True)
    del state["digest"]
    old = tmp_path / "old.pt"
    torch.save(state, old)
    assert ckpt.load_checkpoint(old)["step"] == state["step"]
    HPNetForecaster.from_checkpoint(old)


def test_shipped_checkpoint_loads_everywhere(tiny_root: Path, tmp_path: Path, capsys) -> None:
    state = ckpt.load_checkpoint(DEFAULT_CHECKPOINT)  # an export of training/export.py
    with pytest.raises(CheckpointError, match="field 'optimizer'"):
        ckpt.check_training_state(DEFAULT_CHECKPOINT, state)  # no --resume from weights only
    HPNetForecaster.default()
    config = tmp_path / "shipped.yaml"
    out = tmp_path / "out"
    config.write_text(
        json.dumps(
            {
                "model_config": "configs/model/small.yaml",
                "model": state["model_config"],
                "data_source": "cases",
                "data_root": str(tiny_root),
                "output": str(tmp_path / "runs"),
                "num_plots": 1,
            }
        )
    )
    assert evaluate_checkpoint(config, DEFAULT_CHECKPOINT, "--output", str(out)) == 0
    table = json.loads((out / "metrics_table.json").read_text())
    assert math.isfinite(table["results"]["HPNet"]["minJointFDE"])


# --------------------------------------------------------------------------- probe 3


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("model_config=nope.yaml", "model_config"),
        ("cache_dir=/proc/nope/cache", "cache_dir"),
        ("quickstart_scenario=x", "quickstart_scenario"),
        ("quickstart_episodes=-1", "quickstart_episodes"),
    ],
)
def test_probe3_bad_paths_and_quickstart_values(
    tiny_config: Path, tmp_path: Path, capsys, override: str, field: str
) -> None:
    out = tmp_path / "out"
    assert (
        joint.main(
            ["--config", str(tiny_config), f"output={out}", override, "data_source=quickstart"]
        )
        == 2
    )
    assert f"error: {field}" in _error(capsys)
    assert not out.exists()


@pytest.mark.parametrize("kind", ["text", "csv"])
def test_probe3_checkpoint_that_is_not_one(
    trained_run, tiny_root: Path, tmp_path: Path, capsys, kind: str
) -> None:
    config, _ = trained_run
    path = tmp_path / "text.pt"
    if kind == "text":
        path.write_text("hello\n")
    else:
        path = tiny_root / "train" / "quickstart_intersection_train.csv"
    assert evaluate_checkpoint(config, path, "--output", str(tmp_path / "ev")) == 2
    assert "not a readable checkpoint" in _error(capsys)
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        HPNetForecaster.from_checkpoint(path)
    assert not (tmp_path / "ev").exists()


@pytest.mark.parametrize(
    ("field", "change"),
    [
        ("optimizer", lambda s: s.pop("optimizer")),
        ("scheduler", lambda s: s.pop("scheduler")),
        ("rng", lambda s: s.__setitem__("rng", {"torch": 3})),
        ("step", lambda s: s.__setitem__("step", "x")),
        ("train_config", lambda s: s.__setitem__("train_config", [1])),
        ("sums", lambda s: s.__setitem__("sums", None)),
        ("best", lambda s: s.__setitem__("best", {"minJointFDE": "low"})),
        ("optimizer", lambda s: s["optimizer"]["param_groups"].pop()),
    ],
)
def test_probe3_malformed_resume_fields_are_named(
    trained_run, tmp_path: Path, capsys, field: str, change
) -> None:
    config, run = trained_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    state = ckpt.load_checkpoint(copy / "last.pt")
    change(state)
    ckpt.save_checkpoint(copy / "last.pt", state)
    before = file_tree(copy)
    assert joint.main(["--config", str(config), "epochs=1", "--resume", "--output", str(copy)]) == 2
    assert f"field '{field}'" in _error(capsys)
    assert file_tree(copy) == before


# --------------------------------------------------------------------------- probe 4


def test_probe4_data_error_leaves_no_output(
    tiny_root: Path, tiny_config: Path, tmp_path: Path, capsys
) -> None:
    root = _huge_value_root(tiny_root, tmp_path, "vx", "abc")
    out = tmp_path / "out"
    assert (
        joint.main(
            ["--config", str(tiny_config), f"data_root={root}", f"output={out}", "cache_dir=null"]
        )
        == 2
    )
    assert "field 'vx'" in _error(capsys)
    assert not out.exists()
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert (
        joint.main(
            ["--config", str(tiny_config), f"data_root={root}", f"output={out}", "cache_dir=null"]
        )
        == 2
    )
    assert file_tree(out) == {"keep.txt": b"mine"}


@pytest.mark.parametrize(
    "override",
    [
        "lr=-1",
        "lr=nan",
        "seed=-1",
        "num_workers=-1",
        "lane_occlusion=1.5",
        "num_plots=-1",
        "flip_prob=2",
        "weight_decay=-1",
        "warmup_epochs=-1",
        "checkpoint_every=-1",
        "time_budget_min=-5",
    ],
)
def test_probe4_bad_config_values_refused_before_anything(
    tiny_config: Path, tmp_path: Path, capsys, override: str
) -> None:
    assert joint.main(["--config", str(tiny_config), override]) == 2
    assert _error(capsys).startswith(f"error: {override.split('=')[0]}: expected")
    assert not (tmp_path / "run").exists()


def test_probe4_folder_with_run_outputs_is_refused(trained_run, tmp_path: Path, capsys) -> None:
    config, run = trained_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    (copy / "last.pt").unlink()
    before = file_tree(copy)
    assert joint.main(["--config", str(config), "--output", str(copy)]) == 2
    assert "already holds a run (best.pt" in _error(capsys)
    assert file_tree(copy) == before


def test_probe4_eval_and_test_never_overwrite_a_run(trained_run, tmp_path: Path, capsys) -> None:
    config, run = trained_run
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    before = file_tree(copy)
    best = str(copy / "best.pt")
    assert (
        joint.main(
            ["--config", str(config), "--eval-only", "--checkpoint", best, "--output", str(copy)]
        )
        == 2
    )
    assert "already holds a run" in _error(capsys)
    assert file_tree(copy) == before
    # without --output: fresh subfolders of the config's output, one per call
    assert (
        joint.main(["--config", str(config), f"output={copy}", "--eval-only", "--checkpoint", best])
        == 0
    )
    assert (
        joint.main(["--config", str(config), f"output={copy}", "--test", "--checkpoint", best]) == 0
    )
    assert (
        joint.main(["--config", str(config), f"output={copy}", "--eval-only", "--checkpoint", best])
        == 0
    )
    assert (copy / "eval-001" / "metrics_table.json").is_file()
    assert (copy / "eval-002" / "metrics_table.json").is_file()
    assert (copy / "test-001" / "submission.zip").is_file()
    after = file_tree(copy)
    assert {k: v for k, v in after.items() if k in before} == before


# --------------------------------------------------------------------------- probe 5


def test_probe5_test_frame_ids_continue_the_cases_frames(
    trained_run, tiny_root: Path, tmp_path: Path
) -> None:
    config, run = trained_run
    root = tmp_path / "root"
    shutil.copytree(tiny_root, root)
    obs = root / "test_multi-agent" / "quickstart_intersection_obs.csv"
    graph = load_lane_graph(root / "maps" / "quickstart_intersection.osm")
    scenes = [
        dataclasses.replace(s, frame_ids=s.frame_ids + 2328 + 50 * i)
        for i, s in enumerate(read_cases(obs, graph))
    ]
    write_cases(obs, scenes, with_flags=True)
    out = tmp_path / "sub"
    assert (
        evaluate_checkpoint(
            config,
            run / "best.pt",
            f"data_root={root}",
            "cache_dir=null",
            "--output",
            str(out),
            mode="--test",
        )
        == 0
    )
    back = read_submission(out / "submission.zip")["quickstart_intersection"]
    for scene in scenes:
        last = int(scene.frame_ids[9])
        assert back[scene.case_id]["frame_id"].tolist() == list(range(last + 1, last + 31))


def _one_case(scenario: str) -> CasePrediction:
    return CasePrediction(
        scenario,
        1,
        ("1",),
        np.zeros(1, int),
        np.zeros(1, bool),
        11,
        np.zeros((6, 1, 30, 2)),
        np.zeros((6, 1, 30)),
    )


@pytest.mark.parametrize("scenario", ["..\\..\\evil", "../evil", ".hidden", "a/b", ""])
def test_probe5_unsafe_scenario_names_never_become_members(tmp_path: Path, scenario: str) -> None:
    path = tmp_path / "sub.zip"
    with pytest.raises(ValueError, match="becomes the zip member"):
        write_submission(path, [_one_case(scenario)])
    assert not path.exists() and list(tmp_path.iterdir()) == []
    assert write_submission(path, [_one_case("DR_USA_Intersection_EP0")]) == [
        "DR_USA_Intersection_EP0_sub.csv"
    ]


def test_probe5_read_submission_names_member_and_reason(tmp_path: Path) -> None:
    not_zip = tmp_path / "a.zip"
    not_zip.write_text("not a zip")
    with pytest.raises(InteractionDataError, match=r"a\.zip: expected a zip archive"):
        read_submission(not_zip)
    header = ",".join(submission_header(1))
    duplicate = tmp_path / "dup.zip"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns about the duplicate name
        with zipfile.ZipFile(duplicate, "w") as archive:
            archive.writestr("S_sub.csv", header + "\n1,1,11,1100,car,1,0,1.0,2.0,0.0\n")
            archive.writestr("S_sub.csv", header + "\n1,1,11,1100,car,1,0,5.0,6.0,0.0\n")
    with pytest.raises(InteractionDataError, match=r"member 'S_sub\.csv' appears twice"):
        read_submission(duplicate)
    bad_value = tmp_path / "bad.zip"
    with zipfile.ZipFile(bad_value, "w") as archive:
        archive.writestr("S_sub.csv", header + "\n1,1,11,1100,car,1,0,abc,2.0,0.0\n")
    with pytest.raises(
        InteractionDataError, match=r"bad.zip: member S_sub.csv, line 2, field 'x1'"
    ):
        read_submission(bad_value)
    evil = tmp_path / "evil.zip"
    with zipfile.ZipFile(evil, "w") as archive:
        archive.writestr("..\\evil_sub.csv", header + "\n")
    with pytest.raises(InteractionDataError, match=r"is not a <scenario>_sub\.csv"):
        read_submission(evil)
