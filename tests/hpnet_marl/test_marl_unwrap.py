"""pettingzoo_env, sub_envs: the PettingZoo envs in torchrl envs, pinned to torchrl's behaviour."""

from __future__ import annotations

import pytest
from torchrl.envs import ParallelEnv, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import MarlGroupMapType

from hpnet_marl import pettingzoo_env
from hpnet_marl.fast_wrapper import FastPettingZooWrapper
from hpnet_marl.forecaster import ConstantVelocityForecaster
from hpnet_marl.torchrl_env import make_env
from hpnet_marl.transform import ForecastObservation
from hpnet_marl.unwrap import pettingzoo_envs, sub_envs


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


def test_sub_envs_are_a_serial_envs_own_envs_in_batch_order(straight_env_factory) -> None:
    """torchrl keeps a SerialEnv's sub-envs in ``_envs`` once started (no public accessor in
    0.15): this fails if a release moves them or makes copies."""
    made = []

    def factory(max_steps: int) -> PettingZooWrapper:
        made.append(straight_env_factory(max_steps))
        return FastPettingZooWrapper(env=made[-1], group_map=MarlGroupMapType.ALL_IN_ONE_GROUP)

    batched = SerialEnv(2, [lambda: factory(5), lambda: factory(7)])
    subs = sub_envs(TransformedEnv(batched))  # starts the SerialEnv
    assert [pettingzoo_env(sub).max_steps for sub in subs] == [5, 7]
    assert pettingzoo_envs(batched) == [pettingzoo_env(sub) for sub in subs]
    assert all(any(env is raw for raw in made) for env in pettingzoo_envs(batched))
    batched.reset()
    assert [pettingzoo_env(sub).agents for sub in subs] == [made[-2].agents, made[-1].agents]


def test_pettingzoo_envs_of_a_single_env_is_its_one_env(straight_env_factory) -> None:
    raw = straight_env_factory()
    base = FastPettingZooWrapper(env=raw, group_map=MarlGroupMapType.ALL_IN_ONE_GROUP)
    assert pettingzoo_envs(TransformedEnv(base)) == [raw]


def test_sub_envs_refuses_envs_whose_sub_envs_it_cannot_reach(straight_env_factory) -> None:
    base = PettingZooWrapper(
        env=straight_env_factory(), group_map=MarlGroupMapType.ALL_IN_ONE_GROUP
    )
    with pytest.raises(TypeError, match=r"expected a SerialEnv.*got PettingZooWrapper"):
        sub_envs(base)
    in_processes = ParallelEnv(2, lambda: TransformedEnv(base))
    with pytest.raises(TypeError, match=r"got ParallelEnv \(its sub-envs live in worker processes"):
        sub_envs(in_processes)
