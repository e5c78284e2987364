"""training/marl.py: the observation scale, the policy input, the advantage normalisation, the
per-batch episode statistics and PPO health figures, a tiny seeded run and its saved policy, the
summary with its Welch t-tests."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss

from envs.sim.observation import ObservationLayout
from hpnet_marl.policy import build_run_networks
from tests.hpnet_marl.tiny_runs import tiny_marl_args
from tests.hpnet_marl.warm_start_check import warm_started_like_its_source
from training import mappo, marl
from training.checkpoint import CheckpointError, save_checkpoint
from training.significance import welch_t_test

GROUP = marl.GROUP


def test_observation_scale_matches_the_layout() -> None:
    layout = ObservationLayout(num_lane_points=3, lane_spacing=2.0, num_neighbours=2, radius=40.0)
    scale = marl.observation_scale(layout)
    assert scale.shape == (layout.size,) == (8 + 6 + 18,)
    # ego: speed, cos, sin, lateral, length, width, progress, remaining
    torch.testing.assert_close(scale[:8], torch.tensor([10.0, 1, 1, 2, 5, 2, 1, 100]))
    torch.testing.assert_close(scale[8:14], torch.full((6,), 6.0))  # 3 points * 2 m reach
    # each neighbour: valid, x, y, vx, vy, cos, sin, length, width
    row = torch.tensor([1.0, 20, 20, 10, 10, 1, 1, 5, 2])
    torch.testing.assert_close(scale[14:], torch.cat([row, row]))


def test_policy_input_subsamples_scales_and_concatenates() -> None:
    obs_scale = torch.tensor([1.0, 2.0, 4.0, 1.0, 1.0])
    layer = marl.PolicyInput(stride=10, scale=2.0, obs_scale=obs_scale)
    obs = torch.zeros(3, 2, 5)  # [T, A, O]
    forecast = (
        torch.arange(30, dtype=torch.float32).view(1, 1, 1, 1, 30, 1).expand(3, 2, 6, 4, 30, 2)
    )
    mask = torch.ones(3, 2, 4, dtype=torch.bool)
    probs = torch.full((3, 2, 6), 1 / 6)
    out = layer(obs, forecast, mask, probs)
    assert out.shape == (3, 2, 5 + 6 * 4 * 3 * 2 + 4 + 6)
    # frames 9, 19, 29 (1, 2 and 3 s ahead) divided by 2
    torch.testing.assert_close(out[0, 0, 5:11], torch.tensor([4.5, 4.5, 9.5, 9.5, 14.5, 14.5]))
    assert torch.equal(layer(obs), obs)  # forecasts off
    scaled = layer(torch.full((1, 1, 5), 4.0))
    torch.testing.assert_close(scaled, torch.tensor([[[4.0, 2, 1, 4, 4]]]))


def test_policy_input_keeps_the_most_probable_modes_only() -> None:
    layer = marl.PolicyInput(stride=10, scale=1.0, obs_scale=torch.ones(5), modes=2)
    obs = torch.zeros(3, 2, 5)  # [T, A, O]
    # mode k's trajectory is k + 1 everywhere; the modes come most probable first
    mode_value = torch.arange(1.0, 7.0).view(1, 1, 6, 1, 1, 1)
    forecast = mode_value.expand(3, 2, 6, 4, 30, 2)
    mask = torch.tensor([True, True, False, False]).expand(3, 2, 4)
    probs = torch.tensor([0.4, 0.3, 0.1, 0.1, 0.05, 0.05]).expand(3, 2, 6)
    out = layer(obs, forecast, mask, probs)
    assert out.shape == (3, 2, 5 + 2 * 4 * 3 * 2 + 4 + 2)
    # [mode 0: 4 neighbours x 3 times x 2] then mode 1's, the mask, the two probabilities
    expected = torch.cat(
        [torch.full((24,), 1.0), torch.full((24,), 2.0), torch.tensor([1.0, 1, 0, 0, 0.4, 0.3])]
    )
    torch.testing.assert_close(out[2, 1, 5:], expected)
    one = marl.PolicyInput(stride=10, scale=1.0, obs_scale=torch.ones(5), modes=1)
    assert one(obs, forecast, mask, probs).shape[-1] == 5 + 4 * 3 * 2 + 4 + 1  # the 29 inputs
    every = marl.PolicyInput(stride=10, scale=1.0, obs_scale=torch.ones(5), modes=0)
    six = marl.PolicyInput(stride=10, scale=1.0, obs_scale=torch.ones(5), modes=6)
    torch.testing.assert_close(every(obs, forecast, mask, probs), six(obs, forecast, mask, probs))
    with pytest.raises(ValueError, match="modes=7 but the forecast has 6"):
        marl.PolicyInput(stride=10, scale=1.0, obs_scale=torch.ones(5), modes=7)(
            obs, forecast, mask, probs
        )
    with pytest.raises(ValueError, match="--forecast-modes must be >= 0"):
        marl.parse_args(["--forecast-modes", "-1"])


def test_one_mode_policy_input_of_the_env_is_its_most_probable_mode() -> None:
    args, _ = marl.parse_args(
        [
            "--forecasts",
            "cv",
            "--num-agents",
            "2",
            "--forecast-modes",
            "1",
            "--forecast-stride",
            "10",
        ]
    )
    env = marl.build_env(args)
    policy, _ = marl.build_networks(env, args)
    data = policy(env.reset(seed=0))
    env.close()
    obs = data["agents", "observation"]  # [A, 100]
    forecast = data["agents", "forecast"]  # [A, K, M, 30, 2]
    probs = data["agents", "forecast_probs"]  # [A, K]
    policy_input = data["agents", "policy_input"]
    assert policy_input.shape == (2, obs.shape[-1] + 4 * 1 * 3 * 2 + 4 + 1)
    assert forecast.shape[1] > 1 and bool((probs[:, :-1] >= probs[:, 1:]).all())
    trajectory = policy_input[:, obs.shape[-1] : obs.shape[-1] + 24].reshape(2, 4, 3, 2)
    torch.testing.assert_close(trajectory, forecast[:, 0, :, 9::10] / args.forecast_scale)
    torch.testing.assert_close(policy_input[:, -1], probs.max(dim=-1).values)


def test_advantage_is_standardised_over_live_agent_steps_only() -> None:
    advantage = torch.tensor([[1.0, 100.0], [3.0, -50.0]]).unsqueeze(-1)  # [T=2, A=2, 1]
    mask = torch.tensor([[True, False], [True, False]])
    data = TensorDict({"advantage": advantage, "agents": {"mask": mask}}, batch_size=[2])
    marl.normalize_advantage(data, "advantage")
    # live values 1 and 3: mean 2, (unbiased) std sqrt(2)
    expected = torch.tensor([[-1 / 2**0.5, 0.0], [1 / 2**0.5, 0.0]]).unsqueeze(-1)
    torch.testing.assert_close(data["advantage"], expected)


def test_batch_stats_counts_agent_episodes_that_end() -> None:
    # T = 3 steps, A = 2 agents: agent 0 collides at step 1, agent 1 reaches its goal at step 2.
    mask = torch.tensor([[True, True], [True, True], [False, True]])
    done = torch.tensor([[False, False], [True, False], [True, True]]).unsqueeze(-1)
    collision = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    goal = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    episode_reward = torch.tensor([[1.0, 2.0], [-9.0, 3.0], [-9.0, 14.0]]).unsqueeze(-1)
    speed = torch.tensor([[2.0, 4.0], [6.0, 8.0], [100.0, 10.0]])  # agent 0 gone at step 2
    observation = torch.stack([speed, torch.zeros(3, 2)], dim=-1)  # speed is the first value
    data = TensorDict(
        {
            "agents": {"mask": mask, "observation": observation},
            "next": {
                "agents": {
                    "done": done,
                    "episode_reward": episode_reward,
                    "info": {"collision": collision, "goal": goal, "offroad": torch.zeros(3, 2)},
                }
            },
        },
        batch_size=[3],
    )
    stats = marl.batch_stats(data)
    assert stats["episodes"] == 2
    assert stats["collision_rate"] == 0.5 and stats["goal_rate"] == 0.5
    assert stats["offroad_rate"] == 0.0
    assert stats["episode_return"] == pytest.approx((-9.0 + 14.0) / 2)
    assert stats["speed"] == pytest.approx((2 + 4 + 6 + 8 + 10) / 5)
    data["next", "agents", "done"] = torch.zeros(3, 2, 1, dtype=torch.bool)
    assert math.isnan(marl.batch_stats(data)["episode_return"])


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def test_a_tiny_run_is_seeded_and_logs_every_batch(tmp_path: Path) -> None:
    common = ["--forecasts", "cv", *tiny_marl_args(total_frames=40, hidden=None), "--seed", "3"]
    assert marl.main([*common, "--output", str(tmp_path / "a")]) == 0
    assert marl.main([*common, "--output", str(tmp_path / "b")]) == 0
    first = _rows(tmp_path / "a" / "marl_cv_seed3.csv")
    second = _rows(tmp_path / "b" / "marl_cv_seed3.csv")
    assert [r["frames"] for r in first] == ["20", "40"]
    assert set(first[0]) == set(marl.CSV_FIELDS)
    for a, b in zip(first, second, strict=True):
        a.pop("seconds"), b.pop("seconds")
        assert a == b
    png = tmp_path / "curves.png"
    assert marl.main(["--plot", str(tmp_path / "a" / "marl_cv_seed3.csv"), "--png", str(png)]) == 0
    assert png.stat().st_size > 1000

    # the trained policy is saved, seeded, and loads back into a working policy
    policy, env, args = marl.load_policy(tmp_path / "a" / "marl_cv_seed3.pt")
    again, _, _ = marl.load_policy(tmp_path / "b" / "marl_cv_seed3.pt")
    assert args.seed == 3 and args.forecasts == "cv" and args.total_frames == 40
    trained = policy.state_dict()
    for key, value in again.state_dict().items():
        assert torch.equal(value, trained[key]), key
    saved = torch.load(tmp_path / "a" / "marl_cv_seed3.pt", weights_only=True)["policy"]
    assert set(saved) == set(trained)
    for key, value in saved.items():
        assert torch.equal(value, trained[key]), key  # the loaded policy is the saved one
    out = policy(env.reset())
    space = env.full_action_spec[GROUP, "action"].space
    action = out[GROUP, "action"]
    low, high = space.low, space.high
    assert action.shape == (2, 2) and (action >= low).all() and (action <= high).all()


def test_a_run_advanced_batch_by_batch_gives_the_rows_train_logs(tmp_path: Path) -> None:
    """A ``MappoRun`` seeds itself when built: built again from the settings ``train`` ran, it
    gives the figures ``train`` logged, batch by batch (``benchmarks/training_wall.py`` steps
    runs this way), and None once the frames are collected."""
    flags = ["--forecasts", "cv", *tiny_marl_args(total_frames=40), "--seed", "3"]
    assert marl.main([*flags, "--output", str(tmp_path)]) == 0
    logged = _rows(tmp_path / "marl_cv_seed3.csv")
    args, _ = marl.parse_args(flags)
    run = mappo.MappoRun(args)
    batches = [run.next_batch() for _ in range(3)]
    run.close()
    assert batches[2] is None
    for (count, stats), row in zip(batches[:2], logged, strict=True):
        assert count == 20
        for field in (*mappo.BATCH_FIELDS, *mappo.LOSS_FIELDS):
            assert f"{stats[field]:.4f}" == f"{float(row[field]):.4f}", field


def test_load_policy_rejects_other_files(tmp_path: Path) -> None:
    save_checkpoint(tmp_path / "model.pt", {"model": {}})
    with pytest.raises(CheckpointError, match="not a MAPPO policy checkpoint"):
        marl.load_policy(tmp_path / "model.pt")
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        marl.load_policy(tmp_path / "missing.pt")


def _write_run(path: Path, returns: list[float], goals: list[float]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=marl.CSV_FIELDS, restval="0")
        writer.writeheader()
        for i, (ret, goal) in enumerate(zip(returns, goals, strict=True)):
            writer.writerow({"frames": 100 * (i + 1), "episode_return": ret, "goal_rate": goal})


def test_summary_averages_the_last_batches_then_the_seeds(tmp_path: Path) -> None:
    _write_run(tmp_path / "marl_off_seed0.csv", [-9.0, 1.0, 3.0], [0.0, 0.0, 0.5])
    _write_run(tmp_path / "marl_off_seed1.csv", [-9.0, 5.0, float("nan")], [0.0, 0.2, 0.2])
    _write_run(tmp_path / "marl_cv_seed0.csv", [0.0, 0.0, 4.0], [0.0, 0.0, 0.0])
    paths = sorted(tmp_path.glob("*.csv"))
    stats = marl.summarise(paths, batches=2)
    # off: per-run means of the last 2 batches 2.0 and 5.0 (NaN skipped) -> 3.5 ± 1.5
    assert stats["off"]["episode_return"] == pytest.approx((3.5, 1.5, 2))
    assert stats["off"]["goal_rate"] == pytest.approx((0.225, 0.025, 2))
    assert stats["cv"]["episode_return"] == pytest.approx((2.0, 0.0, 1))
    # the first 2 batches instead: off per-run means -4.0 and -2.0 -> -3.0 ± 1.0
    first = marl.summarise(paths, batches=2, from_start=True)
    assert first["off"]["episode_return"] == pytest.approx((-3.0, 1.0, 2))
    assert first["cv"]["episode_return"] == pytest.approx((0.0, 0.0, 1))
    table = marl.summary_table(paths, batches=2)
    assert "| off | 2 | 3.50 ± 1.50 |" in table
    assert "note:" not in table  # every run has 3 batches


def test_summary_and_plot_name_the_runs_shorter_than_the_longest(tmp_path: Path, capsys) -> None:
    _write_run(tmp_path / "marl_off_seed0.csv", [-9.0, 1.0, 3.0], [0.0, 0.0, 0.5])
    _write_run(tmp_path / "marl_off_seed1.csv", [-9.0, 5.0], [0.0, 0.2])  # still going
    _write_run(tmp_path / "marl_cv_seed0.csv", [0.0], [0.0])
    paths = [str(p) for p in sorted(tmp_path.glob("*.csv"))]
    notes = [line for line in marl.summary_table(paths, batches=1).splitlines() if "note:" in line]
    assert len(notes) == 2
    assert "marl_cv_seed0.csv has 1 batches, the longest run 3" in notes[0]
    assert "marl_off_seed1.csv has 2 batches, the longest run 3" in notes[1]
    png = tmp_path / "curves.png"
    assert marl.main(["--plot", *paths, "--png", str(png)]) == 0
    out = capsys.readouterr().out
    assert "marl_off_seed1.csv has 2 batches" in out and "curves stop" in out and png.is_file()


def test_warm_start_from_a_run_without_forecasts_begins_as_it(tmp_path: Path) -> None:
    """A policy without forecasts seeds one with forecasts: same actions and values at the
    start (the forecast columns start at zero), and the forecast columns are zero."""
    tiny = tiny_marl_args(hidden=None)
    assert marl.main(["--forecasts", "off", *tiny, "--output", str(tmp_path)]) == 0
    saved = tmp_path / "marl_off_seed0.pt"
    args = marl.Args(
        forecasts="cv", num_agents=2, max_cycles=12, forecast_modes=1, forecast_stride=10
    )
    policy, _, env = warm_started_like_its_source(saved, args)
    env.close()
    first = next(v for k, v in policy.state_dict().items() if k.endswith("params.0.weight"))
    assert first.shape[1] == 129 and first[:, 100:].abs().sum() == 0
    assert first[:, :100].abs().sum() > 0

    with pytest.raises(ValueError, match="2 agents"):
        other = marl.Args(forecasts="cv", num_agents=3, max_cycles=12)
        marl.warm_start(*marl.build_networks(marl.build_env(other), other), saved, other)


def _tiny_actor() -> ProbabilisticActor:
    net = torch.nn.Sequential(torch.nn.Linear(3, 2), NormalParamExtractor())
    torch.manual_seed(0)
    return ProbabilisticActor(
        TensorDictModule(
            net, in_keys=[(GROUP, "observation")], out_keys=[(GROUP, "loc"), (GROUP, "scale")]
        ),
        in_keys=[(GROUP, "loc"), (GROUP, "scale")],
        out_keys=[(GROUP, "action")],
        distribution_class=TanhNormal,
        return_log_prob=True,
    )


def test_policy_shift_is_the_k3_kl_and_the_clip_fraction_of_live_agent_steps() -> None:
    """With the collecting policy's log-probabilities lowered by ``c``, ``log r = c``: the k3
    KL is ``e^c - 1 - c`` and an agent-step is clipped when ``e^c - 1 > epsilon``."""
    actor = _tiny_actor()
    mask = torch.tensor([[True, True], [True, False]])  # [T=2, A=2]; one agent gone at t=1
    data = TensorDict({GROUP: {"observation": torch.randn(2, 2, 3), "mask": mask}}, [2])
    data = actor(data)
    key = (GROUP, "action_log_prob")
    unchanged = mappo.policy_shift(data, actor, key, clip_epsilon=0.2)
    assert unchanged["approx_kl"] == pytest.approx(0.0, abs=1e-6)
    assert unchanged["clip_fraction"] == 0.0
    lowered = torch.tensor([[0.1, 0.3], [0.1, 50.0]])  # the dead agent's entry is ignored
    data[key] = data[key] - lowered
    shift = mappo.policy_shift(data, actor, key, clip_epsilon=0.2)
    kl = [math.exp(c) - 1 - c for c in (0.1, 0.3, 0.1)]
    assert shift["approx_kl"] == pytest.approx(sum(kl) / 3, rel=1e-4)
    assert shift["clip_fraction"] == pytest.approx(1 / 3)  # e^0.3 - 1 = 0.35 > 0.2 > e^0.1 - 1


def test_explained_variance_over_live_agent_steps() -> None:
    target = torch.tensor([[1.0, 7.0], [3.0, -40.0]]).unsqueeze(-1)
    value = torch.tensor([[2.0, 7.0], [3.0, 99.0]]).unsqueeze(-1)
    live = torch.tensor([[True, True], [True, False]])
    # live targets 1, 7, 3 (variance 56/9), residuals -1, 0, 0 (variance 2/9): 1 - 2/56
    assert mappo.explained_variance(value, target, live) == pytest.approx(1 - 2 / 56)
    assert mappo.explained_variance(target, target, live) == pytest.approx(1.0)
    assert math.isnan(mappo.explained_variance(value, torch.ones_like(target), live))


def test_summary_tests_each_setting_against_off(tmp_path: Path) -> None:
    for seed, ret in enumerate([1.0, 2.0, 3.0]):
        _write_run(tmp_path / f"marl_off_seed{seed}.csv", [ret], [0.0])
    for seed, ret in enumerate([4.0, 6.0]):
        _write_run(tmp_path / f"marl_cv_seed{seed}.csv", [ret], [0.5])
    table = marl.summary_table(sorted(tmp_path.glob("*.csv")), batches=1)
    test = welch_t_test([4.0, 6.0], [1.0, 2.0, 3.0])
    row = next(line for line in table.splitlines() if line.startswith("| cv vs off (Welch) |"))
    assert f"| 2 vs 3 | t {test.t:.2f}, df {test.df:.1f}, p {test.p:.3f} |" in row
    assert "nan" in row  # the goal rates do not vary: no test
    assert sum("(Welch)" in line for line in table.splitlines()) == 1


def test_csvs_from_before_the_health_columns_are_still_read(tmp_path: Path) -> None:
    old_fields = marl.CSV_FIELDS[: marl.CSV_FIELDS.index("approx_kl")]
    assert old_fields[-1] == "loss_entropy" and len(old_fields) == 12
    for seed in (0, 1):
        with open(tmp_path / f"marl_off_seed{seed}.csv", "w", newline="", encoding="utf-8") as f:
            writer = csv.DictWriter(f, fieldnames=old_fields, restval="0")
            writer.writeheader()
            writer.writerow({"frames": 100, "episode_return": 1.0 + seed})
    paths = sorted(tmp_path.glob("*.csv"))
    assert marl.summarise(paths, batches=1)["off"]["episode_return"] == pytest.approx((1.5, 0.5, 2))
    png = tmp_path / "curves.png"
    assert marl.main(["--plot", *map(str, paths), "--png", str(png)]) == 0 and png.exists()


def test_frames_per_batch_must_be_a_multiple_of_num_envs(capsys) -> None:
    with pytest.raises(ValueError, match=r"--frames-per-batch \(20\) must be a multiple of --num"):
        marl.Args(num_envs=3, frames_per_batch=20, minibatch_size=10)
    with pytest.raises(ValueError, match="--num-envs must be >= 1, got 0"):
        marl.Args(num_envs=0)
    assert marl.main([*tiny_marl_args(), "--num-envs", "3"]) == 2
    assert "--num-envs (3)" in capsys.readouterr().err


def test_gae_runs_over_each_envs_time_dim(tmp_path: Path) -> None:
    """The advantages of a batch ``[N, T]`` of a batched env are those of each env's ``[T]``
    alone: GAE does not run from one env's last step into the next env's first."""
    args = marl.Args(forecasts="off", num_agents=2, max_cycles=12, hidden=16, num_envs=2)
    env = marl.build_env(args)
    policy, critic = marl.build_networks(env, args)
    loss = mappo.ppo_loss(policy, critic, args)
    env.set_seed(0)
    data = env.rollout(15, policy, break_when_any_done=False)  # each env resets once
    keys = loss.tensor_keys
    with torch.no_grad():
        together = loss.value_estimator(data.clone())
        for b in range(2):
            alone = loss.value_estimator(data[b].clone())
            torch.testing.assert_close(together[keys.advantage][b], alone[keys.advantage])
    assert not torch.equal(together[keys.advantage][0], together[keys.advantage][1])
    env.close()


def _loss_and_gradients(
    loss_module: ClipPPOLoss, sample: TensorDict
) -> tuple[dict[str, torch.Tensor], dict[int, torch.Tensor]]:
    """The loss terms of ``sample`` and the gradient each parameter gets, keyed by where the
    parameter's data lies (the entropy term samples the ``TanhNormal``: the same seed each
    call)."""
    torch.manual_seed(0)
    loss = loss_module(sample.clone())
    terms = {key: loss[key].detach() for key in mappo.LOSS_FIELDS}
    sum(loss[key] for key in mappo.LOSS_FIELDS).backward()
    gradients = {
        parameter.data_ptr(): parameter.grad.clone()
        for parameter in loss_module.parameters()
        if parameter.grad is not None
    }
    loss_module.zero_grad()
    return terms, gradients


@pytest.mark.parametrize("policy", ["set", "mlp"])
def test_the_loss_views_give_the_losses_and_gradients_of_the_full_networks(policy) -> None:
    """The PPO loss runs the networks less their parameter-free inputs (the tokens, the
    scripted driver's location), read from the collected batch: on a minibatch it gives the
    losses and gradients of the networks that compute those inputs again."""
    flags = ["--forecasts", "cv", "--policy", policy, "--base-driver", "true"]
    args, _ = marl.parse_args([*flags, "--driver-forecasts", "true", *tiny_marl_args()])
    env = marl.build_env(args)
    networks = build_run_networks(env, marl.network_config(args))
    env.set_seed(0)
    with torch.no_grad():  # as the collector does
        data = env.rollout(20, networks.policy, break_when_any_done=False)
    full = mappo.ppo_loss(networks.policy, networks.critic, args)
    views = mappo.ppo_loss(networks.loss_policy, networks.loss_critic, args)
    with torch.no_grad():
        full.value_estimator(data)
    sample = data[3:13]
    full_terms, full_gradients = _loss_and_gradients(full, sample)
    terms, gradients = _loss_and_gradients(views, sample)
    for key, value in full_terms.items():
        torch.testing.assert_close(terms[key], value, rtol=0, atol=0)
    assert gradients.keys() == full_gradients.keys() and len(gradients) > 4
    for where, gradient in full_gradients.items():  # summed in another order: float rounding
        torch.testing.assert_close(gradients[where], gradient)
    env.close()


def test_a_run_learns_into_the_networks_it_collects_with() -> None:
    """The loss views share their parameters with the policy and critic that collect: after a
    batch those have moved, and the loss module holds the very tensors."""
    args, _ = marl.parse_args(["--forecasts", "cv", "--policy", "set", *tiny_marl_args()])
    run = mappo.MappoRun(args)
    before = [parameter.detach().clone() for parameter in run.policy.parameters()]
    run.next_batch()
    after = list(run.policy.parameters())
    assert any(not torch.equal(old, new) for old, new in zip(before, after, strict=True))
    learnt = {parameter.data_ptr() for parameter in run.loss_module.parameters()}
    assert {parameter.data_ptr() for parameter in after} <= learnt
    assert {parameter.data_ptr() for parameter in run.critic.parameters()} <= learnt
    run.close()


@pytest.mark.parametrize("forecasts", ["off", "cv", "oracle"])
def test_a_tiny_run_with_two_envs_logs_and_saves_its_policy(tmp_path: Path, forecasts) -> None:
    flags = [*tiny_marl_args(total_frames=40), "--forecasts", forecasts, "--num-envs", "2"]
    assert marl.main([*flags, "--output", str(tmp_path)]) == 0
    rows = _rows(tmp_path / f"marl_{forecasts}_seed0.csv")
    assert [r["frames"] for r in rows] == ["20", "40"]
    assert all(math.isfinite(float(r["loss_critic"])) for r in rows)
    assert sum(float(r["episodes"]) for r in rows) == 4  # 2 envs x 2 agents, 12-step episodes
    policy, env, args = marl.load_policy(tmp_path / f"marl_{forecasts}_seed0.pt")
    assert args.num_envs == 2 and env.batch_size == ()  # loads into one env, as before
    assert policy(env.reset())[GROUP, "action"].shape == (2, 2)
    env.close()
