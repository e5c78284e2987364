"""A step once every agent has ended: empty dicts and one warning, as PettingZoo's own parallel
envs answer it; stepping before any reset and unknown agent names stay errors."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from envs import intersection_v0
from envs.sim.ended import STEP_AFTER_END_WARNING


def ended_env():
    """A two-agent intersection_v0 whose episode is over (truncated after 3 steps)."""
    env = intersection_v0.parallel_env(num_agents=2, max_cycles=3)
    env.reset(seed=0)
    while env.agents:
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
    return env


def test_step_after_end_returns_empty_dicts_and_warns_once() -> None:
    env = ended_env()
    positions = env.world.position.copy()
    steps, frames = env.num_steps, env.history.count
    with pytest.warns(UserWarning, match="no live agents") as record:
        assert env.step({}) == ({}, {}, {}, {}, {})
    assert [str(w.message) for w in record] == [STEP_AFTER_END_WARNING]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a second warning would raise here
        assert env.step({"agent_0": np.zeros(2)}) == ({}, {}, {}, {}, {})  # ended: ignored
    np.testing.assert_array_equal(env.world.position, positions)  # nothing moved
    assert env.num_steps == steps
    assert env.history.count == frames  # no frame recorded
    assert env.agents == []


def test_reset_after_steps_past_the_end_gives_the_seeded_episode() -> None:
    env = ended_env()
    with pytest.warns(UserWarning):
        env.step({})
    obs, _ = env.reset(seed=4)
    fresh, _ = intersection_v0.parallel_env(num_agents=2, max_cycles=3).reset(seed=4)
    assert obs.keys() == fresh.keys()
    for agent in obs:
        np.testing.assert_array_equal(obs[agent], fresh[agent])


def test_step_before_reset_is_a_clear_error() -> None:
    env = intersection_v0.parallel_env(num_agents=2)
    with pytest.raises(RuntimeError, match=r"before reset\(\)"):
        env.step({})


def test_actions_for_unknown_agents_after_the_end_are_an_error() -> None:
    env = ended_env()
    with pytest.raises(ValueError, match=r"unknown agent.*'car_7'"):
        env.step({"car_7": np.zeros(2)})
