"""training/marl.py --evaluate: a saved policy's outcomes on fresh episodes."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from tests.hpnet_marl.tiny_runs import tiny_marl_args
from training import marl
from training.marl_evaluate import collision_stats, evaluate_policy
from training.marl_settings import GROUP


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
    split = [first[k] for k in ("hit_agent_rate", "hit_traffic_rate", "hit_standing_rate")]
    assert all(0.0 <= rate <= first["collision_rate"] for rate in split)
    assert split[0] + split[1] >= first["collision_rate"]  # every collision was with someone
    capsys.readouterr()
    assert marl.main(["--evaluate", str(saved), "--eval-steps", "30", "--eval-envs", "2"]) == 0
    row = capsys.readouterr().out.strip().splitlines()[-1]
    assert row.startswith(f"| {saved} | ") and len(row.split("|")) == 12


def test_deterministic_actions_are_reproducible_and_not_the_sampled_ones(tmp_path: Path):
    saved = _policy(tmp_path)
    first = evaluate_policy(saved, steps=30, num_envs=2, seed=5, actions="deterministic")
    assert first == evaluate_policy(saved, steps=30, num_envs=2, seed=5, actions="deterministic")
    sampled = evaluate_policy(saved, steps=30, num_envs=2, seed=5)
    assert first["episode_return"] != sampled["episode_return"]
    with pytest.raises(ValueError, match="actions must be one of sample, deterministic"):
        evaluate_policy(saved, steps=30, num_envs=2, seed=5, actions="mean")


def test_a_bad_policy_file_stops_the_evaluation_before_any_is_driven(tmp_path: Path, capsys):
    saved = _policy(tmp_path)
    capsys.readouterr()
    missing = tmp_path / "absent.pt"
    assert marl.main(["--evaluate", str(saved), str(missing), "--eval-steps", "30"]) == 2
    out = capsys.readouterr()
    assert f"{missing}: no such checkpoint file" in out.err
    assert "| policy |" not in out.out  # nothing was driven and printed


def test_collision_stats_count_the_flags_of_the_agent_episodes_that_ended() -> None:
    # 2 steps x 3 agents; episodes end at (0, 0) hitting an agent while standing, (0, 1) hitting
    # traffic and an agent, (1, 2) reaching its goal; (1, 0) is done but was not live (masked)
    mask = torch.tensor([[True, True, False], [False, False, True]])
    done = torch.tensor([[True, True, False], [True, False, True]])

    def flag(*cells: tuple[int, int]) -> torch.Tensor:
        out = torch.zeros(2, 3, dtype=torch.bool)
        for cell in cells:
            out[cell] = True
        return out

    info = {
        "collision_agent": flag((0, 0), (0, 1), (1, 0)),
        "collision_traffic": flag((0, 1)),
        "collision_standing": flag((0, 0), (1, 0)),
    }
    data = TensorDict(
        {
            GROUP: {"mask": mask},
            "next": {GROUP: {"done": done.unsqueeze(-1), "info": info}},
        },
        batch_size=[2],
    )
    stats = collision_stats(data)
    assert stats == pytest.approx(
        {"hit_agent_rate": 2 / 3, "hit_traffic_rate": 1 / 3, "hit_standing_rate": 1 / 3}
    )
    none_ended = data.clone()
    none_ended["next", GROUP, "done"] = torch.zeros(2, 3, 1, dtype=torch.bool)
    assert all(rate != rate for rate in collision_stats(none_ended).values())  # NaN
