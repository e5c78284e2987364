"""pettingzoo_env: the PettingZoo env inside a torchrl env, pinned to torchrl's behaviour."""

from __future__ import annotations

import pytest
from torchrl.envs import SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import MarlGroupMapType

from hpnet_marl import pettingzoo_env
from hpnet_marl.fast_wrapper import FastPettingZooWrapper
from hpnet_marl.forecaster import ConstantVelocityForecaster
from hpnet_marl.torchrl_env import make_env
from hpnet_marl.transform import ForecastObservation


@pytest.mark.parametrize("wrapper", [PettingZooWrapper, FastPettingZooWrapper])
def test_it_is_the_env_given_to_the_wrapper(straight_env_factory, wrapper) -> None:
    """torchrl keeps the PettingZoo env it wraps (``_env``, no public accessor in 0.15): this
    fails if a torchrl release moves it."""
    raw = straight_env_factory()
    base = wrapper(env=raw, group_map=MarlGroupMapType.ALL_IN_ONE_GROUP, use_mask=True)
    assert pettingzoo_env(base) is raw
    transformed = TransformedEnv(base, ForecastObservation(ConstantVelocityForecaster()))
    assert pettingzoo_env(transformed) is raw
    assert pettingzoo_env(TransformedEnv(transformed, StepCounter())) is raw


def test_it_reaches_make_envs_environment_through_its_wrappers() -> None:
    env = make_env("intersection_v0", ConstantVelocityForecaster(), num_agents=2)
    inner = pettingzoo_env(env)
    assert inner.unwrapped.config.num_agents == 2
    env.reset(seed=0)
    assert env.base_env.agents == inner.agents == ["agent_0", "agent_1"]


def test_a_batched_env_is_refused_clearly(straight_env_factory) -> None:
    batched = SerialEnv(
        2,
        lambda: PettingZooWrapper(
            env=straight_env_factory(), group_map=MarlGroupMapType.ALL_IN_ONE_GROUP
        ),
    )
    with pytest.raises(TypeError, match=r"expected a PettingZooWrapper.*got SerialEnv"):
        pettingzoo_env(batched)
    with pytest.raises(TypeError, match=r"got TransformedEnv around SerialEnv"):
        pettingzoo_env(TransformedEnv(batched))
