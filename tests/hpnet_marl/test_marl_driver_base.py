"""--base-driver: the policy starts as the scripted lane keeper and its file says so."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from envs.lane_keeping import lane_keeping_policy
from hpnet_marl.driver_base import SATURATION, ScriptedDriverLocation
from hpnet_marl.policy import observation_layout
from tests.hpnet_marl.tiny_runs import tiny_marl_args
from training import marl

GROUP = marl.GROUP


def _lane_keeper(env, observation: torch.Tensor) -> np.ndarray:
    high = env.full_action_spec_unbatched[GROUP, "action"].space.high.reshape(-1, 2)[0]
    flat = observation.reshape(-1, observation.shape[-1]).numpy()
    out = lane_keeping_policy(
        flat, observation_layout(env), max_accel=float(high[0]), max_steer=float(high[1])
    )
    return out.reshape(*observation.shape[:-1], 2)


def test_the_location_is_the_lane_keepers_action_before_tanh() -> None:
    env = marl.build_env(marl.Args(forecasts="off", num_agents=3, max_cycles=12))
    space = env.full_action_spec_unbatched[GROUP, "action"].space
    module = ScriptedDriverLocation(observation_layout(env), space.low, space.high)
    td = env.rollout(5, break_when_any_done=False)
    observation = td[GROUP, "observation"]  # [5, A, O]
    expected = _lane_keeper(env, observation)
    half = space.high.reshape(-1, 2)[0].numpy()
    unit = np.clip(expected / half, -SATURATION, SATURATION)
    location = module(observation)
    assert location.shape == (5, 3, 2)
    np.testing.assert_allclose(torch.tanh(location).numpy(), unit, atol=1e-5)
    assert (unit[..., 0] != 0).any()  # the test sees real accelerations, not only zeros
    env.close()


@pytest.mark.parametrize("policy", ["mlp", "set"])
def test_an_untrained_base_driver_policy_drives_as_the_lane_keeper(policy: str) -> None:
    args = marl.Args(forecasts="cv", policy=policy, num_agents=2, max_cycles=12, base_driver=True)
    torch.manual_seed(0)
    env = marl.build_env(args)
    actor, _ = marl.build_networks(env, args)
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        action = actor(td.clone())[GROUP, "action"].numpy()
    half = env.full_action_spec_unbatched[GROUP, "action"].space.high.reshape(-1, 2)[0].numpy()
    bound = SATURATION * half
    expected = np.clip(_lane_keeper(env, td[GROUP, "observation"]), -bound, bound)
    np.testing.assert_allclose(action, expected, atol=0.01 * half.max())
    # the correction is what trains: the policy's parameters get gradients through it
    out = actor(td.clone())
    out[GROUP, "loc"].sum().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.parameters())
    env.close()


def test_a_base_driver_policy_file_keeps_its_base(tmp_path: Path, capsys) -> None:
    flags = ["--forecasts", "off", "--policy", "set", "--base-driver", "true", *tiny_marl_args()]
    assert marl.main([*flags, "--output", str(tmp_path)]) == 0
    saved = tmp_path / "marl_off_seed0.pt"
    actor, env, args = marl.load_policy(saved)
    assert args.base_driver
    assert (GROUP, "driver_loc") in actor(env.reset()).keys(include_nested=True)
    env.close()
    without = ["--forecasts", "off", "--policy", "set", *tiny_marl_args()]
    assert marl.main([*without, "--init-from", str(saved), "--output", str(tmp_path / "b")]) == 2
    assert "base driver True, driver forecasts False), this run's is set of 32" in (
        capsys.readouterr().err
    )
