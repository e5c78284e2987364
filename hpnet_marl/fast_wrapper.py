"""``FastPettingZooWrapper``: torchrl's ``PettingZooWrapper`` with a cheaper step.

Same specs, same outputs (a test compares seeded episodes key by key with torchrl's wrapper, so
a torchrl release that changes its step fails there); it only removes per-step Python overhead
that, for an 8-agent ``intersection_v0`` step, cost more than the simulation itself (figures in
``docs/marl.md``):

- ``PettingZooWrapper._step`` reads ``self.agents`` six to seven times a step. The wrapper does
  not define it, so each read goes through ``_EnvWrapper.__getattr__``, which lists every
  attribute of the module (``Module.__dir__``) before it falls back to the wrapped env, about
  0.35 ms a read. Here ``agents`` is a property.
- For a parallel env with array observations and actions, masked agents, no action masks and no
  state, the step output is filled one group at a time (one stacked copy per field) instead of
  one agent and field at a time through spec slices and ``torch.tensor`` calls, and the
  observation and info dicts are not deep-copied (torchrl copies them to strip action masks).
  Any other env takes torchrl's own step.

The step overrides ``EnvBase._step``, the method torchrl asks an environment to implement, and
reads only the wrapper's constructor arguments (``group_map``, ``use_mask``, ``return_state``,
``done_on_any``), its public specs and the PettingZoo env
(:func:`hpnet_marl.unwrap.pettingzoo_env`).
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from pettingzoo import ParallelEnv
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs.libs.pettingzoo import PettingZooWrapper

from hpnet_marl.unwrap import pettingzoo_env

DONE_NAMES = ("done", "terminated", "truncated")


class FastPettingZooWrapper(PettingZooWrapper):
    """A drop-in ``PettingZooWrapper`` (same arguments) with the faster step of the module
    docstring."""

    @property
    def agents(self) -> list[str]:
        """The wrapped PettingZoo env's live agents."""
        return pettingzoo_env(self).agents

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.takes_group_step:
            return super()._step(tensordict)
        env = pettingzoo_env(self)
        actions = {}
        for group, names in self.group_map.items():
            group_actions = self.full_action_spec[group, "action"].to_numpy(
                tensordict.get((group, "action"))
            )  # [A, ...], row a for agent names[a]
            actions.update(zip(names, group_actions, strict=True))
        observations, rewards, terminations, truncations, infos = env.step(actions)
        out = self.step_template.clone()
        acting = set(env.agents)
        for group, names in self.group_map.items():
            fields = out.get(group)
            fields.get("mask").copy_(torch.tensor([name in acting for name in names]))
            stepped = [i for i, name in enumerate(names) if name in observations]
            if stepped:
                agents = [names[i] for i in stepped]
                index = torch.tensor(stepped)
                fields.get("observation")[index] = torch.as_tensor(
                    np.stack([observations[a] for a in agents])
                )
                reward = fields.get("reward")
                reward[index] = torch.tensor([rewards[a] for a in agents], dtype=reward.dtype)[
                    :, None
                ]
                terminated = torch.tensor([bool(terminations[a]) for a in agents])[:, None]
                truncated = torch.tensor([bool(truncations[a]) for a in agents])[:, None]
                fields.get("terminated")[index] = terminated
                fields.get("truncated")[index] = truncated
                fields.get("done")[index] = terminated | truncated
                info = fields.get("info", None)
                if info is not None:
                    for key in info.keys():  # noqa: SIM118 (a TensorDict)
                        value = info.get(key)
                        value[index] = torch.tensor(
                            [infos[a][key] for a in agents], dtype=value.dtype
                        )
            for i, name in enumerate(names):
                if name in observations:
                    continue
                if name in acting:
                    raise ValueError(
                        f"Dead agent {name} not found in step observation but still available "
                        f"in {env.agents}"
                    )
                # gone before this step: done, as torchrl's wrapper marks it
                terminated_i = terminations.get(name, True)
                truncated_i = truncations.get(name, True)
                fields.get("terminated")[i] = terminated_i
                fields.get("truncated")[i] = truncated_i
                fields.get("done")[i] = terminated_i or truncated_i
        for name in DONE_NAMES:  # the episode's flags from the groups' (torchrl's rule)
            flags = [out.get((group, name)) for group in self.group_map]
            out.set(name, torch.tensor([episode_flag(flags, self.done_on_any)], device=self.device))
        return out

    @functools.cached_property
    def step_template(self) -> TensorDictBase:
        """The step output before it is filled in: every observation, reward and done entry of
        the specs at zero (what torchrl's step starts from). Made once, cloned every step."""
        out = self.full_observation_spec.zero()
        out.update(self.full_reward_spec.zero())
        out.update(self.full_done_spec.zero())
        return out

    @functools.cached_property
    def takes_group_step(self) -> bool:
        """Whether this env is the kind the group-at-a-time step handles (module docstring):
        parallel, masked, without action masks or state, array observations and actions per
        group. Fixed when the specs are made, so worked out once (about 8 us a call)."""
        if not isinstance(pettingzoo_env(self), ParallelEnv):
            return False
        if not self.use_mask or self.return_state:
            return False
        observation_spec, action_spec = self.full_observation_spec, self.full_action_spec
        return all(
            "action_mask" not in observation_spec[group]
            and isinstance(self.step_template.get((group, "observation")), torch.Tensor)
            and not isinstance(action_spec[group, "action"], Composite)
            for group in self.group_map
        )


def episode_flag(flags: list[torch.Tensor], use_any: bool | None) -> bool:
    """An episode-level done flag from the groups' per-agent ones (``[A, 1]`` bool each): any
    agent's when ``use_any`` (torchrl's ``done_on_any``), else every agent's."""
    if use_any:
        return any(bool(f.any()) for f in flags)
    return all(bool(f.all()) for f in flags)
