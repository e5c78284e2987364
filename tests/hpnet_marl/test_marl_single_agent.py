"""Forecasts in the single-agent Gymnasium envs, through the same ForecastWrapper as the
multi-agent ones."""

from __future__ import annotations

import warnings
from functools import partial

import gymnasium
import numpy as np
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the ids)
from envs import intersection_v0
from hpnet_marl.forecaster import ConstantVelocityForecaster
from hpnet_marl.wrapper import ForecastWrapper


def test_forecast_wrapper_gives_the_single_agent_env_its_dict_observation() -> None:
    forecasts = partial(ForecastWrapper, forecaster=ConstantVelocityForecaster(), num_neighbors=3)
    env = gymnasium.make("hpnet_marl/Intersection-v0", parallel_wrapper=forecasts, max_cycles=20)
    multi = forecasts(intersection_v0.parallel_env(num_agents=1, max_cycles=20))
    assert env.observation_space == multi.observation_space("agent_0")
    assert set(env.observation_space.spaces) == {
        "observation",
        "forecast",
        "forecast_mask",
        "forecast_probs",
    }
    obs, _ = env.reset(seed=2)
    expected, _ = multi.reset(seed=2)
    for _ in range(5):
        for key, value in expected["agent_0"].items():
            np.testing.assert_array_equal(obs[key], value)
        assert env.observation_space.contains(obs)
        obs, *_ = env.step(np.array([1.0, 0.0], np.float32))
        expected, *_ = multi.step({"agent_0": np.array([1.0, 0.0], np.float32)})
    assert obs["forecast_mask"].sum() > 0  # there is traffic to forecast
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    known = ("symmetric and normalized space", "is -infinity", "is infinity")  # space limits
    assert [str(w.message) for w in record if not any(k in str(w.message) for k in known)] == []
