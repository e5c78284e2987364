"""State the simulator keeps between steps: a copied environment runs on exactly like the
original (no cached table or view is left pointing at the original's arrays), and the cached
slot tables of the live agents hold what they summarise and follow the population."""

from __future__ import annotations

import copy

import numpy as np

from envs import roundabout_v0
from envs.builders import procedural_map_data
from envs.lane_keeping import lane_keeping_policy
from envs.sim.idm import IDMParams
from envs.sim.traffic import MapData, TrafficConfig
from envs.sim.world import Kind, World


def _policy_actions(env, obs) -> dict[str, np.ndarray]:
    agents = list(env.agents)
    act = lane_keeping_policy(np.stack([obs[a] for a in agents]), env.config.observation)
    return dict(zip(agents, act, strict=True))


def test_a_deep_copy_runs_on_like_the_original() -> None:
    traffic = roundabout_v0.RoundaboutConfig().traffic
    env = roundabout_v0.parallel_env(
        num_agents=4,
        traffic=TrafficConfig(
            background_vehicles=10,
            desired_speed=traffic.desired_speed,
            agent_speed=traffic.agent_speed,
        ),
        max_cycles=200,
    )
    obs, _ = env.reset(seed=4)
    for _ in range(15):  # the caches of this population are filled
        obs, *_ = env.step(_policy_actions(env, obs))
    twin, twin_obs = copy.deepcopy((env, obs))
    moved = 0.0
    for _ in range(40):
        if not env.agents:
            break
        before = env.world.position.copy()
        obs, rew, term, trunc, _ = env.step(_policy_actions(env, obs))
        twin_obs, twin_rew, twin_term, twin_trunc, _ = twin.step(_policy_actions(twin, twin_obs))
        assert twin_rew == rew and twin_term == term and twin_trunc == trunc
        for a in obs:
            assert np.array_equal(twin_obs[a], obs[a])
        assert np.array_equal(twin.world.position, env.world.position)
        assert np.array_equal(twin.world.velocity, env.world.velocity)
        assert np.array_equal(twin.world.action, env.world.action)
        moved += float(np.abs(env.world.position - before).sum())
    assert moved > 10.0  # the vehicles did move, in both


def _merge_world_with_two_idm(
    capacity: int, idm: IDMParams | None = None
) -> tuple[MapData, World, np.ndarray]:
    """A merge_v0 world of ``capacity`` slots holding two IDM vehicles (paths 0 and 1, at 0 and
    5 m, 5 m/s, 4.5 x 1.8 m); returns the map data, the world and the vehicles' slots."""
    data = procedural_map_data("merge")
    world = World(data.paths, capacity, conflicts=data.conflicts)
    slots = world.add(
        Kind.IDM,
        np.array([0, 1]),
        np.array([0.0, 5.0]),
        np.full(2, 5.0),
        np.full(2, 4.5),
        np.full(2, 1.8),
        idm=idm,
    )
    return data, world, slots


def test_slot_tables_summarise_the_slots_and_follow_the_population() -> None:
    data, world, idm = _merge_world_with_two_idm(8)
    agents = world.add(
        Kind.CONTROLLED,
        np.array([1, 0]),
        np.array([20.0, 30.0]),
        np.full(2, 5.0),
        np.array([4.0, 5.0]),
        np.array([1.7, 1.9]),
    )
    t = world.slot_tables(agents)
    assert world.slot_tables(agents.copy()) is t  # the same slots: the cached tables
    assert t.path.tolist() == [1, 0]
    assert t.base.tolist() == [data.paths.stride, 0]
    assert t.last_segment.tolist() == data.paths.last_segment[[1, 0]].tolist()
    assert np.array_equal(t.goal_at, data.paths.length[[1, 0]] - world.config.goal_tolerance)
    assert t.length.tolist() == [4.0, 5.0] and t.width.tolist() == [1.7, 1.9]
    assert t.rows.tolist() == [2, 3]  # after the two IDM vehicles
    assert t.not_self.tolist() == [[True, True, False, True], [True, True, True, False]]
    assert world.slot_tables(agents[::-1]).path.tolist() == [0, 1]  # other slots: rebuilt
    world.remove(idm[:1])  # the population changes: rows are recomputed
    t2 = world.slot_tables(agents)
    assert t2 is not t
    assert t2.rows.tolist() == [1, 2]
    assert t2.not_self.shape == (2, 3)


def test_idm_parameters_are_kept_per_slot_by_name() -> None:
    _, world, idm = _merge_world_with_two_idm(
        5, IDMParams(desired_speed=np.array([8.0, 12.0]), min_gap=3.0)
    )
    agent = world.add(Kind.CONTROLLED, [0], [30.0], [5.0], [4.5], [1.8])
    got = IDMParams.from_table(world.idm, np.concatenate([idm, agent]))
    assert got.desired_speed.tolist() == [8.0, 12.0, 10.0]  # the agent: the defaults
    assert got.min_gap.tolist() == [3.0, 3.0, 2.0]
    assert got.time_headway.tolist() == [1.5] * 3
    assert got.max_accel.tolist() == [1.5] * 3 and got.comfort_decel.tolist() == [2.5] * 3
    assert world.idm["desired_speed"][idm].tolist() == [8.0, 12.0]  # read by name
    # a copy of the world's arrays is a copy of its IDM parameters (what hpnet_marl's oracle
    # relies on to roll a copy forward)
    twin = world.idm.copy()
    IDMParams(min_gap=9.0).write(twin, idm)
    assert world.idm["min_gap"][idm].tolist() == [3.0, 3.0]
