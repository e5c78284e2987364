"""The procedural PettingZoo environments: API conformance (parallel and AEC), the module
names, seeding, rules, scene access and rendering."""

from __future__ import annotations

import pickle
from functools import partial

import numpy as np
import pytest
from pettingzoo import AECEnv
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
from pettingzoo.utils.conversions import aec_to_parallel
from pettingzoo.utils.wrappers import ClipOutOfBoundsWrapper, OrderEnforcingWrapper

from envs import Scene, intersection_v0, merge_v0, roundabout_v0
from envs.drawing import FrameRenderer
from envs.environment import DeclaredEnv
from envs.sim.env import INFO_FLAGS, STANDING_SPEED, DrivingEnv
from envs.sim.observation import ObservationLayout
from envs.sim.traffic import TrafficConfig
from envs.sim.world import Kind

MODULES = [intersection_v0, roundabout_v0, merge_v0]


def small_config(module, **overrides) -> dict:
    traffic = module.parallel_env.config_class().traffic  # the module's own speed ranges
    return {
        "num_agents": 3,
        "traffic": TrafficConfig(
            background_vehicles=6,
            desired_speed=traffic.desired_speed,
            agent_speed=traffic.agent_speed,
        ),
        **overrides,
    }


def small(module, **overrides):
    return module.parallel_env(**small_config(module, **overrides))


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__)
def test_parallel_api(module) -> None:
    parallel_api_test(small(module, max_cycles=40), num_cycles=40)


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__)
def test_aec_api(module) -> None:
    api_test(module.env(**small_config(module, max_cycles=40)), num_cycles=40)


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__)
def test_module_names_are_pettingzoos(module) -> None:
    """``parallel_env`` the class, ``raw_env`` its AEC conversion, ``env`` that in the Box-action
    wrappers, ``metadata`` the class's; the functions pickle by name (worker factories)."""
    assert isinstance(module.parallel_env, type)
    assert issubclass(module.parallel_env, DeclaredEnv)
    assert module.metadata is module.parallel_env.metadata
    assert module.metadata["name"] == module.__name__.split(".")[-1]
    raw = module.raw_env(num_agents=2)
    assert isinstance(raw, AECEnv) and not isinstance(raw, DrivingEnv)
    assert isinstance(raw.unwrapped, module.parallel_env)
    assert raw.unwrapped.config.num_agents == 2
    assert isinstance(aec_to_parallel(raw), module.parallel_env)  # the conversion round-trips
    wrapped = module.env(num_agents=2)
    assert isinstance(wrapped, OrderEnforcingWrapper)
    assert isinstance(wrapped.env, ClipOutOfBoundsWrapper)
    assert isinstance(wrapped.unwrapped, module.parallel_env)
    for function in (module.raw_env, module.env):
        assert function.__module__ == module.__name__
        assert module.metadata["name"] in function.__doc__
        factory = pickle.loads(pickle.dumps(partial(function, num_agents=1)))
        assert factory().unwrapped.possible_agents == ["agent_0"]
    with pytest.raises(ValueError, match="unknown config field"):
        module.env(num_agent=3)


def test_the_aec_env_clips_and_warns_as_pettingzoo_does(caplog) -> None:
    env = intersection_v0.env(**small_config(intersection_v0))
    env.reset(seed=0)
    agent = env.agent_selection
    with caplog.at_level("WARNING", logger="pettingzoo.utils.env_logger"):
        env.step(np.array([100.0, -5.0], np.float32))
    assert "outside action space" in caplog.text
    for _ in list(env.agents)[1:]:  # the parallel step runs once every agent has acted
        env.step(np.zeros(2, np.float32))
    raw = env.unwrapped
    np.testing.assert_allclose(raw.world.action[raw._slot[agent]], [4.0, -0.6])


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__)
def test_parallel_seed(module) -> None:
    parallel_seed_test(lambda: small(module), num_cycles=20)


