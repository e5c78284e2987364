"""training/marl.py --evaluate: a saved policy's outcomes on fresh episodes."""

from __future__ import annotations

from pathlib import Path

from tests.hpnet_marl.tiny_runs import tiny_marl_args
from training import marl
from training.marl_evaluate import evaluate_policy


def _policy(tmp_path: Path) -> Path:
    flags = ["--forecasts", "off", "--policy", "set", "--base-driver", "true", *tiny_marl_args()]
    assert marl.main([*flags, "--output", str(tmp_path)]) == 0
    return tmp_path / "marl_off_seed0.pt"


def test_evaluating_a_policy_is_reproducible_and_counts_its_episodes(tmp_path: Path, capsys):
    saved = _policy(tmp_path)
    first = evaluate_policy(saved, steps=30, num_envs=2, seed=5)
    again = evaluate_policy(saved, steps=30, num_envs=2, seed=5)
    assert first == again  # one seed: the same episodes and action samples
    # 12-step episodes of 2 agents on 2 environments for 30 steps: at least 2 rounds ended
    assert first["episodes"] >= 8
    assert all(0.0 <= first[k] <= 1.0 for k in ("collision_rate", "goal_rate", "offroad_rate"))
    capsys.readouterr()
    assert marl.main(["--evaluate", str(saved), "--eval-steps", "30", "--eval-envs", "2"]) == 0
    row = capsys.readouterr().out.strip().splitlines()[-1]
    assert row.startswith(f"| {saved} | ") and len(row.split("|")) == 9


def test_a_bad_policy_file_stops_the_evaluation_before_any_is_driven(tmp_path: Path, capsys):
    saved = _policy(tmp_path)
    capsys.readouterr()
    missing = tmp_path / "absent.pt"
    assert marl.main(["--evaluate", str(saved), str(missing), "--eval-steps", "30"]) == 2
    out = capsys.readouterr()
    assert f"{missing}: no such checkpoint file" in out.err
    assert "| policy |" not in out.out  # nothing was driven and printed
