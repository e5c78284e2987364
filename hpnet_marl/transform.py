"""``ForecastObservation``: a torchrl transform that adds joint forecasts to every agent's
observation.

Use it directly on a :class:`torchrl.envs.PettingZooWrapper` around an :mod:`envs` environment::

    env = TransformedEnv(
        PettingZooWrapper(env=envs.intersection_v0.parallel_env(), group_map=ALL_IN_ONE_GROUP),
        ForecastObservation(HPNetForecaster.default(), num_neighbors=4),
    )

How it reaches the simulator: ``self.parent.base_env`` is the ``PettingZooWrapper``;
:func:`hpnet_marl.unwrap.pettingzoo_env` gives the PettingZoo environment in it, whose
``unwrapped`` offers ``current_scene`` and ``agent_track_id`` (:mod:`hpnet_marl.provider`). So the
transform must sit on the wrapper itself, not on a batched env: for batched environments put it
inside each worker's env factory,
``ParallelEnv(2, lambda: TransformedEnv(PettingZooWrapper(...), ForecastObservation(...)))``;
every worker then holds its own stream (one cache per sub-environment). For environments side by
side in one process with one forecaster call a step for all of them, see
:class:`hpnet_marl.batched_transform.BatchedForecastObservation`.

Keys written after reset and every step, for group ``g`` of ``A`` agents (``M`` neighbours,
``K`` modes, ``F`` frames); these are the defaults, ``out_keys=`` names others (in this order):

=============================== =================== =========================================
key                             shape               meaning
=============================== =================== =========================================
``(g, "forecast")``             ``[A, K, M, F, 2]`` float32 metres, agent's own frame (x ahead,
                                                    y left): the ``M`` nearest other vehicles'
                                                    joint futures, modes most probable first
``(g, "forecast_mask")``        ``[A, M]`` bool     neighbour slot ``m`` is a real vehicle
``(g, "forecast_probs")``       ``[A, K]`` float32  scene mode probabilities, descending
=============================== =================== =========================================
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, Transform
from torchrl.envs.libs.pettingzoo import PettingZooWrapper

from hpnet_marl.provider import ForecastProvider
from hpnet_marl.unwrap import pettingzoo_env

FORECAST_KEY = "forecast"
MASK_KEY = "forecast_mask"
PROBS_KEY = "forecast_probs"


def default_out_keys(group: str) -> list[tuple[str, str]]:
    """The keys :class:`ForecastObservation` writes by default: forecast, mask and probabilities
    inside the group (module docstring)."""
    return [(group, FORECAST_KEY), (group, MASK_KEY), (group, PROBS_KEY)]


def checked_out_keys(
    owner: type, group: str, out_keys: Sequence[NestedKey] | None
) -> list[NestedKey]:
    """The three keys a forecast transform writes: ``out_keys``, or :func:`default_out_keys` of
    ``group`` when None.

    Raises:
        ValueError: not three keys (the message names ``owner``, the transform's class).
    """
    out_keys = default_out_keys(group) if out_keys is None else list(out_keys)
    if len(out_keys) != 3:
        raise ValueError(
            f"{owner.__name__} out_keys: expected three keys (forecast, mask, probs), "
            f"got {out_keys}"
        )
    return out_keys


def add_forecast_specs(
    observation_spec: Composite,
    group: str,
    out_keys: Sequence[NestedKey],
    num_modes: int,
    num_neighbors: int,
    horizon: int,
) -> Composite:
    """``observation_spec`` with the forecast keys added, each with the group's leading
    dimensions (``[A]``, or ``[B, A]`` for batched environments): forecast
    ``[..., K, M, F, 2]`` float32, mask ``[..., M]`` bool, probabilities ``[..., K]`` in [0, 1].
    """
    group_spec = observation_spec[group]
    lead = tuple(group_spec.shape)
    device = group_spec.device
    forecast_key, mask_key, probs_key = out_keys
    observation_spec[forecast_key] = Unbounded(
        shape=(*lead, num_modes, num_neighbors, horizon, 2), dtype=torch.float32, device=device
    )
    observation_spec[mask_key] = Categorical(
        n=2, shape=(*lead, num_neighbors), dtype=torch.bool, device=device
    )
    observation_spec[probs_key] = Bounded(
        low=0.0, high=1.0, shape=(*lead, num_modes), dtype=torch.float32, device=device
    )
    return observation_spec


class ForecastTransform(Transform):
    """What the forecast transforms share: the agent group they extend, their three checked out
    keys, and the observation spec those keys add (:func:`add_forecast_specs`). A subclass sets
    ``self.provider`` (a forecast provider with ``num_modes``, ``num_neighbors`` and
    ``horizon``) after this ``__init__``.

    Args:
        group: the agent group to extend.
        out_keys: the three keys to write; default :func:`default_out_keys` of ``group``.
    """

    def __init__(self, group: str, out_keys: Sequence[NestedKey] | None) -> None:
        super().__init__(in_keys=[], out_keys=checked_out_keys(type(self), group, out_keys))
        self.group = group

    @property
    def num_neighbors(self) -> int:
        return self.provider.num_neighbors

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        provider = self.provider
        return add_forecast_specs(
            observation_spec,
            self.group,
            self.out_keys,
            provider.num_modes,
            self.num_neighbors,
            provider.horizon,
        )


class ForecastObservation(ForecastTransform):
    """Writes each controlled agent's neighbour forecasts (module docstring) after reset and
    every step, one frame of forecaster work per step, the stream's cache cleared on reset.

    Args:
        forecaster: an :mod:`hpnet_marl.forecaster` forecaster (anything with
            ``stream(streaming) -> ForecastStream``).
        num_neighbors: ``M``.
        group: the agent group of the ``PettingZooWrapper`` to extend (``"agents"`` for
            ``MarlGroupMapType.ALL_IN_ONE_GROUP``).
        streaming: feed the forecaster one frame per step, reusing its cache (True), or
            recompute its whole window at every step (False).
        out_keys: the three keys to write, forecast ``[A, K, M, F, 2]``, mask ``[A, M]`` and
            probabilities ``[A, K]``, in that order; default :func:`default_out_keys` of
            ``group``. A key outside the group gets the group's leading ``A`` dimension too.
    """

    def __init__(
        self,
        forecaster: Any,
        num_neighbors: int = 4,
        group: str = "agents",
        streaming: bool = True,
        out_keys: Sequence[NestedKey] | None = None,
    ) -> None:
        super().__init__(group, out_keys)
        self.provider = ForecastProvider(forecaster.stream(streaming), num_neighbors)

    def _wrapper(self) -> PettingZooWrapper:
        parent = self.parent
        base: EnvBase | None = None if parent is None else parent.base_env
        if not isinstance(base, PettingZooWrapper):
            raise TypeError(
                "ForecastObservation must be applied to a TransformedEnv around a "
                f"PettingZooWrapper (got base env {type(base).__name__}); for batched envs put it "
                "inside each worker: ParallelEnv(n, lambda: TransformedEnv(PettingZooWrapper(...),"
                " ForecastObservation(...)))"
            )
        if self.group not in base.group_map:
            raise KeyError(
                f"ForecastObservation: group {self.group!r} is not one of the env's groups "
                f"{list(base.group_map)}"
            )
        return base

    def _write(self, out: TensorDictBase, *, reset: bool) -> TensorDictBase:
        wrapper = self._wrapper()
        features = self.provider.observe(
            pettingzoo_env(wrapper), wrapper.group_map[self.group], reset=reset
        )
        forecast_key, mask_key, probs_key = self.out_keys
        device = out.device
        out.set(forecast_key, torch.as_tensor(features.forecast, device=device))
        out.set(mask_key, torch.as_tensor(features.mask, device=device))
        out.set(probs_key, torch.as_tensor(features.probs, device=device))
        return out

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._write(tensordict_reset, reset=True)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(next_tensordict, reset=False)
