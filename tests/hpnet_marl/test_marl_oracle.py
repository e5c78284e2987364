"""hpnet_marl.oracle: the simulator's own future as a forecast, in the HPNet observation layout."""

from __future__ import annotations

import numpy as np
import pytest
from torchrl.envs.utils import check_env_specs

from envs import intersection_v0
from envs.sim.traffic import TrafficConfig
from envs.sim.world import Kind, WorldConfig
from hpnet_marl import ForecastWrapper, make_env, to_agent_frame
from hpnet_marl.oracle import OracleForecaster, route_following_actions, simulate_future
from hpnet_marl.tasks import TASKS

HORIZON = 30


def _drive(env) -> None:
    """One step of every live agent by the oracle's own rule."""
    raw = env.unwrapped
    actions = route_following_actions(raw.world, raw._slots)
    env.step(dict(zip(raw.agents, actions, strict=True)))


def _log(raw) -> dict[int, np.ndarray]:
    world = raw.world
    slots = np.flatnonzero(world.active)
    tracks = world.track_id[slots].tolist()
    return {t: world.position[s].copy() for s, t in zip(slots, tracks, strict=True)}


@pytest.mark.parametrize("yield_to_agents", [True, False])
def test_oracle_future_of_background_vehicles_is_their_logged_future(
    yield_to_agents: bool,
) -> None:
    # the rollout keeps the world's giving-way rule: traffic that gives way to the agents, and
    # traffic with the right of way (the priority_crossing task: with the crossing task's agents
    # starting near the conflict points, a rollout that gave way to them would miss)
    env = intersection_v0.parallel_env(
        num_agents=4,
        max_cycles=200,
        world=WorldConfig(yield_to_agents=yield_to_agents),
        traffic=TASKS["priority_crossing"]["traffic"],
    )
    env.reset(seed=3)
    for _ in range(5):
        _drive(env)
    kinds = dict(zip(env.world.track_id.tolist(), env.world.kind.tolist(), strict=True))
    ids, positions, present = simulate_future(env, HORIZON)
    log = []
    for _ in range(HORIZON):
        _drive(env)
        log.append(_log(env))
    checked = 0
    for i, track in enumerate(ids.tolist()):
        future = [frame.get(track) for frame in log]
        if any(p is None for p in future):  # left the map: the oracle knew when
            gone = [p is None for p in future].index(True)
            assert not present[i, gone] and present[i, :gone].all()
            continue
        assert present[i].all()
        np.testing.assert_array_equal(positions[i], np.stack(future))
        checked += kinds[track] == int(Kind.IDM)
    assert checked >= 5


def test_oracle_observation_layout_and_its_modes() -> None:
    env = ForecastWrapper(
        intersection_v0.parallel_env(num_agents=3), OracleForecaster(), num_neighbors=4
    )
    env.reset(seed=1)
    for _ in range(3):
        _drive(env)
    raw = env.unwrapped
    agents = list(raw.agents)
    pose = {
        a: (raw.world.position[raw._slot[a]].copy(), raw.world.heading[raw._slot[a]])
        for a in agents
    }
    features = env._extend({a: None for a in agents}, reset=False)
    futures: list[dict[int, np.ndarray]] = []
    for _ in range(HORIZON):
        _drive(env)
        futures.append(_log(raw))
    whole = [t for t in futures[0] if all(t in f for f in futures)]
    matched = 0
    for a in agents:
        forecast = features[a]["forecast"]  # [K, M, F, 2]
        assert forecast.shape == (6, 4, HORIZON, 2)
        np.testing.assert_array_equal(features[a]["forecast_probs"], [1, 0, 0, 0, 0, 0])
        assert not forecast[1:].any()  # the impossible modes are empty
        origin, heading = pose[a]
        for m in np.flatnonzero(features[a]["forecast_mask"]):
            # each neighbour's mode 0 is some vehicle's future as the episode then went
            errors = [
                np.abs(
                    to_agent_frame(np.stack([f[t] for f in futures]), origin, heading)
                    - forecast[0, m]
                ).max()
                for t in whole
            ]
            matched += bool(errors) and min(errors) < 1e-3  # else: it left within the horizon
    assert matched >= 3


def test_oracle_make_env_has_the_hpnet_spec() -> None:
    env = make_env(
        "intersection_v0", OracleForecaster(), num_neighbors=4, num_agents=2, max_cycles=20
    )
    check_env_specs(env)
    spec = env.observation_spec["agents"]
    assert spec["forecast"].shape == (2, 6, 4, HORIZON, 2)
    data = env.rollout(5, break_when_any_done=False)
    assert (data["next", "agents", "forecast_probs"][..., 0] == 1).all()
    env.close()


def test_oracle_refuses_an_env_without_a_simulator(straight_env_factory) -> None:
    with pytest.raises(TypeError, match="oracle forecaster needs an envs simulator"):
        ForecastWrapper(straight_env_factory(), OracleForecaster()).reset(seed=0)
    with pytest.raises(ValueError, match="num_modes and horizon"):
        OracleForecaster(num_modes=0)


def test_the_oracles_rule_for_agents_keeps_them_on_the_road_through_the_turns() -> None:
    # on an empty intersection_v0 an agent driven by the rule ends at its goal, never off the
    # road (steering 8 m ahead, the rule left the road in the right turns: 5 of 24)
    env = intersection_v0.parallel_env(
        num_agents=4, traffic=TrafficConfig(background_vehicles=0), max_cycles=250
    )
    endings = []
    for seed in range(6):
        env.reset(seed=seed)
        while env.agents:
            agents = list(env.agents)
            act = route_following_actions(env.world, env._slots)
            _, _, term, trunc, info = env.step(dict(zip(agents, act, strict=True)))
            endings += [info[a]["offroad"] for a in agents if term[a] or trunc[a]]
    assert len(endings) == 24 and not any(endings)
