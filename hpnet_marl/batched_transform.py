"""``BatchedForecastObservation``: forecast observations for ``B`` environments stepped together
in one process, the forecaster called once per step for all of them.

It sits on a ``TransformedEnv`` around a torchrl ``SerialEnv`` whose sub-environments are
``PettingZooWrapper`` s (or ``TransformedEnv`` s around them) of :mod:`envs` environments, as
:func:`hpnet_marl.torchrl_env.make_batched_env` builds::

    env = make_batched_env("intersection_v0", HPNetForecaster.default(), num_envs=8, num_agents=4)

It writes the keys of :class:`hpnet_marl.ForecastObservation`, with the batch dimension in front
(``(g, "forecast")`` ``[B, A, K, M, F, 2]``, ``(g, "forecast_mask")`` ``[B, A, M]``,
``(g, "forecast_probs")`` ``[B, A, K]``), each row ``b`` what a ``ForecastObservation`` on
sub-environment ``b`` alone would write. The forecasts come from one
:class:`~hpnet_marl.streams.StreamGroup` (:func:`~hpnet_marl.streams.make_stream_group`): after
a reset and after every step, one ``StreamGroup.step`` call takes the newest frame of every
sub-environment that was reset or stepped.

Partial resets (a collector resets only the finished sub-environments, through the reset keys'
masks): the streams of exactly those sub-environments are bound (the oracle's ``bind``), reset
and stepped with their first frame; the others are not stepped (no stream sees a frame twice)
and keep their current forecasts. A partial step (the ``"_step"`` mask) steps only the
sub-environments it names, likewise.

The sub-environments are reached through :func:`hpnet_marl.unwrap.sub_envs` (so a
``ParallelEnv``, whose sub-environments live in other processes, is refused).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.envs import EnvBase, SerialEnv

from hpnet_marl.observation import ForecastFeatures
from hpnet_marl.provider import GroupForecastProvider
from hpnet_marl.streams import make_stream_group
from hpnet_marl.transform import ForecastTransform
from hpnet_marl.unwrap import pettingzoo_env, pettingzoo_wrapper, sub_envs

STEP_KEY = "_step"
"""The partial-step mask of torchrl's batched envs (``[B]`` bool)."""


class BatchedForecastObservation(ForecastTransform):
    """Writes every sub-environment's neighbour forecasts (module docstring) after reset and
    every step, one ``StreamGroup.step`` for all the sub-environments reset or stepped.

    Args:
        forecaster: an :mod:`hpnet_marl.forecaster` forecaster (anything
            :func:`~hpnet_marl.streams.make_stream_group` takes).
        num_envs: ``B``, the sub-environments of the ``SerialEnv`` below.
        num_neighbors: ``M``.
        group: the agent group of the sub-environments' ``PettingZooWrapper`` to extend.
        streaming: see :class:`hpnet_marl.ForecastObservation`.
        out_keys: the three keys to write (forecast, mask, probabilities); default
            :func:`hpnet_marl.transform.default_out_keys` of ``group``.

    Examples:
        >>> from hpnet_marl import ConstantVelocityForecaster
        >>> from hpnet_marl.torchrl_env import make_batched_env
        >>> env = make_batched_env(
        ...     "intersection_v0", ConstantVelocityForecaster(), num_envs=2, num_agents=2
        ... )
        >>> env.reset()["agents", "forecast"].shape
        torch.Size([2, 2, 6, 4, 30, 2])
    """

    def __init__(
        self,
        forecaster: Any,
        num_envs: int,
        num_neighbors: int = 4,
        group: str = "agents",
        streaming: bool = True,
        out_keys: Sequence[NestedKey] | None = None,
    ) -> None:
        super().__init__(group, out_keys)
        self.provider = GroupForecastProvider(
            make_stream_group(forecaster, num_envs, streaming), num_neighbors
        )
        self._current: list[ForecastFeatures | None] = [None] * num_envs

    @property
    def num_envs(self) -> int:
        return len(self.provider)

    def _batched_env(self) -> SerialEnv:
        parent = self.parent
        base: EnvBase | None = None if parent is None else parent.base_env
        if not isinstance(base, SerialEnv):
            raise TypeError(
                "BatchedForecastObservation must be applied to a TransformedEnv around a "
                f"SerialEnv (got base env {type(base).__name__}); for one env use "
                "ForecastObservation"
            )
        if base.batch_size != torch.Size([self.num_envs]):
            raise ValueError(
                f"BatchedForecastObservation of num_envs={self.num_envs} on a SerialEnv of batch "
                f"size {tuple(base.batch_size)}"
            )
        return base

    def _sub_envs(self) -> tuple[list[EnvBase], list[str]]:
        """The sub-environments and the group's agent names (the same in every one)."""
        subs = sub_envs(self._batched_env())
        group_map = pettingzoo_wrapper(subs[0]).group_map
        if self.group not in group_map:
            raise KeyError(
                f"BatchedForecastObservation: group {self.group!r} is not one of the env's groups "
                f"{list(group_map)}"
            )
        return subs, group_map[self.group]

    def _which(self, tensordict: TensorDictBase, keys: Sequence[NestedKey]) -> list[int]:
        """The sub-environments the masks under ``keys`` select (any entry of a row true), or
        all of them when none of the keys is there."""
        masks = [m for m in (tensordict.get(key, None) for key in keys) if m is not None]
        if not masks:
            return list(range(self.num_envs))
        selected = torch.zeros(self.num_envs, dtype=torch.bool)
        for mask in masks:
            selected |= mask.reshape(self.num_envs, -1).any(-1).cpu()
        return selected.nonzero().flatten().tolist()

    def _write(self, out: TensorDictBase, indices: list[int], *, reset: bool) -> TensorDictBase:
        subs, agents = self._sub_envs()
        if indices:
            envs = [pettingzoo_env(subs[i]) for i in indices]
            features = self.provider.observe(envs, indices, agents, reset=reset)
            for index, feature in zip(indices, features, strict=True):
                self._current[index] = feature
        current = self._current
        missing = [i for i, feature in enumerate(current) if feature is None]
        if missing:
            raise RuntimeError(
                f"BatchedForecastObservation: sub-envs {missing} were stepped before their reset"
            )
        forecast_key, mask_key, probs_key = self.out_keys
        device = out.device
        for key, field in ((forecast_key, "forecast"), (mask_key, "mask"), (probs_key, "probs")):
            stacked = np.stack([getattr(feature, field) for feature in current])
            out.set(key, torch.as_tensor(stacked, device=device))
        return out

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        indices = self._which(tensordict, self._batched_env().reset_keys)
        return self._write(tensordict_reset, indices, reset=True)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(next_tensordict, self._which(tensordict, [STEP_KEY]), reset=False)
