"""``interaction_v0``: logged traffic, on a synthetic log and (when available) on real data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from envs import interaction_v0
from envs.lanegraph import LaneGraph, Lanelet
from envs.sim.drivable import DrivableArea
from envs.sim.env import DrivingEnv
from envs.sim.kinematics import inverse_bicycle
from envs.sim.replay import LogData, LogScenario
from envs.sim.world import Kind

SCENARIO = "DR_USA_Intersection_EP0"
FIXTURE_ROOT = Path(__file__).parent / "fixtures" / "interaction"
"""The synthetic INTERACTION-layout root of ``fixtures/make_fixtures.py`` (``SYN_Straight``)."""


def synthetic_log() -> LogData:
    """Three cars on a 200 m straight road, 100 frames: track 1 at 10 m/s from x=10, track 2
    at 8 m/s from x=40, track 3 parked at x=150; track 4 appears at frame 20 at x=0, 12 m/s."""
    c = np.array([[0.0, 0.0], [200.0, 0.0]])
    up = np.array([0.0, 1.75])
    lane = Lanelet(1, c, c + up, c - up, 200.0, "lanelet", "road", (), (), None, None)
    graph = LaneGraph("synthetic", {1: lane})
    frames = 100
    t = np.arange(frames) * 0.1
    pos = np.zeros((4, frames, 2))
    pos[0, :, 0] = 10 + 10 * t
    pos[1, :, 0] = 40 + 8 * t
    pos[2, :, 0] = 150
    pos[3, :, 0] = 12 * (t - 2.0)
    valid = np.ones((4, frames), dtype=bool)
    valid[3, :20] = False
    pos[3, :20] = 0
    vel = np.zeros_like(pos)
    vel[:, :, 0] = np.array([10.0, 8.0, 0.0, 12.0])[:, None]
    vel[3, :20] = 0
    return LogData(
        "synthetic",
        graph,
        DrivableArea.from_lane_graph(graph),
        np.array([1, 2, 3, 4]),
        1,
        pos,
        np.zeros((4, frames)),
        vel,
        valid,
        np.full(4, 4.5),
        np.full(4, 1.8),
        np.full(4, frames - 1),
    )


def synthetic_env(background: str, **kw) -> DrivingEnv:
    from envs.interaction_v0 import InteractionConfig

    cfg = InteractionConfig(num_agents=1, background=background, start_frame=1, max_cycles=60, **kw)
    log = synthetic_log()
    scenario = LogScenario(
        log, cfg.num_agents, background, cfg.start_frame, cfg.min_frames, cfg.max_cycles, cfg.world
    )
    return DrivingEnv(scenario, cfg)


def test_synthetic_log_replay_follows_the_log() -> None:
    env = synthetic_env("log")
    env.reset(seed=0)
    agent_track = int(env.agent_track_id("agent_0"))
    assert agent_track in (1, 2)  # the parked car is never taken over
    log = env.scenario.log
    for t in range(40):
        env.step({"agent_0": np.zeros(2)})
        states = env.vehicle_states()
        for tid, pos, controlled in zip(
            states["track_id"], states["position"], states["controlled"], strict=True
        ):
            if not controlled:
                np.testing.assert_allclose(pos, log.position[int(tid) - 1, t + 1])
        # track 4 enters at frame index 20
        assert ("4" in set(states["track_id"])) == (t + 1 >= 20)


def test_synthetic_idm_background_reacts_and_never_collides() -> None:
    env = synthetic_env("idm")
    env.reset(seed=1)
    w = env.world
    # the agent brakes hard: an IDM vehicle behind it must stop in time
    for _ in range(60):
        if not env.agents:
            break
        *_, info = env.step({"agent_0": np.array([-4.0, 0.0])})
        assert not info["agent_0"]["collision"]
    idm = w.active & (w.kind == Kind.IDM)
    assert idm.any()
    parked = w.active & (w.kind == Kind.REPLAY)
    np.testing.assert_allclose(w.position[parked], [[150.0, 0.0]])


def fixture_config(background: str) -> dict:
    """``interaction_v0`` on the synthetic fixture recording (100 frames, 4 cars)."""
    return {
        "root": str(FIXTURE_ROOT),
        "scenario": "SYN_Straight",
        "num_agents": 2,
        "min_frames": 20,
        "max_cycles": 30,
        "background": background,
    }


@pytest.mark.parametrize("background", ["log", "idm"])
def test_parallel_and_aec_api_on_the_fixture_recording(background) -> None:
    parallel_api_test(interaction_v0.parallel_env(**fixture_config(background)), num_cycles=30)
    api_test(interaction_v0.env(**fixture_config(background)), num_cycles=30)
    parallel_seed_test(lambda: interaction_v0.parallel_env(**fixture_config(background)))


def test_the_recording_is_the_environments_log() -> None:
    env = interaction_v0.parallel_env(**fixture_config("log"))
    assert env.log is env.scenario.log
    assert env.log.scenario == "SYN_Straight" and sorted(env.log.track_ids) == [1, 2, 3, 4]
    assert interaction_v0.raw_env(**fixture_config("log")).unwrapped.log is env.log  # cached


def real_env(root, **kw) -> DrivingEnv:
    return interaction_v0.parallel_env(root=str(root), scenario=SCENARIO, **kw)


@pytest.mark.real_data
@pytest.mark.parametrize("background", ["log", "idm"])
def test_inverse_kinematics_reproduce_the_log_within_half_a_metre(
    interaction_root, background
) -> None:
    env = real_env(interaction_root, num_agents=4, background=background)
    log = env.log
    checked = 0
    for seed in range(3):
        env.reset(seed=seed)
        f0 = env.scenario.start
        rows = {
            a: int(np.flatnonzero(log.track_ids == int(env.agent_track_id(a)))[0])
            for a in env.agents
        }
        w = env.world
        actions = {
            a: inverse_bicycle(
                log.position[k, f0 : f0 + 31],
                w.heading[env._slot[a]],
                w.speed[env._slot[a]],
                w.length[env._slot[a]],
                0.1,
            )
            for a, k in rows.items()
        }
        for t in range(30):
            if not env.agents:
                break
            alive = list(env.agents)
            _, _, term, _, info = env.step({a: actions[a][t] for a in alive})
            for a in alive:
                err = np.linalg.norm(w.position[env._slot[a]] - log.position[rows[a], f0 + t + 1])
                assert err < 0.5, (a, t, err)
                checked += 1
                assert not term[a] or info[a]["goal"] or info[a]["collision"]
    assert checked >= 3 * 4 * 25
    # the same agents with zero actions do leave their logs: the check can fail
    env.reset(seed=0)
    f0 = env.scenario.start
    a = env.agents[0]
    k = int(np.flatnonzero(log.track_ids == int(env.agent_track_id(a)))[0])
    drift = []
    for t in range(30):
        if a not in env.agents:
            break
        env.step({b: np.array([-4.0, 0.3]) for b in env.agents})
        drift.append(np.linalg.norm(env.world.position[env._slot[a]] - log.position[k, f0 + t + 1]))
    assert max(drift) > 0.5


@pytest.mark.real_data
def test_real_log_background_replays_exactly(interaction_root) -> None:
    env = real_env(interaction_root, num_agents=2, background="log", start_frame=1000)
    env.reset(seed=0)
    log = env.log
    for t in range(20):
        if not env.agents:
            break
        env.step({a: np.zeros(2) for a in env.agents})
        s = env.vehicle_states()
        f = 1000 - log.first_frame + t + 1
        rep = ~s["controlled"]
        k = np.searchsorted(log.track_ids, s["track_id"][rep].astype(np.int64))
        np.testing.assert_allclose(s["position"][rep], log.position[k, f])
        assert set(log.track_ids[log.valid[:, f]].astype(str)) >= set(s["track_id"][rep])


@pytest.mark.real_data
@pytest.mark.parametrize("background", ["log", "idm"])
def test_real_parallel_and_aec_api_and_seed(interaction_root, background) -> None:
    parallel_api_test(
        real_env(interaction_root, background=background, max_cycles=30), num_cycles=30
    )
    api_test(
        interaction_v0.env(
            root=str(interaction_root), scenario=SCENARIO, background=background, max_cycles=30
        ),
        num_cycles=30,
    )
    parallel_seed_test(lambda: real_env(interaction_root, background=background), num_cycles=10)


@pytest.mark.real_data
def test_real_scene_uses_log_track_ids(interaction_root) -> None:
    env = real_env(interaction_root, background="idm", start_frame=1000)
    env.reset(seed=0)
    for _ in range(5):
        env.step({a: np.zeros(2) for a in env.agents})
    scene = env.current_scene(10)
    assert set(scene.agents.track_ids) <= set(env.log.track_ids.astype(str))
    assert scene.scenario == SCENARIO and scene.lane_graph is env.log.lane_graph
    for agent in env.agents:
        assert env.agent_track_id(agent) in scene.agents.track_ids


def test_missing_root_is_a_clear_error(monkeypatch) -> None:
    monkeypatch.delenv("HPNET_INTERACTION_ROOT", raising=False)
    with pytest.raises(ValueError, match="HPNET_INTERACTION_ROOT"):
        interaction_v0.parallel_env()


def test_synthetic_episode_runs_past_the_end_of_the_log() -> None:
    from envs.interaction_v0 import InteractionConfig

    log = synthetic_log()
    cfg = InteractionConfig(
        num_agents=1, background="log", start_frame=60, max_cycles=80, min_frames=31
    )
    scenario = LogScenario(log, 1, "log", 60, 31, 80, cfg.world)
    env = DrivingEnv(scenario, cfg)
    env.reset(seed=0)
    steps = 0
    while env.agents:  # the agent brakes to a stop, so it never reaches its goal
        env.step({a: np.array([-4.0, 0.0]) for a in env.agents})
        steps += 1
    assert steps == 80  # truncated, 40 steps after the log (100 frames) has ended
    assert not (env.world.active & (env.world.kind == Kind.REPLAY)).any()


@pytest.mark.parametrize("num_agents", [2, 3])
def test_agents_prefer_moving_vehicles_and_fill_up_with_parked_ones(num_agents) -> None:
    """At frame 1 tracks 1 and 2 move and track 3 is parked: two agents take the movers, a
    third takes the parked car rather than leaving a possible agent out of the episode
    (SuperSuit's vector envs need every possible agent at reset)."""
    from envs.interaction_v0 import InteractionConfig

    cfg = InteractionConfig(num_agents=num_agents, background="log", start_frame=1, max_cycles=20)
    scenario = LogScenario(
        synthetic_log(), num_agents, "log", 1, cfg.min_frames, cfg.max_cycles, cfg.world
    )
    env = DrivingEnv(scenario, cfg)
    for seed in range(5):
        env.reset(seed=seed)
        assert env.agents == env.possible_agents
        tracks = {env.agent_track_id(a) for a in env.agents}
        assert tracks == ({"1", "2"} if num_agents == 2 else {"1", "2", "3"})
