"""ForecastWrapper: a PettingZoo parallel env with forecasts in the observations."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from hpnet_marl.forecaster import ConstantVelocityForecaster
from hpnet_marl.wrapper import ForecastWrapper


def test_parallel_api_test_passes(straight_env_factory) -> None:
    env = ForecastWrapper(straight_env_factory(15), ConstantVelocityForecaster(), num_neighbors=3)
    parallel_api_test(env, num_cycles=40)


def test_observations_match_the_space_and_the_geometry(straight_env_factory) -> None:
    env = ForecastWrapper(straight_env_factory(), ConstantVelocityForecaster(), num_neighbors=1)
    obs, _ = env.reset(seed=3)
    space = env.observation_space("agent_0")
    assert space["forecast"].shape == (6, 1, 30, 2)
    for agent, value in obs.items():
        assert env.observation_space(agent).contains(value)
    # agent_0 (0, 0) heading +x; its nearest vehicle is agent_1 at (0, 3.5), 5 m/s along +x.
    mode0 = obs["agent_0"]["forecast"][0, 0]
    np.testing.assert_allclose(mode0[:, 0], 0.5 * np.arange(1, 31), rtol=1e-6)
    np.testing.assert_allclose(mode0[:, 1], 3.5, rtol=1e-6)
    np.testing.assert_array_equal(obs["agent_0"]["observation"], [0.0, 0.0, 5.0, 0.0])
    obs, *_ = env.step({a: np.array([1.0], np.float32) for a in env.agents})
    # both sped up by 0.1 m/s and moved 0.51 m: agent_1 still 3.5 m to the left, at 5.1 m/s.
    np.testing.assert_allclose(
        obs["agent_0"]["forecast"][0, 0, :, 0], 0.51 * np.arange(1, 31), rtol=1e-5
    )


def test_an_env_without_the_scene_api_is_refused() -> None:
    from pettingzoo import ParallelEnv

    class NoScene(ParallelEnv):
        possible_agents = ("a",)

    with pytest.raises(TypeError, match="NoScene has no current_scene, agent_track_id"):
        ForecastWrapper(NoScene(), ConstantVelocityForecaster())


def test_a_step_after_the_end_passes_through_without_a_forecast() -> None:
    from envs import intersection_v0

    env = ForecastWrapper(
        intersection_v0.parallel_env(num_agents=1, max_cycles=2),
        ConstantVelocityForecaster(),
        num_neighbors=2,
    )
    env.reset(seed=0)
    while env.agents:
        env.step({a: np.zeros(2, np.float32) for a in env.agents})

    def no_forecast(*args, **kwargs):
        raise AssertionError("the forecast stream was fed a step in which nothing moved")

    env.provider.observe = no_forecast
    with pytest.warns(UserWarning, match="no live agents"):
        assert env.step({}) == ({}, {}, {}, {}, {})
