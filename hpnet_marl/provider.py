"""The bridge from a live simulator to forecast observations, shared by the torchrl transform and
the PettingZoo wrapper.

A :class:`ForecastProvider` owns one :class:`~hpnet_marl.streams.ForecastStream` (one per
environment) and reads the simulator through the scene interface of :mod:`envs` environments:
``env.unwrapped.current_scene(num_frames=...) -> envs.Scene`` and
``env.unwrapped.agent_track_id(agent) -> str``. Any PettingZoo ``ParallelEnv`` that offers these
two works. A stream with a ``bind(env)`` method (:class:`hpnet_marl.oracle.OracleStream`) is
given the unwrapped environment at every reset. An agent whose vehicle is not in the scene's
newest frame gets a zero row.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from hpnet_marl.observation import ForecastFeatures, neighbour_forecasts
from hpnet_marl.streams import ForecastStream, JointForecast


def scene_env(env: Any) -> Any:
    """The simulator under PettingZoo wrappers: ``env.unwrapped``, checked for the scene API.

    Raises:
        TypeError: the environment has no ``current_scene`` / ``agent_track_id``.
    """
    raw = getattr(env, "unwrapped", env)
    missing = [name for name in ("current_scene", "agent_track_id") if not hasattr(raw, name)]
    if missing:
        raise TypeError(
            f"{type(raw).__name__} has no {', '.join(missing)}: forecast observations need an "
            "envs.* environment (or one offering current_scene(num_frames) and "
            "agent_track_id(agent))"
        )
    return raw


class ForecastProvider:
    """Forecast observations of one environment, one frame of forecaster work per call.

    Args:
        stream: the environment's forecast stream (made by a forecaster's ``stream()``).
        num_neighbors: ``M``, neighbours per controlled agent.
    """

    def __init__(self, stream: ForecastStream, num_neighbors: int) -> None:
        if num_neighbors < 1:
            raise ValueError(f"num_neighbors must be >= 1, got {num_neighbors}")
        self.stream = stream
        self.num_neighbors = num_neighbors
        self.last_forecast: JointForecast | None = None  # the newest, map frame (for drawing)

    @property
    def num_modes(self) -> int:
        return self.stream.num_modes

    @property
    def horizon(self) -> int:
        return self.stream.horizon

    def observe(self, env: Any, agents: Sequence[str], *, reset: bool) -> ForecastFeatures:
        """Advance the stream by the environment's newest frame; features for ``agents``.

        Args:
            env: the PettingZoo environment (wrapped or not) just reset or stepped.
            agents: agent names, in the order of the output rows; an agent whose vehicle is not
                in the newest frame any more gets a zero row.
            reset: the environment was just reset: the stream's cache is cleared first.
        """
        raw = scene_env(env)
        if reset:
            bind = getattr(self.stream, "bind", None)
            if bind is not None:  # a stream that reads the simulator itself (the oracle)
                bind(raw)
            self.stream.reset()
        scene = raw.current_scene(num_frames=self.stream.num_frames)
        forecast = self.last_forecast = self.stream.step(scene)
        controlled = [_track_id(raw, a) for a in agents]
        return neighbour_forecasts(forecast, scene, controlled, self.num_neighbors)


def _track_id(raw: Any, agent: str) -> str | None:
    """The agent's track id, or None for an agent not in this episode (``KeyError``)."""
    try:
        return raw.agent_track_id(agent)
    except KeyError:
        return None