def rollout(env, seed: int, steps: int) -> list[np.ndarray]:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    trace = [np.stack([obs[a] for a in sorted(obs)])]
    for _ in range(steps):
        if not env.agents:
            break
        acts = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        obs, *_ = env.step(acts)
        trace.append(np.stack([obs[a] for a in sorted(obs)]))
        trace.append(env.world.position[env.world.active].copy())
    return trace


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__)
def test_same_seed_same_episode_other_seed_other_episode(module) -> None:
    a, b, c = (rollout(small(module), seed, 30) for seed in (5, 5, 6))
    assert len(a) == len(b)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])


def test_metadata_and_spaces() -> None:
    env = intersection_v0.parallel_env()
    assert env.metadata == {
        "name": "intersection_v0",
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }
    assert env.possible_agents == [f"agent_{i}" for i in range(8)]
    space = env.action_space("agent_0")
    np.testing.assert_allclose(space.low, [-4.0, -0.6])
    np.testing.assert_allclose(space.high, [4.0, 0.6])
    assert space.dtype == np.float32
    assert env.observation_space("agent_3").shape == (ObservationLayout().size,) == (100,)
    with pytest.raises(ValueError, match="unknown config field"):
        intersection_v0.parallel_env(num_agent=3)


def test_nan_action_names_the_agent_and_large_actions_are_clipped() -> None:
    env = small(intersection_v0)
    env.reset(seed=0)
    acts = {a: np.zeros(2, np.float32) for a in env.agents}
    acts["agent_1"] = np.array([np.nan, 0.0], np.float32)
    with pytest.raises(ValueError, match="agent_1"):
        env.step(acts)
    acts["agent_1"] = np.array([0.0, np.inf], np.float32)
    with pytest.raises(ValueError, match="agent_1"):
        env.step(acts)
    acts = {a: np.array([100.0, -5.0], np.float32) for a in env.agents}
    env.step(acts)
    slots = [env._slot[a] for a in env.agents]
    np.testing.assert_allclose(env.world.action[slots], [[4.0, -0.6]] * len(slots))


def test_observation_fields_match_the_world() -> None:
    env = small(merge_v0)
    obs, _ = env.reset(seed=1)
    layout = env.config.observation
    w = env.world
    for agent, o in obs.items():
        f = layout.split(o)
        slot = env._slot[agent]
        assert f["speed"] == pytest.approx(w.speed[slot], rel=1e-6)
        assert f["length"] == pytest.approx(w.length[slot], rel=1e-6)
        # agents start on the route centreline, aligned with it
        assert f["heading_cos"] == pytest.approx(1.0, abs=1e-6)
        assert abs(f["lateral"]) < 1e-4
        # the first lane point lies 2 m straight ahead (the merge map's lanes start straight)
        np.testing.assert_allclose(f["lane_points"][0], [2.0, 0.0], atol=0.05)
        valid = f["neighbours_valid"] > 0
        dist = np.hypot(f["neighbours_x"], f["neighbours_y"])[valid]
        assert np.all(np.diff(dist) >= -1e-5)  # nearest first
        others = np.flatnonzero(w.active)
        others = others[others != slot]
        true = np.sort(np.linalg.norm(w.position[others] - w.position[slot], axis=1))
        true = true[true < layout.radius][: layout.num_neighbours]
        np.testing.assert_allclose(dist, true, rtol=1e-5)


def test_truncation_and_terminations_shrink_agents() -> None:
    env = small(roundabout_v0, max_cycles=15)
    env.reset(seed=3)
    steps = 0
    while env.agents:
        before = list(env.agents)
        _, _, term, trunc, info = env.step(
            {a: np.array([4.0, 0.6], np.float32) for a in env.agents}
        )
        steps += 1
        assert set(term) == set(before)
        for a in before:
            flags = info[a]
            assert term[a] == (flags["collision"] or flags["offroad"] or flags["goal"])
            assert (a in env.agents) == (not term[a] and not trunc[a])
    assert steps <= 15
    # full throttle and full steering on a roundabout leaves the road before 1.5 s
    assert env.num_steps < 15


