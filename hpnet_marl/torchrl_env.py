"""One call from an :mod:`envs` environment name to a torchrl env with forecast observations.

``make_env("intersection_v0", ConstantVelocityForecaster(), num_agents=8)`` builds
``TransformedEnv(FastPettingZooWrapper(parallel_env(**config), ALL_IN_ONE_GROUP,
use_mask=True, done_on_any=False), ForecastObservation(...))``: all agents in one group
``"agents"``, an agent that terminates is masked out (``("agents", "mask")``) while the others
drive on, and the episode ends when every agent is done. A module-level function, so
``functools.partial(make_env, ...)`` is a picklable factory for ``ParallelEnv`` workers.
"""

from __future__ import annotations

from typing import Any

from torchrl.envs import TransformedEnv
from torchrl.envs.utils import MarlGroupMapType

from envs import registry
from envs.registry import make_parallel_env
from hpnet_marl.fast_wrapper import FastPettingZooWrapper
from hpnet_marl.transform import ForecastObservation

ENVIRONMENTS: tuple[str, ...] = tuple(registry.ENVIRONMENTS)
"""The environment names :func:`make_env` takes: those of :data:`envs.registry.ENVIRONMENTS`."""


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
