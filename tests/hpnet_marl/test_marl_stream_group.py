"""Stream groups: several environments' streams stepped together (hpnet_marl.streams)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from envs import intersection_v0, roundabout_v0
from hpnet_marl.forecaster import ConstantVelocityForecaster, HPNetForecaster, WindowStream
from hpnet_marl.oracle import OracleForecaster
from hpnet_marl.streams import (
    ConstantVelocityStream,
    HPNetStream,
    HPNetStreamGroup,
    LoopedStreamGroup,
    StreamGroup,
    make_stream_group,
)
from prediction.synthetic import random_scene


def test_a_looped_group_steps_each_environment_as_its_own_stream() -> None:
    rng = np.random.default_rng(0)
    scenes = [random_scene(rng, num_agents=3 + i, num_frames=2) for i in range(3)]
    group = make_stream_group(ConstantVelocityForecaster(), 3)
    assert isinstance(group, StreamGroup) and len(group) == 3
    out = group.step([scenes[2], scenes[0]], [2, 0])
    for forecast, scene in zip(out, [scenes[2], scenes[0]], strict=True):
        alone = ConstantVelocityStream().step(scene)
        assert forecast.track_ids == alone.track_ids
        np.testing.assert_array_equal(forecast.trajectory, alone.trajectory)


def test_a_looped_group_binds_only_streams_that_read_the_simulator() -> None:
    bound = []

    class Reading(ConstantVelocityStream):
        def bind(self, env: object) -> None:
            bound.append(env)

    group = LoopedStreamGroup([ConstantVelocityStream(), Reading()])
    group.bind(0, "env 0")
    group.bind(1, "env 1")
    assert bound == ["env 1"]
    oracle = make_stream_group(OracleForecaster(), 2)
    assert all(hasattr(stream, "bind") for stream in oracle.streams)


def test_bad_groups_are_refused_with_what_was_expected() -> None:
    with pytest.raises(ValueError, match="count must be >= 1"):
        make_stream_group(ConstantVelocityForecaster(), 0)
    with pytest.raises(ValueError, match="at least one stream"):
        LoopedStreamGroup([])
    with pytest.raises(ValueError, match="disagree"):
        LoopedStreamGroup([ConstantVelocityStream(horizon=30), ConstantVelocityStream(horizon=20)])
    group = make_stream_group(ConstantVelocityForecaster(), 2)
    with pytest.raises(ValueError, match="2 scenes for 1 indices"):
        group.step([random_scene(np.random.default_rng(1), 2, 2)] * 2, [0])


@pytest.fixture(scope="module")
def shipped() -> HPNetForecaster:
    """The shipped checkpoint (the procedural one)."""
    return HPNetForecaster.default()


def _random_actions(env, rng: np.random.Generator) -> dict:
    return {
        agent: rng.uniform(env.action_space(agent).low, env.action_space(agent).high).astype(
            np.float32
        )
        for agent in env.agents
    }


def test_an_hpnet_group_forecasts_as_each_environment_s_own_stream(
    shipped: HPNetForecaster,
) -> None:
    """Three environments on two maps, stepped with random actions; environment 1 restarts an
    episode midway and environment 2 joins late: the group's one call per frame gives every
    environment its own stream's forecast."""
    envs = [
        intersection_v0.parallel_env(num_agents=4),
        intersection_v0.parallel_env(num_agents=4),
        roundabout_v0.parallel_env(num_agents=4),
    ]
    group = make_stream_group(shipped, len(envs))
    assert isinstance(group, HPNetStreamGroup) and isinstance(group, StreamGroup)
    assert len(group) == 3 and (group.num_modes, group.horizon) == (6, 30)
    alone = [shipped.stream(streaming=True) for _ in envs]
    rng = np.random.default_rng(0)
    for index, env in enumerate(envs):
        env.reset(seed=index)
    agents, worst, worst_probs = [], 0.0, 0.0
    for frame in range(12):
        if frame == 6:
            envs[1].reset(seed=7)
            group.reset(1)
            alone[1].reset()
        indices = [i for i in range(3) if frame >= 4 or i != 2]
        scenes = [envs[i].unwrapped.current_scene(num_frames=1) for i in indices]
        together = group.step(scenes, indices)
        for i, scene, forecast in zip(indices, scenes, together, strict=True):
            expected = alone[i].step(scene)
            assert forecast.track_ids == expected.track_ids
            assert forecast.trajectory.shape == expected.trajectory.shape
            np.testing.assert_array_equal(forecast.valid, expected.valid)
            worst = max(worst, float(np.abs(forecast.trajectory - expected.trajectory).max()))
            worst_probs = max(worst_probs, float(np.abs(forecast.probs - expected.probs).max()))
            agents.append(len(forecast.track_ids))
        for i in indices:
            envs[i].step(_random_actions(envs[i], rng))
    assert worst <= 1e-4 and worst_probs <= 1e-5  # metres (map frame, float32); probabilities
    assert min(agents) >= 4 and len(set(agents)) > 1
    for stream, single in zip(group.streams, alone, strict=True):
        assert stream.cache_len() == single.cache_len()
        assert stream.cache_shapes() == single.cache_shapes()


