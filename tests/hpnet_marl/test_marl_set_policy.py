"""hpnet_marl.set_policy and hpnet_marl.policy: the neighbours as a set of tokens."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from envs.sim.observation import NEIGHBOUR_FIELDS, ObservationLayout
from hpnet_marl.policy import SET_KEYS, NetworkConfig, build_networks, observation_scale
from hpnet_marl.policy_file import PolicyFileError
from hpnet_marl.policy_file import load_policy as load_policy_file
from hpnet_marl.set_policy import NeighbourTokens, SetCriticNet, SetPolicyNet
from hpnet_marl.unwrap import pettingzoo_env
from tests.hpnet_marl.tiny_runs import tiny_marl_args
from tests.hpnet_marl.warm_start_check import warm_started_like_its_source
from training import marl

GROUP = "agents"


def _net_inputs(batch: int = 5, slots: int = 8, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    ego = torch.randn(batch, 3, 28, generator=gen)
    tokens = torch.randn(batch, 3, slots, 11, generator=gen)
    present = torch.rand(batch, 3, slots, generator=gen) > 0.4
    return ego, tokens, present


@pytest.mark.parametrize(
    "net",
    [
        SetPolicyNet(28, 11, 2, hidden=16, heads=2),
        SetCriticNet(28, 11, hidden=16, heads=2),
        SetPolicyNet(28, 11, 2, hidden=16, pooling="mean"),
        SetCriticNet(28, 11, hidden=16, heads=2, pooling="mean"),
    ],
)
def test_set_networks_ignore_token_order_and_absent_tokens(net) -> None:
    torch.manual_seed(0)
    for p in net.parameters():  # away from the near-zero output layer
        torch.nn.init.normal_(p, std=0.5)
    ego, tokens, present = _net_inputs()
    out = net(ego, tokens, present)
    order = torch.randperm(tokens.shape[-2])
    torch.testing.assert_close(net(ego, tokens[..., order, :], present[..., order]), out)
    noise = torch.where(present[..., None], tokens, 100 * torch.randn_like(tokens))
    assert torch.equal(net(ego, noise, present), out)  # absent tokens change nothing
    nobody = net(ego, tokens, torch.zeros_like(present))
    assert torch.isfinite(nobody).all() and not torch.allclose(nobody, out)
    assert net(ego[0], tokens[0], present[0]).shape == out.shape[1:]  # any leading shape


def test_neighbour_tokens_split_the_observation_and_attach_the_forecasts() -> None:
    layout = ObservationLayout(num_lane_points=3, num_neighbours=3, radius=40.0)
    layer = NeighbourTokens(layout, torch.ones(layout.size), stride=10, scale=2.0)
    obs = torch.zeros(2, layout.size)  # [A, O]
    nb = obs[:, 14:].view(2, 3, len(NEIGHBOUR_FIELDS))
    nb[:, :2, 0] = 1.0  # two neighbours valid
    nb[:, :, 1] = torch.tensor([5.0, 7.0, 9.0])  # x; standing still
    ego, tokens, present = layer(obs)
    assert ego.shape == (2, 14) and tokens.shape == (2, 3, 8)
    assert present.tolist() == [[True, True, False]] * 2
    assert tokens[0, :, 0].tolist() == [5.0, 7.0, 9.0]
    # two forecast neighbours, in another order than the slots: at x = 7.5 and x = 5.2
    forecast = torch.zeros(2, 6, 2, 30, 2)  # [A, K, M=2, F, 2]
    forecast[:, :, 0, :, 0], forecast[:, :, 1, :, 0] = 7.5, 5.2
    mask = torch.tensor([[True, True], [True, False]])
    probs = torch.full((2, 6), 1 / 6)
    _, tokens, present2 = layer(obs, forecast, mask, probs)
    assert torch.equal(present2, present)  # the same neighbours with forecasts or without
    assert tokens.shape == (2, 3, 8 + 6 * 3 * 2 + 6 + 1)
    xs = tokens[..., 8:44:2]  # the x of every kept frame and mode, divided by 2
    torch.testing.assert_close(xs[0, 0], torch.full((18,), 2.6))  # slot 0 is neighbour 1
    torch.testing.assert_close(xs[0, 1], torch.full((18,), 3.75))  # slot 1 is neighbour 0
    assert tokens[0, 0, -1] == 1 and tokens[0, 2, 8:].abs().sum() == 0  # absent slot: none
    # agent 1: neighbour 1 is masked, neighbour 0 is 2.5 m from slot 0 (not within): none
    assert tokens[1, 0, 8:].abs().sum() == 0
    torch.testing.assert_close(xs[1, 1], torch.full((18,), 3.75))


def test_forecasts_are_attached_to_the_right_vehicles_on_intersection() -> None:
    """Every forecast attached to a slot is that vehicle's (cv mode 0 is constant velocity: its
    first point is the observed position plus dt times the velocity), and the forecast's M
    nearest find their slots at nearly every step."""
    torch.manual_seed(0)
    args = marl.Args(forecasts="cv", num_agents=4, policy="set")
    env = marl.build_env(args)
    td = env.reset(seed=1)
    layout = pettingzoo_env(env).unwrapped.config.observation
    layer = NeighbourTokens(layout, torch.ones(layout.size), stride=1, scale=1.0)
    found = valid_near = 0
    for _ in range(40):
        obs = td[GROUP, "observation"]
        _, tokens, present = layer(
            obs, td[GROUP, "forecast"], td[GROUP, "forecast_mask"], td[GROUP, "forecast_probs"]
        )
        nb = obs[:, -layout.num_neighbours * 9 :].view(-1, layout.num_neighbours, 9)
        attached = tokens[..., -1] > 0
        first = tokens[..., 8:10]  # mode 0, frame 0, metres
        expected = nb[..., 1:3] + 0.1 * nb[..., 3:5]
        torch.testing.assert_close(first[attached], expected[attached], atol=2e-3, rtol=0)
        found += int(attached[:, :4].sum())
        valid_near += int(present[:, :4].sum())
        td = env.rand_step(td)["next"]
    env.close()
    assert valid_near > 100 and found >= 0.9 * valid_near


@pytest.mark.parametrize(
    ("forecasts", "pooling"),
    [("off", "attention"), ("cv", "attention"), ("oracle", "attention"), ("cv", "mean")],
)
def test_set_networks_on_the_env(forecasts: str, pooling: str) -> None:
    args = marl.Args(
        forecasts=forecasts,
        num_agents=3,
        policy="set",
        hidden=32,
        max_cycles=10,
        set_pooling=pooling,
    )
    env = marl.build_env(args)
    policy, critic = marl.build_networks(env, args)
    td = policy(env.reset(seed=0))
    assert td[GROUP, "action"].shape == (3, 2)
    assert env.full_action_spec[GROUP, "action"].is_in(td[GROUP, "action"])
    assert critic(td)[GROUP, "state_value"].shape == (3, 1)
    assert td[SET_KEYS[1]].shape[:2] == (3, 8)
    data = env.rollout(4, policy)
    assert critic(data)[GROUP, "state_value"].shape == (4, 3, 1)
    env.close()


def test_network_config_refuses_bad_values() -> None:
    with pytest.raises(ValueError, match="--policy must be one of mlp, set"):
        NetworkConfig(policy="transformer")
    with pytest.raises(ValueError, match="not a multiple of 3 heads"):
        NetworkConfig(policy="set", hidden=32, heads=3)
    with pytest.raises(ValueError, match="--policy must be one of"):
        marl.parse_args(["--policy", "gru"])
    with pytest.raises(ValueError, match="--set-pooling must be one of attention, mean"):
        marl.parse_args(["--policy", "set", "--set-pooling", "max"])


TINY = tiny_marl_args(total_frames=40)


def test_a_tiny_set_policy_run_on_the_crossing_task_saves_and_loads(tmp_path: Path) -> None:
    common = ["--policy", "set", "--task", "crossing", "--forecasts", "oracle", *TINY]
    assert marl.main([*common, "--output", str(tmp_path)]) == 0
    saved = tmp_path / "marl_oracle_seed0.pt"
    policy, env, args = marl.load_policy(saved)
    assert (args.policy, args.task, args.forecasts) == ("set", "crossing", "oracle")
    assert pettingzoo_env(env).unwrapped.config.traffic.background_vehicles == 16
    again, env2, _ = load_policy_file(saved, {"env": "intersection_v0"})
    for key, value in again.state_dict().items():
        assert torch.equal(value, policy.state_dict()[key]), key
    assert policy(env.reset())[GROUP, "action"].shape == (2, 2)
    env.close(), env2.close()
    with pytest.raises(PolicyFileError, match="a policy of intersection_v0, not of merge_v0"):
        load_policy_file(saved, {"env": "merge_v0"})
    with pytest.raises(PolicyFileError, match=r"another observation layout.*forecasts 'oracle'"):
        load_policy_file(saved, {"forecasts": "hpnet"})


def test_set_warm_start_from_a_run_without_forecasts_begins_as_it(tmp_path: Path) -> None:
    assert (
        marl.main(["--policy", "set", "--forecasts", "off", *TINY, "--output", str(tmp_path)]) == 0
    )
    saved = tmp_path / "marl_off_seed0.pt"
    args = marl.Args(forecasts="cv", policy="set", num_agents=2, max_cycles=12, hidden=32)
    policy, critic, env = warm_started_like_its_source(saved, args)
    # a set policy cannot start from an mlp file, nor a policy of another environment
    assert marl.main(["--forecasts", "off", *TINY, "--output", str(tmp_path / "mlp")]) == 0
    with pytest.raises(ValueError, match=r"a mlp policy of hidden width 32.*this run's is set"):
        marl.warm_start(policy, critic, tmp_path / "mlp" / "marl_off_seed0.pt", args)
    other = marl.Args(forecasts="off", policy="set", env="merge_v0", num_agents=2, hidden=32)
    other_env = marl.build_env(other)
    p2, c2 = marl.build_networks(other_env, other)
    with pytest.raises(PolicyFileError, match="a policy of intersection_v0, not of merge_v0"):
        marl.warm_start(p2, c2, saved, other)
    env.close(), other_env.close()


def test_observation_scale_is_shared_by_both_policies() -> None:
    layout = ObservationLayout()
    assert torch.equal(marl.observation_scale(layout), observation_scale(layout))
    env = marl.build_env(marl.Args(forecasts="off", num_agents=2))
    policy, _ = build_networks(env, NetworkConfig(policy="mlp"))
    assert policy(env.reset())[GROUP, "action"].shape == (2, 2)
    env.close()


@pytest.mark.parametrize("task", ["crossing", "priority_crossing", "roundabout_entry"])
def test_tasks_build_their_env_and_put_agents_before_the_conflicts(task: str) -> None:
    from hpnet_marl.tasks import TASKS

    env_name = TASKS[task]["env"]
    args = marl.Args(forecasts="off", task=task, env=env_name, num_agents=4)
    assert args.episode_steps == TASKS[task]["max_cycles"]
    assert args.reward == TASKS[task]["reward"]
    assert marl.Args(forecasts="off", task=task, env=env_name, reward_goal=5.0).reward.goal == 5.0
    env = marl.build_env(args)
    raw = pettingzoo_env(env).unwrapped
    for seed in range(3):
        env.reset(seed=seed)
        s = raw.world.s[raw._slots]
        assert len(s) == 4 and (s >= 35.0).all() and (s <= 50.0).all()
    assert raw.max_cycles == TASKS[task]["max_cycles"]
    # only the priority task's traffic keeps its right of way over the agents
    assert raw.world.config.yield_to_agents == (task != "priority_crossing")
    env.close()


def test_policy_files_from_before_the_new_settings_load_as_mlp(tmp_path: Path) -> None:
    assert marl.main(["--forecasts", "off", *TINY, "--output", str(tmp_path)]) == 0
    state = torch.load(tmp_path / "marl_off_seed0.pt", weights_only=True)
    state.pop("digest", None)  # older files have none
    for key in ("policy", "env", "task", "heads", "set_pooling"):  # what an older file lacks
        del state["args"][key]
    state["args"].update(max_cycles=12, reward_progress=0.3, reward_goal=10.0)
    torch.save(state, tmp_path / "old.pt")
    policy, env, args = marl.load_policy(tmp_path / "old.pt")
    assert (args.policy, args.env, args.task) == ("mlp", "intersection_v0", "default")
    assert policy(env.reset())[GROUP, "action"].shape == (2, 2)
    env.close()


@pytest.mark.parametrize("policy_name", ["set", "mlp"])
def test_networks_take_a_batch_of_envs_as_each_env_alone(policy_name: str) -> None:
    """On data ``[N, T]`` of a batched env, the tokens (the forecast matching included), the
    policy's parameters and the critic's values of env ``b`` are those of its data ``[T]``."""
    args = marl.Args(
        forecasts="cv", num_agents=3, policy=policy_name, hidden=32, max_cycles=10, num_envs=2
    )
    env = marl.build_env(args)
    assert env.batch_size == (2,)
    policy, critic = marl.build_networks(env, args)
    torch.manual_seed(0)
    for p in policy.parameters():  # away from the near-zero output layer
        torch.nn.init.normal_(p, std=0.3)
    env.set_seed(0)
    data = env.rollout(6, policy, break_when_any_done=False)
    assert data.batch_size == (2, 6)
    keys = [(GROUP, "loc"), (GROUP, "scale")]
    if policy_name == "set":
        keys += SET_KEYS
    batched = critic(policy.get_dist_params(data.clone(False)))
    assert batched[GROUP, "state_value"].shape == (2, 6, 3, 1)
    for b in range(2):
        alone = critic(policy.get_dist_params(data[b].clone(False)))
        for key in [*keys, (GROUP, "state_value")]:
            torch.testing.assert_close(batched[key][b], alone[key], rtol=1e-5, atol=1e-6)
    if policy_name == "set":
        assert batched[GROUP, "tokens"][..., -1].sum() > 0  # forecasts were matched
    env.close()
