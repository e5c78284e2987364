"""Batched environments (make_batched_env, BatchedForecastObservation): every sub-env's
observations are those of a separate env with the same seed and actions, across partial resets,
with one stream-group step per env step."""

from __future__ import annotations

import doctest
import functools
from collections.abc import Sequence

import pytest
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from envs.scene import Scene
from hpnet_marl import batched_transform
from hpnet_marl.batched_transform import BatchedForecastObservation
from hpnet_marl.forecaster import ConstantVelocityForecaster, HPNetForecaster
from hpnet_marl.oracle import OracleForecaster
from hpnet_marl.streams import JointForecast, LoopedStreamGroup
from hpnet_marl.torchrl_env import make_batched_env, make_env, wrapped_env
from hpnet_marl.unwrap import pettingzoo_env

KEYS = [("agents", k) for k in ("observation", "forecast", "forecast_mask", "forecast_probs")]
ENV = "intersection_v0"


class CountingGroup(LoopedStreamGroup):
    """A looped group recording the indices of every ``step`` call and every reset."""

    def __init__(self, streams: Sequence) -> None:
        super().__init__(streams)
        self.calls: list[list[int]] = []
        self.resets: list[int] = []

    def reset(self, index: int) -> None:
        self.resets.append(index)
        super().reset(index)

    def step(self, scenes: Sequence[Scene], indices: Sequence[int]) -> list[JointForecast]:
        self.calls.append(list(indices))
        return super().step(scenes, indices)


class CountingForecaster(ConstantVelocityForecaster):
    """Constant velocity, whose stream group counts (``stream_group``, as a batching forecaster
    offers)."""

    def stream_group(self, count: int, streaming: bool = True) -> CountingGroup:
        self.group = CountingGroup([self.stream(streaming) for _ in range(count)])
        return self.group


def _batched(forecaster, max_cycles: Sequence[int]) -> TransformedEnv:
    """Sub-env ``b`` an episode of ``max_cycles[b]`` steps (so they finish at different times)."""
    factories = [
        functools.partial(wrapped_env, ENV, num_agents=2, max_cycles=cycles)
        for cycles in max_cycles
    ]
    serial = SerialEnv(len(factories), factories)
    return TransformedEnv(serial, BatchedForecastObservation(forecaster, len(factories)))


def _singles(forecaster, max_cycles: Sequence[int]) -> list[EnvBase]:
    return [make_env(ENV, forecaster, num_agents=2, max_cycles=cycles) for cycles in max_cycles]


def _seed(envs: Sequence[EnvBase], seed: int) -> None:
    """Seed separate envs as a SerialEnv seeds its sub-envs (each the seed the last returned)."""
    for env in envs:
        seed = env.set_seed(seed)


def _assert_rows_equal(
    batched: TensorDictBase, singles: Sequence[TensorDictBase], atol: float = 0.0
) -> None:
    for b, single in enumerate(singles):
        for key in KEYS:
            torch.testing.assert_close(batched[key][b], single[key], rtol=0, atol=atol)


def _run_side_by_side(
    forecaster_batched, forecaster_single, max_cycles, steps: int, atol: float = 0.0
) -> list:
    """Steps a batched env and separate envs with the same seeded random actions, comparing
    every observation (to ``atol`` metres / probability); returns the steps at which each
    sub-env was reset."""
    batched = _batched(forecaster_batched, max_cycles)
    singles = _singles(forecaster_single, max_cycles)
    batched.set_seed(3)
    _seed(singles, 3)
    td = batched.reset()
    tds = [env.reset() for env in singles]
    _assert_rows_equal(td, tds, atol)
    generator = torch.Generator().manual_seed(0)
    resets = []
    for t in range(steps):
        action = torch.rand(len(singles), 2, 2, generator=generator) * 2 - 1
        td["agents", "action"] = action
        for b, single_td in enumerate(tds):
            single_td["agents", "action"] = action[b].clone()
        out, td = batched.step_and_maybe_reset(td)
        stepped = [
            env.step_and_maybe_reset(single_td) for env, single_td in zip(singles, tds, strict=True)
        ]
        _assert_rows_equal(out["next"], [s[0]["next"] for s in stepped], atol)
        tds = [s[1] for s in stepped]
        _assert_rows_equal(td, tds, atol)  # after the partial reset of the finished sub-envs
        resets += [(t, b) for b in range(len(singles)) if bool(out["next", "done"][b])]
    return resets


def test_cv_sub_envs_equal_separate_envs_across_a_partial_reset() -> None:
    resets = _run_side_by_side(
        ConstantVelocityForecaster(), ConstantVelocityForecaster(), [5, 8], steps=12
    )
    assert (4, 0) in resets and (7, 1) in resets  # sub-env 0 reset while 1 drove on
    assert (4, 1) not in resets


