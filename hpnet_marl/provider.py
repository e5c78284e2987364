"""The bridge from a live simulator to forecast observations, shared by the torchrl transform and
the PettingZoo wrapper.

A :class:`ForecastProvider` owns one :class:`~hpnet_marl.streams.ForecastStream` (one per
environment) and reads the simulator through the scene interface of :mod:`envs` environments:
``env.unwrapped.current_scene(num_frames=...) -> envs.Scene`` and
``env.unwrapped.agent_track_id(agent) -> str``. Any PettingZoo ``ParallelEnv`` that offers these
two works. A stream with a ``bind(env)`` method (:class:`hpnet_marl.oracle.OracleStream`) is
given the unwrapped environment at every reset. An agent whose vehicle is not in the scene's
newest frame gets a zero row.

A :class:`GroupForecastProvider` does the same for ``B`` environments through one
:class:`~hpnet_marl.streams.StreamGroup`: one ``StreamGroup.step`` call per frame for all the
environments reset or stepped together (a batching forecaster's one forward).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from envs.scene import Scene
from hpnet_marl.observation import ForecastFeatures, neighbour_forecasts
from hpnet_marl.streams import ForecastStream, JointForecast, StreamGroup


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
        return _features(raw, forecast, scene, agents, self.num_neighbors)


class GroupForecastProvider:
    """Forecast observations of ``B`` environments, one :class:`StreamGroup` step per call for
    all the environments of the call.

    Args:
        group: the environments' stream group (:func:`hpnet_marl.streams.make_stream_group`).
        num_neighbors: ``M``, neighbours per controlled agent.
    """

    def __init__(self, group: StreamGroup, num_neighbors: int) -> None:
        if num_neighbors < 1:
            raise ValueError(f"num_neighbors must be >= 1, got {num_neighbors}")
        self.group = group
        self.num_neighbors = num_neighbors

    def __len__(self) -> int:
        return len(self.group)

    @property
    def num_modes(self) -> int:
        return self.group.num_modes

    @property
    def horizon(self) -> int:
        return self.group.horizon

    def observe(
        self, envs: Sequence[Any], indices: Sequence[int], agents: Sequence[str], *, reset: bool
    ) -> list[ForecastFeatures]:
        """Advance the streams of environments ``indices`` by their newest frames, in one
        ``StreamGroup.step``; their features, in that order.

        Args:
            envs: the PettingZoo environments (wrapped or not) just reset or stepped,
                ``envs[i]`` the group's environment ``indices[i]``.
            indices: their indices in the group, distinct.
            agents: agent names, the output rows of every environment (see
                :meth:`ForecastProvider.observe`).
            reset: the environments were just reset: their streams are bound (where the group
                has ``bind``) and reset first.
        """
        if len(envs) != len(indices):
            raise ValueError(f"GroupForecastProvider: {len(envs)} envs for {len(indices)} indices")
        raws = [scene_env(env) for env in envs]
        if reset:
            bind = getattr(self.group, "bind", None)
            for index, raw in zip(indices, raws, strict=True):
                if bind is not None:  # streams that read the simulator themselves (the oracle)
                    bind(index, raw)
                self.group.reset(index)
        scenes = [raw.current_scene(num_frames=self.group.num_frames) for raw in raws]
        forecasts = self.group.step(scenes, list(indices))
        return [
            _features(raw, forecast, scene, agents, self.num_neighbors)
            for raw, forecast, scene in zip(raws, forecasts, scenes, strict=True)
        ]


def _features(
    raw: Any, forecast: JointForecast, scene: Scene, agents: Sequence[str], num_neighbors: int
) -> ForecastFeatures:
    """The neighbour features of ``agents`` from the scene's forecast (zero rows for agents not
    in the episode)."""
    controlled = [_track_id(raw, a) for a in agents]
    return neighbour_forecasts(forecast, scene, controlled, num_neighbors)


def _track_id(raw: Any, agent: str) -> str | None:
    """The agent's track id, or None for an agent not in this episode (``KeyError``)."""
    try:
        return raw.agent_track_id(agent)
    except KeyError:
        return None
