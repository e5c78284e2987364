"""Forecast observations on the real simulator environments (envs.intersection_v0)."""

from __future__ import annotations

import dataclasses
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import torch
from pettingzoo.test import parallel_api_test
from torchrl.envs import ParallelEnv, TransformedEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import MarlGroupMapType, check_env_specs

from envs import intersection_v0, registry
from hpnet_marl.fast_wrapper import FastPettingZooWrapper
from hpnet_marl.forecaster import ConstantVelocityForecaster, HPNetForecaster
from hpnet_marl.streams import HPNetStream
from hpnet_marl.torchrl_env import ENVIRONMENTS, make_env
from hpnet_marl.transform import ForecastObservation
from hpnet_marl.unwrap import pettingzoo_env
from hpnet_marl.wrapper import ForecastWrapper
from prediction import HPNet, HPNetConfig

TINY = HPNetConfig(hidden_dim=16, num_heads=2, num_tfa_layers=1, ff_multiplier=1, dropout=0.0)


@pytest.fixture(scope="module")
def tiny_forecaster() -> HPNetForecaster:
    torch.manual_seed(0)
    return HPNetForecaster(HPNet(TINY))


def _zero_actions(env) -> dict[str, np.ndarray]:
    return {a: np.zeros(2, np.float32) for a in env.agents}


def test_cv_transform_specs_and_rollout_on_intersection() -> None:
    env = make_env("intersection_v0", ConstantVelocityForecaster(), num_neighbors=3, num_agents=4)
    check_env_specs(env, seed=0)
    data = env.rollout(8, break_when_any_done=False)
    assert data["next", "agents", "forecast"].shape == (8, 4, 6, 3, 30, 2)
    assert data["next", "agents", "forecast_probs"].shape == (8, 4, 6)
    # Every live agent sees 3 neighbours (the intersection holds more than 4 vehicles).
    live = data["next", "agents", "mask"]
    assert data["next", "agents", "forecast_mask"][live].all()


def test_hpnet_streaming_transform_specs(tiny_forecaster: HPNetForecaster) -> None:
    env = make_env("intersection_v0", tiny_forecaster, num_neighbors=2, num_agents=3)
    check_env_specs(env, seed=1)
    probs = env.rollout(3, break_when_any_done=False)["next", "agents", "forecast_probs"]
    torch.testing.assert_close(probs.sum(-1), torch.ones(3, 3))
    assert (probs[..., :-1] >= probs[..., 1:]).all()  # most probable first


@pytest.mark.parametrize("forecaster", [None, ConstantVelocityForecaster()], ids=["off", "cv"])
def test_fast_wrapper_steps_as_torchrl_wrapper_does(forecaster) -> None:
    """make_env's FastPettingZooWrapper changes nothing but the speed: the same seeded episode,
    key by key, as torchrl's PettingZooWrapper, also after agents drop out."""
    config = {"num_agents": 4, "max_cycles": 60}
    fast = make_env("intersection_v0", forecaster, **config)
    plain = PettingZooWrapper(
        env=intersection_v0.parallel_env(**config),
        group_map=MarlGroupMapType.ALL_IN_ONE_GROUP,
        use_mask=True,
        done_on_any=False,
    )
    if forecaster is not None:
        plain = TransformedEnv(plain, ForecastObservation(forecaster, num_neighbors=4))
    assert fast.base_env.takes_group_step
    runs = []
    for env in (fast, plain):
        env.set_seed(3)
        torch.manual_seed(3)
        runs.append(env.rollout(60, break_when_any_done=False))
    assert fast.base_env.agents == pettingzoo_env(fast).agents
    masks = runs[0]["next", "agents", "mask"]
    assert not masks[-1].all() and masks[0].all()  # some agents were done, masked out
    assert runs[0]["next", "agents", "info", "offroad"].any()  # infos are filled in
    assert set(runs[0].keys(True, True)) == set(runs[1].keys(True, True))
    for key in runs[1].keys(include_nested=True, leaves_only=True):
        assert torch.equal(runs[0][key], runs[1][key]), key


def test_fast_wrapper_ends_on_any_done_as_torchrl_wrapper_does() -> None:
    """With ``done_on_any=True`` the episode ends with the first agent done, in both wrappers
    alike (the seeded episodes equal key by key, resets included)."""
    config = {"num_agents": 4, "max_cycles": 60}
    fast, plain = (
        wrapper(
            env=intersection_v0.parallel_env(**config),
            group_map=MarlGroupMapType.ALL_IN_ONE_GROUP,
            use_mask=True,
            done_on_any=True,
        )
        for wrapper in (FastPettingZooWrapper, PettingZooWrapper)
    )
    assert fast.takes_group_step
    runs = []
    for env in (fast, plain):
        env.set_seed(3)
        torch.manual_seed(3)
        runs.append(env.rollout(60, break_when_any_done=False))
    assert runs[0]["next", "done"].any()  # some episode ended
    first_done = runs[0]["next", "agents", "done"].any(-2).squeeze(-1)
    assert torch.equal(runs[0]["next", "done"].squeeze(-1), first_done)
    for key in runs[1].keys(include_nested=True, leaves_only=True):
        assert torch.equal(runs[0][key], runs[1][key]), key


def test_fast_wrapper_takes_torchrl_step_for_dict_observations() -> None:
    """Observations that are dicts (here ForecastWrapper's) are not the kind its group step
    handles: it steps as torchrl's wrapper, and check_env_specs passes."""

    def base():
        return ForecastWrapper(
            intersection_v0.parallel_env(num_agents=3, max_cycles=30), ConstantVelocityForecaster()
        )

    fast = FastPettingZooWrapper(
        env=base(), group_map=MarlGroupMapType.ALL_IN_ONE_GROUP, use_mask=True, done_on_any=False
    )
    assert not fast.takes_group_step
    check_env_specs(fast, seed=0)