def test_collision_infos_say_whom_an_agent_hit_and_whether_it_stood() -> None:
    # half the agents brake to a stand, the others drive at full throttle into the junction
    env = intersection_v0.parallel_env(
        num_agents=8, traffic=TrafficConfig(background_vehicles=12), max_cycles=120
    )
    seen = {"collision_agent": 0, "collision_traffic": 0, "collision_standing": 0}
    for seed in range(6):
        env.reset(seed=seed)
        while env.agents:
            throttle = {
                a: np.array([4.0 if i % 2 else -5.0, 0.0], np.float32)
                for i, a in enumerate(env.agents)
            }
            obs, _, _, _, info = env.step(throttle)
            for a, flags in info.items():
                assert set(flags) == set(INFO_FLAGS)
                assert flags["collision"] == (
                    flags["collision_agent"] or flags["collision_traffic"]
                )
                assert not flags["collision_standing"] or flags["collision"]
                if flags["collision"]:  # its speed as observed at the collision (the world
                    # may have given its slot to a new vehicle since)
                    speed = float(env.config.observation.split(obs[a][None])["speed"][0])
                    assert flags["collision_standing"] == (speed < STANDING_SPEED)
                for key in seen:
                    seen[key] += flags[key]
    assert all(count > 0 for count in seen.values()), seen


def test_offroad_penalty_and_removal() -> None:
    env = small(intersection_v0, num_agents=1, traffic=TrafficConfig(background_vehicles=0))
    env.reset(seed=0)
    seen_offroad = False
    for _ in range(100):
        if not env.agents:
            break
        _, rew, term, _, info = env.step({"agent_0": np.array([2.0, 0.6], np.float32)})
        if info["agent_0"]["offroad"]:
            seen_offroad = True
            assert term["agent_0"] and rew["agent_0"] < -4.0
    assert seen_offroad
    assert not env.world.active.any()  # the terminated agent left the world


def test_background_density_is_kept() -> None:
    env = intersection_v0.parallel_env(
        num_agents=1, max_cycles=400, traffic=TrafficConfig(background_vehicles=12)
    )
    env.reset(seed=2)
    counts, speeds = [], []
    for _ in range(300):
        if not env.agents:
            env.reset()
        env.step({a: np.array([0.0, 0.0], np.float32) for a in env.agents})
        bg = env.world.active & (env.world.kind == Kind.IDM)
        counts.append(bg.sum())
        speeds.append(env.world.speed[bg].mean())
    assert np.mean(counts[100:]) >= 10
    assert np.mean(speeds) > 3.0  # traffic flows: no gridlock


def test_current_scene_and_vehicle_states() -> None:
    env = small(intersection_v0, history_frames=10)
    env.reset(seed=4)
    for _ in range(4):
        env.step({a: np.array([0.5, 0.0], np.float32) for a in env.agents})
    scene = env.unwrapped.current_scene(num_frames=10)
    assert isinstance(scene, Scene)
    assert scene.agents.position.shape == (scene.agents.num_agents, 10, 2)
    assert scene.lane_graph is env.scenario.lane_graph
    assert scene.agents.predict.all() and not scene.agents.interest.any()
    # 5 frames exist (reset + 4 steps): the first 5 of 10 are invalid for everyone
    assert not scene.agents.valid[:, :5].any()
    np.testing.assert_array_equal(scene.frame_ids, np.arange(-5, 5))
    states = env.unwrapped.vehicle_states()
    assert list(states["track_id"]) == list(scene.agents.track_ids)
    np.testing.assert_allclose(scene.agents.position[:, -1], states["position"])
    for agent in env.agents:
        tid = env.unwrapped.agent_track_id(agent)
        n = scene.agents.track_ids.index(tid)
        assert states["controlled"][n]
        np.testing.assert_allclose(
            scene.agents.position[n, -1], env.world.position[env._slot[agent]]
        )
        # agents were there from the start: valid for the 5 recorded frames
        assert scene.agents.valid[n, 5:].all()
        # velocity is consistent with the displacement between frames (10 Hz)
        disp = np.diff(scene.agents.position[n, 5:], axis=0) / 0.1
        np.testing.assert_allclose(disp, scene.agents.velocity[n, 6:], atol=1e-6)
    with pytest.raises(ValueError, match="num_frames"):
        env.unwrapped.current_scene(num_frames=11)
    # the ring buffer stays bounded over a long run
    for _ in range(30):
        if not env.agents:
            break
        env.step({a: np.array([0.0, 0.0], np.float32) for a in env.agents})
    assert env.history.position.shape[0] == 10