def test_an_hpnet_group_gives_an_empty_scene_the_empty_forecast(
    shipped: HPNetForecaster,
) -> None:
    env = intersection_v0.parallel_env(num_agents=4)
    env.reset(seed=0)
    scene = env.unwrapped.current_scene(num_frames=1)
    nobody = dataclasses.replace(
        scene, agents=dataclasses.replace(scene.agents, valid=np.zeros_like(scene.agents.valid))
    )
    group = shipped.stream_group(2)
    full, empty = group.step([scene, nobody], [0, 1])
    expected = HPNetStream.empty_forecast(group.streams[1])
    assert empty.track_ids == () and empty.trajectory.shape == (6, 0, 30, 2)
    np.testing.assert_array_equal(empty.probs, expected.probs)
    assert len(full.track_ids) > 0
    assert group.streams[0].cache_len() == 1 and group.streams[1].cache_len() == 0
    (only_empty,) = group.step([nobody], [1])
    assert only_empty.track_ids == ()


def test_an_hpnet_group_without_streaming_loops_window_streams(shipped: HPNetForecaster) -> None:
    group = make_stream_group(shipped, 2, streaming=False)
    assert isinstance(group, LoopedStreamGroup) and group.num_frames == 10
    assert all(isinstance(stream, WindowStream) for stream in group.streams)


def test_bad_hpnet_group_calls_are_refused(shipped: HPNetForecaster) -> None:
    with pytest.raises(ValueError, match="count must be >= 1"):
        shipped.stream_group(0)
    with pytest.raises(ValueError, match="count must be >= 1"):
        shipped.stream_group(0, streaming=False)
    group = shipped.stream_group(2)
    scene = random_scene(np.random.default_rng(1), 2, 2)
    with pytest.raises(ValueError, match=r"index 2 is not in 0 \.\. 1"):
        group.step([scene], [2])
    with pytest.raises(ValueError, match="index -1"):
        group.reset(-1)
    with pytest.raises(ValueError, match="distinct"):
        group.step([scene, scene], [0, 0])
    with pytest.raises(ValueError, match="1 scenes for 2 indices"):
        group.step([scene], [0, 1])


def test_a_looped_group_refuses_indices_out_of_range_and_repeated() -> None:
    scene = random_scene(np.random.default_rng(2), 2, 2)
    group = make_stream_group(ConstantVelocityForecaster(), 2)
    for bad in (-1, 2):  # -1 would otherwise step the last environment's stream
        with pytest.raises(ValueError, match=f"index {bad} is not in 0 .. 1"):
            group.step([scene], [bad])
        with pytest.raises(ValueError, match=f"index {bad} is not in 0 .. 1"):
            group.reset(bad)
        with pytest.raises(ValueError, match=f"index {bad} is not in 0 .. 1"):
            group.bind(bad, None)
    with pytest.raises(ValueError, match="indices must be distinct"):
        group.step([scene, scene], [1, 1])
