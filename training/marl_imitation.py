"""A start from the scripted driver: fit the policy to its actions and the critic to its returns.

PPO from random weights on the ``crossing`` task settles, in most seeds, on *creeping*: slow
driving that still collides in 17-61 % of episodes (``docs/marl.md``), while the scripted lane
keeper of :mod:`envs.lane_keeping` collides in about 4 %. ``--imitate-frames N`` starts a run
from that driver instead: :func:`collect_demonstrations` drives ``N`` frames with it in the
run's environment, :func:`fit_to_demonstrations` fits the policy's deterministic action to its
actions (mean squared error in units of half the action box, over live agent-steps) and the
critic to the discounted returns the driver earned (:func:`discounted_returns`); PPO goes on
from there. The policy's spread (its ``scale`` output) is left to PPO.

Every tensor has the collector's leading dimensions ``[*]`` (``[T]`` or ``[N, T]``, time last),
then the agents' ``[A]``.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import EnvBase
from torchrl.modules import ProbabilisticActor
from tqdm import tqdm

from envs.lane_keeping import lane_keeping_policy
from hpnet_marl.policy import GROUP, observation_layout
from hpnet_marl.unwrap import pettingzoo_envs

FIT_EPOCHS = 20
"""Passes over the demonstrations when fitting."""
FIT_MINIBATCH = 200
"""Frames per optimiser step when fitting."""


class ScriptedDriver(nn.Module):
    """:func:`envs.lane_keeping.lane_keeping_policy` as a torch module: ``[*, A, O]``
    observations (the environment's, :mod:`envs.sim.observation`) to ``[*, A, 2]`` actions
    (m/s², radians), at the environment's action bounds."""

    def __init__(self, env: EnvBase) -> None:
        super().__init__()
        self.layout = observation_layout(env)
        world = pettingzoo_envs(env)[0].unwrapped.config.world
        self.max_accel, self.max_steer = world.max_accel, world.max_steer

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        flat = observation.reshape(-1, observation.shape[-1]).numpy()
        action = lane_keeping_policy(
            flat, self.layout, max_accel=self.max_accel, max_steer=self.max_steer
        )
        return torch.from_numpy(action).reshape(*observation.shape[:-1], 2)


def collect_demonstrations(env: EnvBase, frames: int, frames_per_batch: int) -> TensorDictBase:
    """``frames`` environment steps of :class:`ScriptedDriver` in ``env``, in the collector's
    layout, batches joined along time: ``[frames]`` or ``[N, frames / N]``."""
    driver = TensorDictModule(
        ScriptedDriver(env), in_keys=[(GROUP, "observation")], out_keys=[(GROUP, "action")]
    )
    collector = Collector(env, driver, frames_per_batch=frames_per_batch, total_frames=frames)
    batches = []
    with tqdm(total=frames, desc="scripted driver") as progress:
        for batch in collector:
            batches.append(batch)
            progress.update(batch.numel())
    collector.shutdown(close_env=False)  # the run's PPO collector steps it next
    return torch.cat(batches, dim=batches[0].ndim - 1)


def discounted_returns(reward: torch.Tensor, done: torch.Tensor, gamma: float) -> torch.Tensor:
    """``G_t = r_t + gamma (1 - done_t) G_{t+1}``, ``G`` after the last step taken as 0.

    Args:
        reward, done: ``[*, T, A, 1]`` (the reward of step ``t`` and whether the agent is done
            after it).
        gamma: discount per step.

    Returns:
        ``[*, T, A, 1]``.
    """
    out = torch.empty_like(reward)
    running = torch.zeros_like(reward.select(-3, 0))
    keep = gamma * (1.0 - done.to(reward.dtype))
    for t in range(reward.shape[-3] - 1, -1, -1):
        running = reward.select(-3, t) + keep.select(-3, t) * running
        out.select(-3, t).copy_(running)
    return out


def fit_to_demonstrations(
    policy: ProbabilisticActor,
    critic: TensorDictSequential,
    demos: TensorDictBase,
    gamma: float,
    lr: float,
    seed: int,
) -> dict[str, float]:
    """Fit ``policy`` (deterministic action) to the demonstrations' actions and ``critic`` to
    their discounted returns, over live agent-steps (:data:`FIT_EPOCHS` passes of
    :data:`FIT_MINIBATCH`-frame minibatches, Adam at ``lr``).

    Returns:
        ``imitation_action_error``: the final pass's mean squared action error (half-box
        units); ``imitation_value_ev``: the critic's explained variance of the returns after
        fitting.
    """
    demos = demos.clone(False)
    demos["imitation_return"] = discounted_returns(
        demos["next", GROUP, "reward"], demos["next", GROUP, "done"], gamma
    )
    flat = demos.reshape(-1)
    low, high = policy.spec[GROUP, "action"].space.low, policy.spec[GROUP, "action"].space.high
    half = (high - low) / 2
    params = list(dict.fromkeys([*policy.parameters(), *critic.parameters()]))
    optimizer = torch.optim.Adam(params, lr)
    generator = torch.Generator().manual_seed(seed)
    errors: list[float] = []
    for _ in tqdm(range(FIT_EPOCHS), desc="fitting to the driver"):
        errors = []
        for index in torch.randperm(flat.shape[0], generator=generator).split(FIT_MINIBATCH):
            batch = flat[index]
            live = batch[GROUP, "mask"]  # [B, A]
            if not live.any():
                continue
            action = policy.get_dist(batch.clone(False)).deterministic_sample  # [B, A, 2]
            action_error = (((action - batch[GROUP, "action"]) / half) ** 2).mean(-1)[live]
            value = critic(batch.clone(False))[GROUP, "state_value"]  # [B, A, 1]
            value_error = nn.functional.smooth_l1_loss(value[live], batch["imitation_return"][live])
            (action_error.mean() + value_error).backward()
            optimizer.step()
            optimizer.zero_grad()
            errors.append(action_error.mean().item())
    with torch.no_grad():
        value = critic(flat.clone(False))[GROUP, "state_value"]
    live = flat[GROUP, "mask"]
    target, value = flat["imitation_return"][live], value[live]
    ev = 1 - float((target - value).var(correction=0) / target.var(correction=0))
    return {"imitation_action_error": float(np.mean(errors)), "imitation_value_ev": ev}
