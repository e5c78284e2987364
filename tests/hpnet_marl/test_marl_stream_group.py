"""Stream groups: several environments' streams stepped together (hpnet_marl.streams)."""

from __future__ import annotations

import numpy as np
import pytest

from hpnet_marl.forecaster import ConstantVelocityForecaster
from hpnet_marl.oracle import OracleForecaster
from hpnet_marl.streams import (
    ConstantVelocityStream,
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
