"""``FastPettingZooWrapper``: torchrl's ``PettingZooWrapper`` with a cheaper step.

Same specs, same outputs (a test compares seeded episodes key by key); it only removes
per-step Python overhead that, for an 8-agent ``intersection_v0`` step, cost more than the
simulation itself (figures in ``docs/marl.md``):

- ``PettingZooWrapper._step`` reads ``self.agents`` six to seven times a step. The wrapper does
  not define it, so each read goes through ``_EnvWrapper.__getattr__``, which lists every
  attribute of the module (``Module.__dir__``) before it falls back to the wrapped env, about
  0.35 ms a read. Here ``agents`` is a property.
- For a parallel env with array observations, masked agents, no action masks and no state, the
  step output is filled one group at a time (one stacked copy per field) instead of one agent
  and field at a time through spec slices and ``torch.tensor`` calls, and the observation and
  info dicts are not deep-copied (torchrl copies them to strip action masks). Any other env
  takes torchrl's own step.
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs.libs.pettingzoo import PettingZooWrapper


class FastPettingZooWrapper(PettingZooWrapper):
    """A drop-in ``PettingZooWrapper`` (same arguments) with the faster step of the module
    docstring."""

    @property
    def agents(self) -> list[str]:
        """The wrapped PettingZoo env's live agents, ``self._env.agents``."""
        return self._env.agents

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.takes_group_step:
            return super()._step(tensordict)
        observations, rewards, terminations, truncations, infos = self._step_parallel(tensordict)
        out = self.cached_step_output_zero.clone()
        acting = set(self._env.agents)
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
                        f"in {self._env.agents}"
                    )
                # gone before this step: done, as torchrl's wrapper marks it
                terminated_i = terminations.get(name, True)
                truncated_i = truncations.get(name, True)
                fields.get("terminated")[i] = terminated_i
                fields.get("truncated")[i] = truncated_i
                fields.get("done")[i] = terminated_i or truncated_i
        done, terminated, truncated = self._aggregate_done(out, use_any=self.done_on_any)
        out.set("done", done)
        out.set("terminated", terminated)
        out.set("truncated", truncated)
        return out

    @functools.cached_property
    def takes_group_step(self) -> bool:
        """Whether this env is the kind the group-at-a-time step handles (module docstring):
        parallel, masked, without action masks or state, array observations per group. Fixed
        when the specs are made, so worked out once (about 8 us a call)."""
        if not (self.parallel and self.use_mask) or self.return_state:
            return False
        if any(self.has_action_mask.values()):
            return False
        zero = self.cached_step_output_zero
        return all(
            isinstance(zero.get((group, "observation")), torch.Tensor) for group in self.group_map
        )
