"""The recipe of docs/envs.md "Using the environments from other libraries": Stable-Baselines3
PPO through SuperSuit on every multi-agent environment, and on the single-agent Gymnasium ids.

Needs the ``compat`` extra (``pip install -e ".[compat]"``); skips without it, and the
``interaction_v0`` cases skip without real data (``$HPNET_INTERACTION_ROOT``).
"""

from __future__ import annotations

import importlib

import gymnasium
import numpy as np
import pytest

import envs  # noqa: F401  (registers the Gymnasium ids)

ss = pytest.importorskip("supersuit", reason="the compat extra (supersuit) is not installed")
sb3 = pytest.importorskip(
    "stable_baselines3", reason="the compat extra (stable-baselines3) is not installed"
)
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

PROCEDURAL = ["intersection_v0", "roundabout_v0", "merge_v0"]
NUM_AGENTS, COPIES, MAX_CYCLES = 4, 2, 40


class CountEpisodes(BaseCallback):
    """Counts the steps at which every agent of a copy was done (an episode of that copy)."""

    def __init__(self) -> None:
        super().__init__()
        self.episodes = 0

    def _on_step(self) -> bool:
        dones = np.asarray(self.locals["dones"], dtype=bool).reshape(COPIES, NUM_AGENTS)
        assert (dones.all(1) | ~dones.any(1)).all(), "agents of one copy ended apart"
        self.episodes += int(dones.all(1).sum())
        return True


def recipe_env(name: str, **config):
    """The recipe's vector env: black_death_v3, pettingzoo_env_to_vec_env_v1 and two copies."""
    env = importlib.import_module(f"envs.{name}").parallel_env(
        num_agents=NUM_AGENTS, max_cycles=MAX_CYCLES, **config
    )
    env = ss.black_death_v3(env)
    env = ss.pettingzoo_env_to_vec_env_v1(env)
    return ss.concat_vec_envs_v1(env, COPIES, num_cpus=0, base_class="stable_baselines3")


def train_on_recipe(name: str, **config) -> None:
    vec_env = recipe_env(name, **config)
    assert vec_env.num_envs == NUM_AGENTS * COPIES
    # no seed=: SuperSuit 3.11's SB3VecEnvWrapper has no seed(); the episodes are random
    model = sb3.PPO("MlpPolicy", vec_env, n_steps=128, batch_size=256, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    counter = CountEpisodes()
    model.learn(2048, callback=counter)
    assert model.num_timesteps >= 2048
    # 256 steps per copy, episodes of at most 40 steps (+1 padded step): every copy ended some
    assert counter.episodes >= COPIES * 256 // (MAX_CYCLES + 1)
    changed = [not p.equal(q) for p, q in zip(model.policy.parameters(), before, strict=True)]
    assert any(changed), "PPO did not update the policy"
    vec_env.close()


@pytest.mark.parametrize("name", PROCEDURAL)
def test_sb3_ppo_through_supersuit(name) -> None:
    train_on_recipe(name)


@pytest.mark.real_data
def test_sb3_ppo_through_supersuit_on_interaction(interaction_root) -> None:
    train_on_recipe("interaction_v0", root=str(interaction_root))


SINGLE_IDS = ["hpnet_marl/Intersection-v0", "hpnet_marl/Roundabout-v0", "hpnet_marl/Merge-v0"]


def train_single(env_id: str, **config) -> None:
    from stable_baselines3.common.env_checker import check_env

    env = gymnasium.make(env_id, max_cycles=MAX_CYCLES, **config)
    with pytest.warns(UserWarning, match="symmetric and normalized"):  # physical units
        check_env(env.unwrapped)
    model = sb3.PPO("MlpPolicy", env, n_steps=256, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(512)
    assert model.num_timesteps >= 512
    env.close()


@pytest.mark.parametrize("env_id", SINGLE_IDS)
def test_sb3_ppo_on_the_single_agent_id(env_id) -> None:
    train_single(env_id)


@pytest.mark.real_data
def test_sb3_ppo_on_the_single_agent_interaction_id(interaction_root) -> None:
    train_single("hpnet_marl/Interaction-v0", root=str(interaction_root))
