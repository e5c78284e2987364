"""training/marl.py on bad input: one clear error line and exit status 2, before anything is
built or trained (nothing is written)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from tests.hpnet_marl.tiny_runs import tiny_marl_args
from training import marl
from training.checkpoint import save_checkpoint

TINY = tiny_marl_args()


def _fails(argv: list[str], capsys: pytest.CaptureFixture, match: str, tmp_path: Path) -> None:
    out = tmp_path / "never"
    assert marl.main([*argv, "--output", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("training/marl.py: error: "), err
    assert match in err[0], err[0]
    assert not out.exists()


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--forecasts", "hpent"], "must be one of off, cv, hpnet, oracle, got 'hpent'"),
        (["--policy", "rnn"], "--policy must be one of mlp, set, got 'rnn'"),
        (["--task", "crosing"], "--task must be one of default, crossing"),
        (["--task", "crossing", "--env", "merge_v0"], "crossing is a task of intersection_v0"),
        (["--env", "highway_v0"], "--env must be one of intersection_v0"),
        (["--forecasts", "hpnet", "--checkpoint", "nowhere.pt"], "nor one of the shipped"),
        (["--forecasts", "cv", "--checkpoint", "x.pt"], "--checkpoint is for --forecasts hpnet"),
        (["--init-from", "nowhere.pt"], "--init-from nowhere.pt: no such file"),
    ],
)
def test_bad_settings_and_paths(argv, match, capsys, tmp_path: Path) -> None:
    _fails([*TINY, *argv], capsys, match, tmp_path)


def test_bad_policy_files(capsys, tmp_path: Path) -> None:
    assert (
        marl.main(
            ["--forecasts", "off", "--policy", "set", *TINY, "--output", str(tmp_path / "run")]
        )
        == 0
    )
    capsys.readouterr()
    saved = str(tmp_path / "run" / "marl_off_seed0.pt")
    # a policy of another environment
    _fails(
        ["--policy", "set", "--env", "roundabout_v0", "--init-from", saved, *TINY],
        capsys,
        "a policy of intersection_v0, not of roundabout_v0",
        tmp_path,
    )
    # another architecture, another layout
    _fails(
        ["--policy", "mlp", "--init-from", saved, *TINY],
        capsys,
        "a set policy of hidden width 32",
        tmp_path,
    )
    assert (
        marl.main(["--forecasts", "cv", "--policy", "set", *TINY, "--output", str(tmp_path / "cv")])
        == 0
    )
    capsys.readouterr()
    _fails(
        [
            "--forecasts",
            "oracle",
            "--policy",
            "set",
            "--forecast-modes",
            "1",
            "--init-from",
            str(tmp_path / "cv" / "marl_cv_seed0.pt"),
            *TINY,
        ],
        capsys,
        "its forecast input (cv) differs",
        tmp_path,
    )
    # not a policy file at all
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    _fails(["--init-from", str(junk), *TINY], capsys, "junk.pt", tmp_path)
    torch.save({"model": {}}, tmp_path / "raw.pt")
    _fails(
        ["--init-from", str(tmp_path / "raw.pt"), *TINY], capsys, "expected a checkpoint", tmp_path
    )
    save_checkpoint(tmp_path / "model.pt", {"model": {}})
    _fails(
        ["--init-from", str(tmp_path / "model.pt"), *TINY],
        capsys,
        "not a MAPPO policy checkpoint",
        tmp_path,
    )


def test_a_shipped_checkpoint_is_taken_by_name() -> None:
    args = marl.Args(forecasts="hpnet", checkpoint="procedural", num_agents=2, max_cycles=5)
    marl.check_paths(args)
    env = marl.build_env(args)
    assert env.rollout(2)["next", "agents", "forecast"].shape[-4:] == (6, 4, 30, 2)
    env.close()


def test_a_boolean_flag_takes_only_booleans(capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        marl.parse_args(["--streaming", "maybe"])
    assert exit_info.value.code == 2
    assert "expected a boolean (true/false), got 'maybe'" in capsys.readouterr().err
    assert marl.parse_args(["--streaming", "OFF"])[0].streaming is False
    assert marl.parse_args(["--streaming", "yes"])[0].streaming is True
