"""--base-driver: the policy starts as the scripted lane keeper and its file says so."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from envs.lane_keeping import lane_keeping_policy
from envs.sim.observation import ObservationLayout
from hpnet_marl.driver_base import SATURATION, ScriptedDriverLocation
from hpnet_marl.policy import observation_layout
from tests.hpnet_marl.tiny_runs import tiny_marl_args
from training import marl

GROUP = marl.GROUP


def _lane_keeper(env, observation: torch.Tensor) -> np.ndarray:
    high = env.full_action_spec_unbatched[GROUP, "action"].space.high.reshape(-1, 2)[0]
    flat = observation.reshape(-1, observation.shape[-1]).numpy()
    out = lane_keeping_policy(
        flat, observation_layout(env), max_accel=float(high[0]), max_steer=float(high[1])
    )
    return out.reshape(*observation.shape[:-1], 2)


def test_the_location_is_the_lane_keepers_action_before_tanh() -> None:
    env = marl.build_env(marl.Args(forecasts="off", num_agents=3, max_cycles=12))
    space = env.full_action_spec_unbatched[GROUP, "action"].space
    module = ScriptedDriverLocation(observation_layout(env), space.low, space.high)
    td = env.rollout(5, break_when_any_done=False)
    observation = td[GROUP, "observation"]  # [5, A, O]
    expected = _lane_keeper(env, observation)
    half = space.high.reshape(-1, 2)[0].numpy()
    unit = np.clip(expected / half, -SATURATION, SATURATION)
    location = module(observation)
    assert location.shape == (5, 3, 2)
    np.testing.assert_allclose(torch.tanh(location).numpy(), unit, atol=1e-5)
    assert (unit[..., 0] != 0).any()  # the test sees real accelerations, not only zeros
    env.close()


@pytest.mark.parametrize("policy", ["mlp", "set"])
def test_an_untrained_base_driver_policy_drives_as_the_lane_keeper(policy: str) -> None:
    args = marl.Args(forecasts="cv", policy=policy, num_agents=2, max_cycles=12, base_driver=True)
    torch.manual_seed(0)
    env = marl.build_env(args)
    actor, _ = marl.build_networks(env, args)
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        action = actor(td.clone())[GROUP, "action"].numpy()
    half = env.full_action_spec_unbatched[GROUP, "action"].space.high.reshape(-1, 2)[0].numpy()
    bound = SATURATION * half
    expected = np.clip(_lane_keeper(env, td[GROUP, "observation"]), -bound, bound)
    np.testing.assert_allclose(action, expected, atol=0.01 * half.max())
    # the correction is what trains: the policy's parameters get gradients through it
    out = actor(td.clone())
    out[GROUP, "loc"].sum().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.parameters())
    env.close()


def test_a_base_driver_policy_file_keeps_its_base(tmp_path: Path, capsys) -> None:
    flags = ["--forecasts", "off", "--policy", "set", "--base-driver", "true", *tiny_marl_args()]
    more = ["--driver-neighbours", "4", "--driver-plan", "route", "--driver-look-ahead", "7"]
    more += ["--driver-horizon", "2"]
    assert marl.main([*flags, *more, "--output", str(tmp_path)]) == 0
    saved = tmp_path / "marl_off_seed0.pt"
    actor, env, args = marl.load_policy(saved)
    assert args.base_driver
    driver = next(m for m in actor.modules() if isinstance(m, ScriptedDriverLocation))
    assert (driver.neighbours, driver.forecasts, driver.plan, driver.look_ahead) == (
        4,
        False,
        "route",
        7.0,
    )
    assert driver.horizon == 2.0
    assert (GROUP, "driver_loc") in actor(env.reset()).keys(include_nested=True)
    env.close()
    without = ["--forecasts", "off", "--policy", "set", *tiny_marl_args()]
    assert marl.main([*without, "--init-from", str(saved), "--output", str(tmp_path / "b")]) == 2
    assert "driver plan route, look-ahead 7 m, horizon 2 s), this run's is set of 32" in (
        capsys.readouterr().err
    )


def test_a_base_driver_file_from_before_the_look_ahead_steers_8_m_ahead(tmp_path: Path) -> None:
    flags = ["--forecasts", "off", "--policy", "set", "--base-driver", "true", *tiny_marl_args()]
    assert marl.main([*flags, "--output", str(tmp_path)]) == 0
    state = torch.load(tmp_path / "marl_off_seed0.pt", weights_only=True)
    state.pop("digest", None)
    del state["args"]["driver_look_ahead"]  # what a file of the tenth session lacks
    del state["args"]["driver_horizon"]  # and of the twelfth
    torch.save(state, tmp_path / "old.pt")
    actor, env, args = marl.load_policy(tmp_path / "old.pt")
    driver = next(m for m in actor.modules() if isinstance(m, ScriptedDriverLocation))
    assert args.driver_look_ahead == driver.look_ahead == 8.0
    assert args.driver_horizon is driver.horizon is None  # the plan's look-ahead
    env.close()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--driver-plan", "route"], "--driver-plan route needs --base-driver true"),
        (["--base-driver", "true", "--driver-plan", "curvy"], "--driver-plan must be one of"),
        (["--base-driver", "true", "--driver-look-ahead", "0"], "--driver-look-ahead must be in"),
        (["--base-driver", "true", "--driver-look-ahead", "25"], "(0, 20] metres"),
        (["--driver-horizon", "2"], "--driver-horizon needs --base-driver true"),
        (["--base-driver", "true", "--driver-horizon", "3.5"], "(0, 3] seconds"),
        (["--base-driver", "true", "--driver-horizon", "2.25"], "multiple of 0.1"),
        (["--base-driver", "true", "--driver-horizon", "0"], "--driver-horizon must be"),
    ],
)
def test_a_bad_driver_plan_stops_before_training(tmp_path: Path, capsys, flags, message) -> None:
    argv = ["--forecasts", "off", "--policy", "set", *flags, *tiny_marl_args()]
    assert marl.main([*argv, "--output", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing was written


def _paths_ahead(observation: np.ndarray, layout, offset: float) -> np.ndarray:
    """``[C, 1, 30, 2]`` one neighbour path per agent: where the agent will be at its current
    speed, ``offset`` metres to its left (0: on the agent's own future)."""
    speed = layout.split(observation)["speed"]
    t = np.arange(1, 31) * 0.1
    path = np.zeros((len(speed), 1, 30, 2), dtype=np.float32)
    path[..., 0] = speed[:, None, None] * t
    path[..., 1] = offset
    return path


def test_the_lane_keeper_brakes_for_a_path_and_not_for_one_away() -> None:
    env = marl.build_env(marl.Args(forecasts="off", num_agents=3, max_cycles=12))
    layout = observation_layout(env)
    observation = env.reset()[GROUP, "observation"].numpy()
    valid = np.ones((3, 1), dtype=bool)
    crossing = lane_keeping_policy(
        observation, layout, paths=_paths_ahead(observation, layout, 0.0), paths_valid=valid
    )
    away = lane_keeping_policy(
        observation, layout, paths=_paths_ahead(observation, layout, 30.0), paths_valid=valid
    )
    nobody = lane_keeping_policy(
        observation, layout, paths=_paths_ahead(observation, layout, 0.0), paths_valid=~valid
    )
    np.testing.assert_array_equal(crossing[:, 0], -4.0)  # full braking
    assert (away[:, 0] > -4.0).all()
    np.testing.assert_array_equal(away, nobody)  # a far path and no path are the same
    np.testing.assert_array_equal(crossing[:, 1], away[:, 1])  # the steering is unchanged
    with pytest.raises(ValueError, match="paths of 5 steps, the horizon needs 20"):
        lane_keeping_policy(
            observation,
            layout,
            paths=_paths_ahead(observation, layout, 0.0)[:, :, :5],
            paths_valid=valid,
        )
    env.close()


def test_the_lane_keeper_can_brake_for_its_nearest_neighbours_only() -> None:
    layout = ObservationLayout()
    observation = np.zeros((2, layout.size), dtype=np.float32)
    fields = layout.split(observation)  # views: writing them writes the observation
    fields["neighbours_valid"][:] = 0.0
    # agent 0: its 3rd nearest neighbour 2 m ahead, standing; agent 1: its 7th
    for agent, slot in ((0, 2), (1, 6)):
        fields["neighbours_valid"][agent, slot] = 1.0
        fields["neighbours_x"][agent, slot] = 2.0
    every = lane_keeping_policy(observation, layout)
    nearest = lane_keeping_policy(observation, layout, neighbours=4)
    np.testing.assert_array_equal(every[:, 0], [-4.0, -4.0])
    # agent 1's 7th neighbour is not among the 4 nearest: it speeds up from standing
    np.testing.assert_array_equal(nearest[:, 0], [-4.0, 4.0])


def test_the_horizon_says_how_far_ahead_the_lane_keeper_brakes() -> None:
    layout = ObservationLayout()
    observation = np.zeros((1, layout.size), dtype=np.float32)
    fields = layout.split(observation)
    fields["neighbours_valid"][:] = 0.0
    fields["speed"][0] = 10.0
    # a standing vehicle 27 m ahead: within 5 m of the agent's straight future after 2.2 s
    fields["neighbours_valid"][0, 0] = 1.0
    fields["neighbours_x"][0, 0] = 27.0
    brakes = {
        horizon: lane_keeping_policy(observation, layout, horizon=horizon)[0, 0]
        for horizon in (None, 2.0, 2.1, 2.3, 3.0)
    }
    assert brakes == {None: -2.0, 2.0: -2.0, 2.1: -2.0, 2.3: -4.0, 3.0: -4.0}
    with pytest.raises(ValueError, match=r"horizon must be a multiple of 0.1 in \(0, 3\]"):
        lane_keeping_policy(observation, layout, horizon=3.1)


def test_a_forecast_driver_brakes_for_the_most_probable_mode() -> None:
    args = marl.Args(
        forecasts="cv",
        policy="set",
        num_agents=3,
        max_cycles=12,
        base_driver=True,
        driver_forecasts=True,
    )
    env = marl.build_env(args)
    layout = observation_layout(env)
    space = env.full_action_spec_unbatched[GROUP, "action"].space
    module = ScriptedDriverLocation(layout, space.low, space.high, forecasts=True)
    td = env.reset()
    observation = td[GROUP, "observation"]
    forecast, mask = td[GROUP, "forecast"].clone(), td[GROUP, "forecast_mask"].clone()
    modes = forecast.shape[1]
    # mode 0 on every agent's own future, the other modes far away: the driver brakes
    forecast[:, 1:] = 1000.0
    forecast[:, 0, :1] = torch.from_numpy(_paths_ahead(observation.numpy(), layout, 0.0))
    mask[:, 0] = True
    braking = torch.tanh(module(observation, forecast, mask))[..., 0]
    torch.testing.assert_close(braking, torch.full((3,), -SATURATION))
    # the same path in a less probable mode only: no braking
    shifted = torch.cat([forecast[:, 1:2], forecast[:, :1], forecast[:, 2:]], dim=1)
    assert shifted.shape[1] == modes
    assert (torch.tanh(module(observation, shifted, mask))[..., 0] > -SATURATION).all()
    with pytest.raises(ValueError, match="needs the forecast keys"):
        module(observation)
    env.close()


def test_a_policy_with_driver_forecasts_reads_the_forecasts_keys(tmp_path: Path, capsys) -> None:
    flags = ["--forecasts", "cv", "--policy", "set", "--base-driver", "true", *tiny_marl_args()]
    assert marl.main([*flags, "--driver-forecasts", "true", "--output", str(tmp_path)]) == 0
    actor, env, args = marl.load_policy(tmp_path / "marl_cv_seed0.pt")
    assert args.driver_forecasts
    driver = next(m for m in actor.modules() if isinstance(m, ScriptedDriverLocation))
    assert driver.forecasts
    env.close()
    off = ["--forecasts", "off", "--policy", "set", "--base-driver", "true", *tiny_marl_args()]
    assert marl.main([*off, "--driver-forecasts", "true", "--output", str(tmp_path / "b")]) == 2
    assert "--driver-forecasts true needs --base-driver true and forecasts" in (
        capsys.readouterr().err
    )


def _on_a_route(layout: ObservationLayout, speed: float, lane_points: np.ndarray) -> np.ndarray:
    """``[1, O]`` the observation of an agent at ``speed`` m/s whose route passes through
    ``lane_points`` ``[K, 2]`` (ego frame), nobody observed around it."""
    observation = np.zeros((1, layout.size), dtype=np.float32)
    fields = layout.split(observation)
    fields["speed"][:] = speed
    fields["length"][:] = 4.5
    fields["lane_points"][0] = lane_points
    return observation


def _straight_lane(layout: ObservationLayout) -> np.ndarray:
    s = layout.lane_spacing * np.arange(1, layout.num_lane_points + 1)
    return np.stack([s, np.zeros_like(s)], -1)


def test_a_waiting_agent_on_the_route_plan_waits_for_a_gap() -> None:
    layout = ObservationLayout()
    waiting = _on_a_route(layout, 0.0, _straight_lane(layout))
    t = np.arange(1, 31) * 0.1
    crossing = np.zeros((1, 1, 30, 2))  # a vehicle crossing 8 m ahead, at y = 0 after 1.5 s
    crossing[..., 0] = 8.0
    crossing[..., 1] = -15.0 + 10.0 * t
    valid = np.ones((1, 1), dtype=bool)
    straight = lane_keeping_policy(waiting, layout, paths=crossing, paths_valid=valid)
    route = lane_keeping_policy(waiting, layout, paths=crossing, paths_valid=valid, plan="route")
    assert straight[0, 0] > 0.0  # standing still, nothing ever comes within 5 m of it: it goes
    assert route[0, 0] == -4.0  # driving off, it would meet the crossing vehicle: it waits
    later = crossing.copy()
    later[..., 1] = -45.0 + 10.0 * t  # the same vehicle 3 s later: out of the 3 s look-ahead
    assert (
        lane_keeping_policy(waiting, layout, paths=later, paths_valid=valid, plan="route")[0, 0]
        > 0.0
    )


def test_the_route_plan_follows_a_curved_route_and_ignores_a_follower() -> None:
    layout = ObservationLayout()
    arc = layout.lane_spacing * np.arange(1, layout.num_lane_points + 1)
    left_turn = np.stack([10.0 * np.sin(arc / 10.0), 10.0 - 10.0 * np.cos(arc / 10.0)], -1)
    agent = _on_a_route(layout, 8.0, left_turn)
    valid = np.ones((1, 1), dtype=bool)
    standing = np.zeros((1, 1, 30, 2))
    standing[..., :] = [10.0 * np.sin(1.2), 10.0 - 10.0 * np.cos(1.2)]  # on the turn, 12 m on
    straight = lane_keeping_policy(agent, layout, paths=standing, paths_valid=valid)
    route = lane_keeping_policy(agent, layout, paths=standing, paths_valid=valid, plan="route")
    assert straight[0, 0] > -4.0 and route[0, 0] == -4.0
    follower = np.zeros((1, 1, 30, 2))  # 3 m behind on the route, as fast: never ahead of it
    s = np.clip(8.0 * np.arange(1, 31) * 0.1 - 3.0, 0.0, None)
    follower[0, 0] = np.stack([10.0 * np.sin(s / 10.0), 10.0 - 10.0 * np.cos(s / 10.0)], -1)
    follower[0, 0, :4] = [[-3.0 + 8.0 * 0.1 * k, 0.0] for k in range(1, 5)]
    chased = lane_keeping_policy(agent, layout, paths=follower, paths_valid=valid, plan="route")
    assert chased[0, 0] > -4.0
    with pytest.raises(ValueError, match="plan must be one of straight, route"):
        lane_keeping_policy(agent, layout, plan="zigzag")
