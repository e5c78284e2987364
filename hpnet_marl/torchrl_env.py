"""One call from an :mod:`envs` environment name to a torchrl env with forecast observations.

``make_env("intersection_v0", ConstantVelocityForecaster(), num_agents=8)`` builds
``TransformedEnv(FastPettingZooWrapper(parallel_env(**config), ALL_IN_ONE_GROUP,
use_mask=True, done_on_any=False), ForecastObservation(...))``: all agents in one group
``"agents"``, an agent that terminates is masked out (``("agents", "mask")``) while the others
drive on, and the episode ends when every agent is done. A module-level function, so
``functools.partial(make_env, ...)`` is a picklable factory for ``ParallelEnv`` workers.

``make_batched_env("intersection_v0", forecaster, num_envs=8, num_agents=4)`` (or
``make_env(..., num_envs=8)``) steps 8 such environments in one process (torchrl's
``SerialEnv``, batch size ``[8]``; ``set_seed(seed)`` seeds the first with ``seed`` and each
next one with the seed the one before returned, torchrl's chain) with a
:class:`~hpnet_marl.batched_transform.BatchedForecastObservation` on top: one forecaster call per
step for all 8.
"""

from __future__ import annotations

import functools
from typing import Any

from torchrl.envs import SerialEnv, TransformedEnv
from torchrl.envs.utils import MarlGroupMapType

from envs import registry
from envs.registry import make_parallel_env
from hpnet_marl.batched_transform import BatchedForecastObservation
from hpnet_marl.fast_wrapper import FastPettingZooWrapper
from hpnet_marl.transform import ForecastObservation

ENVIRONMENTS: tuple[str, ...] = tuple(registry.ENVIRONMENTS)
"""The environment names :func:`make_env` takes: those of :data:`envs.registry.ENVIRONMENTS`."""


def make_env(
    name: str = "intersection_v0",
    forecaster: Any | None = None,
    num_neighbors: int = 4,
    streaming: bool = True,
    num_envs: int = 1,
    **config: Any,
) -> TransformedEnv:
    """The torchrl env described in the module docstring.

    Args:
        name: the :mod:`envs` environment (:data:`ENVIRONMENTS`).
        forecaster: an :mod:`hpnet_marl.forecaster` forecaster, or None for no forecasts (the
            transformed env then has no transform).
        num_neighbors: ``M`` of :class:`ForecastObservation`.
        streaming: see :class:`ForecastObservation`.
        num_envs: 1 for one environment; more: :func:`make_batched_env` of that many.
        **config: the environment's config fields, e.g. ``num_agents=8``.
    """
    if num_envs != 1:
        return make_batched_env(name, forecaster, num_envs, num_neighbors, streaming, **config)
    base = wrapped_env(name, **config)
    if forecaster is None:
        return TransformedEnv(base)
    return TransformedEnv(
        base, ForecastObservation(forecaster, num_neighbors=num_neighbors, streaming=streaming)
    )


def wrapped_env(name: str, **config: Any) -> FastPettingZooWrapper:
    """The environment ``name`` (config fields ``config``) in the wrapper of the module
    docstring, without forecasts."""
    return FastPettingZooWrapper(
        env=make_parallel_env(name, **config),
        group_map=MarlGroupMapType.ALL_IN_ONE_GROUP,
        use_mask=True,
        done_on_any=False,
    )


def make_batched_env(
    name: str = "intersection_v0",
    forecaster: Any | None = None,
    num_envs: int = 2,
    num_neighbors: int = 4,
    streaming: bool = True,
    **config: Any,
) -> TransformedEnv:
    """``num_envs`` environments of :func:`wrapped_env` in one ``SerialEnv`` (batch size
    ``[num_envs]``) and, with a forecaster, a
    :class:`~hpnet_marl.batched_transform.BatchedForecastObservation` on top (module docstring).

    Args:
        name, forecaster, num_neighbors, streaming, config: as :func:`make_env`'s.
        num_envs: ``B`` >= 1.

    Raises:
        ValueError: ``num_envs`` < 1.
    """
    if num_envs < 1:
        raise ValueError(f"make_batched_env: num_envs must be >= 1, got {num_envs}")
    batched = SerialEnv(num_envs, functools.partial(wrapped_env, name, **config))
    if forecaster is None:
        return TransformedEnv(batched)
    return TransformedEnv(
        batched,
        BatchedForecastObservation(
            forecaster, num_envs, num_neighbors=num_neighbors, streaming=streaming
        ),
    )
