"""Single-agent Gymnasium versions: the registered ids pass Gymnasium's checker, observe what
one agent of the multi-agent env observes, and refuse bad keywords as ``parallel_env`` does."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers the ids)
from envs import intersection_v0, merge_v0, roundabout_v0
from envs.registration import GYM_IDS
from envs.single_agent import SingleAgentEnv, make_single_agent_env

PROCEDURAL = {
    "hpnet_marl/Intersection-v0": intersection_v0,
    "hpnet_marl/Roundabout-v0": roundabout_v0,
    "hpnet_marl/Merge-v0": merge_v0,
}

# What check_env says of the spaces the multi-agent envs have (physical action units, an
# unbounded observation); any other warning fails the check.
SPACE_WARNINGS = (
    "symmetric and normalized space",
    "minimum value is -infinity",
    "maximum value is infinity",
)


def checked(env: gymnasium.Env) -> list[str]:
    """Runs ``check_env`` on ``env.unwrapped``; the warnings beyond :data:`SPACE_WARNINGS`."""
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    return [
        str(w.message)
        for w in record
        if not any(known in str(w.message) for known in SPACE_WARNINGS)
    ]


def test_every_environment_has_an_id() -> None:
    assert set(GYM_IDS) == {*PROCEDURAL, "hpnet_marl/Interaction-v0"}
    assert all(env_id in gymnasium.registry for env_id in GYM_IDS)


@pytest.mark.parametrize("env_id", sorted(PROCEDURAL))
def test_check_env_passes(env_id) -> None:
    env = gymnasium.make(env_id)
    assert isinstance(env.unwrapped, SingleAgentEnv)
    assert checked(env) == []
    env.close()


@pytest.mark.real_data
def test_check_env_passes_on_interaction(interaction_root) -> None:
    for background in ("log", "idm"):
        env = gymnasium.make(
            "hpnet_marl/Interaction-v0",
            root=str(interaction_root),
            background=background,
            max_cycles=40,
        )
        assert checked(env) == []
        assert env.unwrapped.par_env.unwrapped.config.background == background


@pytest.mark.parametrize("env_id", sorted(PROCEDURAL))
def test_same_observations_and_rewards_as_one_agent_of_the_parallel_env(env_id) -> None:
    single = gymnasium.make(env_id, max_cycles=30)
    par = PROCEDURAL[env_id].parallel_env(num_agents=1, max_cycles=30)
    assert single.observation_space == par.observation_space("agent_0")
    assert single.action_space == par.action_space("agent_0")
    obs, info = single.reset(seed=7)
    pobs, pinfo = par.reset(seed=7)
    np.testing.assert_array_equal(obs, pobs["agent_0"])
    assert info == pinfo["agent_0"]
    rng = np.random.default_rng(0)
    done = False
    while not done:
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        obs, reward, terminated, truncated, info = single.step(action)
        pobs, prew, pterm, ptrunc, pinfo = par.step({"agent_0": action})
        np.testing.assert_array_equal(obs, pobs["agent_0"])
        assert (reward, terminated, truncated, info) == (
            prew["agent_0"],
            pterm["agent_0"],
            ptrunc["agent_0"],
            pinfo["agent_0"],
        )
        assert isinstance(reward, float) and type(terminated) is bool
        done = terminated or truncated
    assert not par.agents


def test_unknown_keywords_get_the_error_of_parallel_env() -> None:
    with pytest.raises(ValueError, match="unknown config field") as expected:
        intersection_v0.parallel_env(num_agent=1)
    with pytest.raises(ValueError, match="unknown config field") as got:
        gymnasium.make("hpnet_marl/Intersection-v0", num_agent=1)
    assert str(got.value) == str(expected.value)


def test_more_than_one_agent_is_refused() -> None:
    with pytest.raises(ValueError, match="controls one vehicle, got num_agents=3"):
        gymnasium.make("hpnet_marl/Merge-v0", num_agents=3)
    with pytest.raises(ValueError, match="controls one vehicle, got num_agents=8"):
        make_single_agent_env("merge_v0", config=merge_v0.MergeConfig())
    with pytest.raises(ValueError, match="exactly one possible agent"):
        SingleAgentEnv(merge_v0.parallel_env(num_agents=2))
    with pytest.raises(ValueError, match="unknown environment 'highway_v0'"):
        make_single_agent_env("highway_v0")


def test_stepping_outside_an_episode_is_a_clear_error() -> None:
    env = make_single_agent_env("intersection_v0", max_cycles=2)
    with pytest.raises(RuntimeError, match="has not started: call reset"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    *_, truncated, _ = env.step(np.zeros(2, np.float32))
    assert truncated
    with pytest.raises(RuntimeError, match="is over: call reset"):
        env.step(np.zeros(2, np.float32))


def test_render_gives_the_parallel_env_frame() -> None:
    env = gymnasium.make("hpnet_marl/Roundabout-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (600, 600, 3) and frame.dtype == np.uint8
    env.close()


def test_a_fresh_interpreter_makes_an_id_by_module_prefix_without_torch() -> None:
    code = (
        "import sys, gymnasium; env = gymnasium.make('envs:hpnet_marl/Merge-v0'); "
        "env.reset(seed=0); env.step(env.action_space.sample()); "
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