def test_oracle_sub_envs_equal_separate_envs_across_a_partial_reset() -> None:
    resets = _run_side_by_side(OracleForecaster(), OracleForecaster(), [4, 6], steps=7)
    assert (3, 0) in resets and (3, 1) not in resets


def test_hpnet_sub_envs_equal_separate_envs_across_a_partial_reset() -> None:
    """HPNet's stream group (batched or looped) against separate streams: equal to float
    rounding (a batched forward sums in another order)."""
    forecaster = HPNetForecaster.default("intersection_v0")
    resets = _run_side_by_side(forecaster, forecaster, [4, 6], steps=7, atol=1e-4)
    assert (3, 0) in resets and (3, 1) not in resets


def test_the_group_is_stepped_once_per_env_step_with_exactly_the_sub_envs_concerned() -> None:
    forecaster = CountingForecaster()
    env = _batched(forecaster, [3, 5, 5])
    group = forecaster.group
    env.set_seed(0)
    env.rollout(7, break_when_any_done=False)
    # reset: all; sub-env 0 ends after steps 3 and 6, sub-envs 1 and 2 after step 5: each
    # time a partial reset of exactly those, then the next step of all three
    everyone = [0, 1, 2]
    assert group.calls == [
        *[everyone] * 4,  # reset, steps 1-3
        [0],
        *[everyone] * 2,  # steps 4, 5
        [1, 2],
        everyone,  # step 6
        [0],
        everyone,  # step 7
    ]
    assert group.resets == [0, 1, 2, 0, 1, 2, 0]


def test_a_partial_step_steps_only_the_streams_of_the_sub_envs_it_names() -> None:
    forecaster = CountingForecaster()
    env = _batched(forecaster, [9, 9])
    td = env.reset()
    before = td["agents", "forecast"].clone()
    td = env.rand_action(td)
    td["_step"] = torch.tensor([False, True])
    out = env.step(td)["next"]
    assert forecaster.group.calls == [[0, 1], [1]]
    torch.testing.assert_close(out["agents", "forecast"][0], before[0], rtol=0, atol=0)


def test_specs_pass_check_env_specs_with_the_batch_dim_in_front() -> None:
    env = make_batched_env(ENV, ConstantVelocityForecaster(), num_envs=2, num_agents=2)
    spec = env.observation_spec["agents"]
    assert spec["forecast"].shape == (2, 2, 6, 4, 30, 2)
    assert spec["forecast_mask"].shape == (2, 2, 4)
    assert spec["forecast_probs"].shape == (2, 2, 6)
    check_env_specs(env, seed=0)
    check_env_specs(make_batched_env(ENV, None, num_envs=2, num_agents=2), seed=0)


def test_make_env_num_envs_builds_the_batched_env_and_one_keeps_the_single_env() -> None:
    batched = make_env(ENV, ConstantVelocityForecaster(), num_envs=3, num_agents=2)
    assert batched.batch_size == torch.Size([3])
    assert isinstance(batched.transform, BatchedForecastObservation)
    single = make_env(ENV, ConstantVelocityForecaster(), num_envs=1, num_agents=2)
    assert single.batch_size == torch.Size([])
    pettingzoo_env(single)  # a single env, as before
    with pytest.raises(ValueError, match="num_envs must be >= 1, got 0"):
        make_env(ENV, None, num_envs=0, num_agents=2)


def test_the_transform_refuses_what_it_cannot_serve() -> None:
    on_single = TransformedEnv(
        wrapped_env(ENV, num_agents=2), BatchedForecastObservation(ConstantVelocityForecaster(), 2)
    )
    with pytest.raises(TypeError, match=r"around a SerialEnv.*FastPettingZooWrapper"):
        on_single.reset()
    wrong_size = TransformedEnv(
        SerialEnv(3, functools.partial(wrapped_env, ENV, num_agents=2)),
        BatchedForecastObservation(ConstantVelocityForecaster(), 2),
    )
    with pytest.raises(ValueError, match=r"num_envs=2 on a SerialEnv of batch size \(3,\)"):
        wrong_size.reset()
    in_processes = TransformedEnv(
        ParallelEnv(2, functools.partial(wrapped_env, ENV, num_agents=2)),
        BatchedForecastObservation(ConstantVelocityForecaster(), 2),
    )
    with pytest.raises(TypeError, match=r"around a SerialEnv.*ParallelEnv"):
        in_processes.transform._batched_env()


def test_the_docstring_example_runs() -> None:
    results = doctest.testmod(batched_transform)
    assert results.attempted > 0 and results.failed == 0