@pytest.mark.slow
def test_two_worker_parallel_env_specs() -> None:
    factory = partial(make_env, "intersection_v0", ConstantVelocityForecaster(), num_agents=3)
    env = ParallelEnv(2, factory)
    try:
        check_env_specs(env, seed=0)
        data = env.rollout(4, break_when_any_done=False)
        assert data["next", "agents", "forecast"].shape == (2, 4, 3, 6, 4, 30, 2)
        # one stream per worker: different seeds give different scenes and forecasts
        assert not torch.equal(data["agents", "forecast"][0, 0], data["agents", "forecast"][1, 0])
    finally:
        env.close()


def test_forecast_wrapper_parallel_api_on_intersection() -> None:
    env = ForecastWrapper(
        intersection_v0.parallel_env(num_agents=3, max_cycles=30), ConstantVelocityForecaster()
    )
    parallel_api_test(env, num_cycles=40)


@pytest.mark.parametrize("lanes", ["default", "bounds+hops"])
def test_streaming_equals_recomputing_the_window(
    tiny_forecaster: HPNetForecaster, lanes: str
) -> None:
    """Fed one frame per step from the episode's start, the stream's forecast at frame 9 is what
    the model's batched forward computes from those 10 frames (the model is causal and the
    stream caches exactly); also with the lane bounds and 3-hop lane relations (issue 11)."""
    if lanes != "default":
        torch.manual_seed(0)
        config = dataclasses.replace(TINY, lane_boundaries=True, lane_hops=3)
        tiny_forecaster = HPNetForecaster(HPNet(config))
        assert ("lane", "left_bound") in tiny_forecaster.in_keys
    env = intersection_v0.parallel_env(num_agents=4)
    env.reset(seed=2)
    stream = tiny_forecaster.stream(streaming=True)
    window = tiny_forecaster.stream(streaming=False)
    assert window.num_frames == 10
    stream.reset()
    for _ in range(9):
        stream.step(env.unwrapped.current_scene(num_frames=1))
        env.step(_zero_actions(env))
    streamed = stream.step(env.unwrapped.current_scene(num_frames=1))
    full = window.step(env.unwrapped.current_scene(num_frames=10))
    index = {t: i for i, t in enumerate(full.track_ids)}
    assert len(streamed.track_ids) >= 8
    want = full.trajectory[:, [index[t] for t in streamed.track_ids]]
    np.testing.assert_allclose(streamed.trajectory, want, atol=1e-3)
    np.testing.assert_allclose(streamed.probs, full.probs, atol=1e-5)


def _check_cache_bounded(forecaster: HPNetForecaster, steps: int, max_cycles: int) -> None:
    env = intersection_v0.parallel_env(num_agents=4, max_cycles=max_cycles)
    stream = forecaster.stream(streaming=True)
    assert isinstance(stream, HPNetStream)
    resets = 0
    for step in range(steps):
        if step == 0 or not env.agents:
            env.reset(seed=step)
            stream.reset()
            resets += 1
            assert stream.cache_shapes() == {} and stream.cache_len() == 0  # cleared
        stream.step(env.unwrapped.current_scene(num_frames=1))
        shapes = stream.cache_shapes()
        assert shapes and all(s[0] == stream.window + 1 for s in shapes.values())
        slots = {s[1] for s in shapes.values()}
        assert len(slots) == 1 and slots.pop() <= 128, "track slots must stay bounded"
        assert stream.cache_len() <= stream.window
        env.step(_zero_actions(env))
    assert resets >= steps // max_cycles


def test_cache_cleared_on_reset_and_bounded(tiny_forecaster: HPNetForecaster) -> None:
    _check_cache_bounded(tiny_forecaster, steps=90, max_cycles=30)


@pytest.mark.slow
def test_cache_bounded_over_2000_steps(tiny_forecaster: HPNetForecaster) -> None:
    _check_cache_bounded(tiny_forecaster, steps=2000, max_cycles=300)


def test_make_env_offers_every_registered_environment() -> None:
    """The names come from ``envs.registry``; ``interaction_v0`` runs on the synthetic fixture
    recording of tests/envs/fixtures (no real data needed)."""
    assert tuple(registry.ENVIRONMENTS) == ENVIRONMENTS
    fixture = Path(__file__).parents[1] / "envs" / "fixtures" / "interaction"
    env = make_env(
        "interaction_v0", root=str(fixture), scenario="SYN_Straight", num_agents=2, min_frames=20
    )
    check_env_specs(env, seed=0)
    with pytest.raises(ValueError, match="unknown environment 'highway_v0'"):
        make_env("highway_v0")


def test_make_env_on_real_maps_with_the_real_data_checkpoint(interaction_root) -> None:
    """``make_env`` offers ``interaction_v0``; with the default forecaster for that environment
    (the shipped real-data checkpoint) the specs hold and a rollout has forecasts."""
    forecaster = HPNetForecaster.default("interaction_v0")
    env = make_env(
        "interaction_v0", forecaster, num_neighbors=3, num_agents=3, root=str(interaction_root)
    )
    check_env_specs(env)
    rollout = env.rollout(8, break_when_any_done=False)
    forecast = rollout["agents", "forecast"]
    assert forecast.shape[:4] == (8, 3, forecaster.model.config.num_modes, 3)
    assert torch.isfinite(forecast).all() and forecast.abs().max() > 0
    env.close()