def test_environment_modules_never_import_torch() -> None:
    import subprocess
    import sys

    code = (
        "import sys, envs.intersection_v0, envs.roundabout_v0, envs.merge_v0, "
        "envs.interaction_v0, envs.render, envs.drawing, envs.lane_keeping, envs.generate, "
        "envs.registry, envs.single_agent; print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_render_rgb_array_and_overlay() -> None:
    calls = []

    def overlay(ax, env) -> None:
        calls.append(len(env.vehicle_states()["track_id"]))
        ax.plot([0.0, 10.0], [0.0, 0.0], color="lime", linewidth=8)

    env = intersection_v0.parallel_env(num_agents=2, render_mode="rgb_array", overlay=overlay)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (600, 600, 3) and frame.dtype == np.uint8
    assert calls and calls[0] == env.world.active.sum()
    # controlled agents are red, background blue, the overlay lime
    red = (frame[..., 0] > 180) & (frame[..., 1] < 80) & (frame[..., 2] < 80)
    blue = (frame[..., 2] > 150) & (frame[..., 0] < 80)
    lime = (frame[..., 1] > 200) & (frame[..., 0] < 80) & (frame[..., 2] < 80)
    assert red.sum() > 20 and blue.sum() > 20 and lime.sum() > 20
    assert intersection_v0.parallel_env().render() is None  # no render mode
    env.close()


def test_each_environment_owns_its_figure() -> None:
    envs_ = [intersection_v0.parallel_env(num_agents=1, render_mode="rgb_array") for _ in "ab"]
    assert all(isinstance(e.renderer, FrameRenderer) for e in envs_)
    assert envs_[0].renderer is not envs_[1].renderer
    frames = []
    for seed, e in enumerate(envs_):
        e.reset(seed=seed)
        frames.append(e.render())
    assert envs_[0].renderer._figure is not envs_[1].renderer._figure
    assert not np.array_equal(*frames)  # other seeds, other frames: no shared canvas
    envs_[0].close()
    assert envs_[0].renderer._figure is None and envs_[1].renderer._figure is not None
    np.testing.assert_array_equal(envs_[1].render(), frames[1])
    np.testing.assert_array_equal(envs_[0].render(), frames[0])  # drawn again after close
    copy = pickle.loads(pickle.dumps(envs_[1]))  # e.g. sent to a worker process
    assert copy.renderer._figure is None
    np.testing.assert_array_equal(copy.render(), frames[1])


def test_rgb_array_without_a_renderer_is_a_clear_error() -> None:
    scenario = intersection_v0.parallel_env(num_agents=1).scenario
    config = intersection_v0.IntersectionConfig(num_agents=1)
    with pytest.raises(ValueError, match="needs a renderer"):
        DrivingEnv(scenario, config, render_mode="rgb_array")
    with pytest.raises(ValueError, match="render_mode"):
        intersection_v0.parallel_env(render_mode="human")


def test_scene_access_before_reset_is_a_clear_error() -> None:
    env = intersection_v0.parallel_env(num_agents=1)
    with pytest.raises(RuntimeError, match="reset"):
        env.current_scene()
    with pytest.raises(RuntimeError, match="reset"):
        env.vehicle_states()
