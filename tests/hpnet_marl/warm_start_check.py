"""The check both warm-start tests share: a policy and critic warm-started from a run without
forecasts begin as that run's (the same action distributions and values)."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict.nn import TensorDictSequential
from torchrl.envs import TransformedEnv
from torchrl.modules import ProbabilisticActor

from training import marl

GROUP = "agents"


def warm_started_like_its_source(
    saved: Path, args: marl.Args
) -> tuple[ProbabilisticActor, TensorDictSequential, TransformedEnv]:
    """Build the networks of ``args``, warm-start them from the policy file ``saved``, and assert
    that on a reset observation their ``loc`` and ``scale`` and the critic's values equal the
    saved run's (to 1e-6). Returns the policy, the critic and the environment (open)."""
    old_policy, old_env, old_args = marl.load_policy(saved)
    _, old_critic = marl.build_networks(old_env, old_args)
    old_critic.load_state_dict(torch.load(saved, weights_only=True)["critic"])
    env = marl.build_env(args)
    policy, critic = marl.build_networks(env, args)
    marl.warm_start(policy, critic, saved, args)
    td = env.reset()
    new, old = policy.module[0](td.clone()), old_policy.module[0](td.clone())
    for key in ("loc", "scale"):
        torch.testing.assert_close(new[GROUP, key], old[GROUP, key], atol=1e-6, rtol=0)
    torch.testing.assert_close(
        critic(td.clone())[GROUP, "state_value"],
        old_critic(td.clone())[GROUP, "state_value"],
        atol=1e-6,
        rtol=0,
    )
    old_env.close()
    return policy, critic, env
