"""One call from an :mod:`envs` environment name to a torchrl env with forecast observations.

``make_env("intersection_v0", ConstantVelocityForecaster(), num_agents=8)`` builds
``TransformedEnv(FastPettingZooWrapper(parallel_env(**config), ALL_IN_ONE_GROUP,
use_mask=True, done_on_any=False), ForecastObservation(...))``: all agents in one group
``"agents"``, an agent that terminates is masked out (``("agents", "mask")``) while the others
drive on, and the episode ends when every agent is done. A module-level function, so
``functools.partial(make_env, ...)`` is a picklable factory for ``ParallelEnv`` workers.
"""

from __future__ import annotations

import importlib
from typing import Any

from pettingzoo import ParallelEnv
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import MarlGroupMapType

from hpnet_marl.fast_wrapper import FastPettingZooWrapper
from hpnet_marl.transform import ForecastObservation

ENVIRONMENTS = ("intersection_v0", "roundabout_v0", "merge_v0", "interaction_v0")


def make_parallel_env(name: str, **config: Any) -> ParallelEnv:
    """``envs.<name>.parallel_env(**config)``, ``name`` one of :data:`ENVIRONMENTS`."""
    if name not in ENVIRONMENTS:
        raise ValueError(f"unknown environment {name!r}; expected one of {ENVIRONMENTS}")
    return importlib.import_module(f"envs.{name}").parallel_env(**config)


def make_env(
    name: str = "intersection_v0",
    forecaster: Any | None = None,
    num_neighbors: int = 4,
    streaming: bool = True,
    **config: Any,
) -> TransformedEnv:
    """The torchrl env described in the module docstring.

    Args:
        name: the :mod:`envs` environment (:data:`ENVIRONMENTS`).
        forecaster: an :mod:`hpnet_marl.forecaster` forecaster, or None for no forecasts (the
            transformed env then has no transform).
        num_neighbors: ``M`` of :class:`ForecastObservation`.
        streaming: see :class:`ForecastObservation`.
        **config: the environment's config fields, e.g. ``num_agents=8``.
    """
    base = FastPettingZooWrapper(
        env=make_parallel_env(name, **config),
        group_map=MarlGroupMapType.ALL_IN_ONE_GROUP,
        use_mask=True,
        done_on_any=False,
    )
    if forecaster is None:
        return TransformedEnv(base)
    return TransformedEnv(
        base, ForecastObservation(forecaster, num_neighbors=num_neighbors, streaming=streaming)
    )
