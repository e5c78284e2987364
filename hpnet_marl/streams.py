"""Forecast streams: one scene's forecaster state, fed one simulator frame at a time.

A stream is what :class:`hpnet_marl.ForecastObservation` and :class:`hpnet_marl.ForecastWrapper`
hold per environment: ``reset()`` at every episode start clears its cache, then ``step(scene)``
after reset and after every environment step returns the current :class:`JointForecast` of the
whole scene. ``scene`` is ``env.unwrapped.current_scene(num_frames=stream.num_frames)``: the last
``num_frames`` frames of every vehicle (map included). Forecasters make their streams
(:meth:`hpnet_marl.ConstantVelocityForecaster.stream`, :meth:`hpnet_marl.HPNetForecaster.stream`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import torch

from envs.scene import Scene
from prediction.baselines import CV_MODES, constant_velocity_paths
from prediction.streaming import StreamFrame, StreamingHPNet


@dataclass(frozen=True, eq=False)
class JointForecast:
    """The joint forecast of one scene at its current frame, map frame.

    Attributes:
        track_ids: ``N`` track ids (as in :class:`envs.Scene`) of the forecast agents.
        trajectory: ``[K, N, F, 2]`` float32 metres, map frame: mode ``k``'s positions of agent
            ``n`` at the next ``F`` frames (``dt`` apart).
        probs: ``[K]`` float32, scene-level mode probabilities (sum to 1).
        valid: ``[N]`` bool, the agent is observed at the current frame (its forecast is real).
    """

    track_ids: tuple[str, ...]
    trajectory: np.ndarray
    probs: np.ndarray
    valid: np.ndarray


@runtime_checkable
class ForecastStream(Protocol):
    """One scene's stream of joint forecasts (see the module docstring).

    Attributes:
        num_frames: frames of the scene ``step`` needs (``current_scene(num_frames=...)``).
        num_modes: ``K`` of every forecast.
        horizon: ``F`` of every forecast.
    """

    num_frames: int
    num_modes: int
    horizon: int

    def reset(self) -> None:
        """Forget everything cached: the next ``step`` starts a new episode."""

    def step(self, scene: Scene) -> JointForecast:
        """Take the scene's newest frame in and return the forecast made at that frame."""

    def cache_len(self) -> int:
        """Number of past frames the stream currently caches (0 for a stateless stream)."""


class ConstantVelocityStream:
    """:func:`prediction.baselines.constant_velocity` on the newest frame, without batching.

    Mode ``k`` follows ``CV_MODES[k]`` (speed factor, yaw rate) from each agent's current
    position and velocity (mode 0 keeps the velocity: ``x(t + f dt) = x(t) + f dt v(t)``); the
    probabilities are the modes' priors, renormalised. Stateless: needs only the newest frame.
    """

    num_frames = 1

    def __init__(self, num_modes: int = 6, horizon: int = 30) -> None:
        if not 1 <= num_modes <= len(CV_MODES) or horizon < 1:
            raise ValueError(
                f"num_modes must be in 1 .. {len(CV_MODES)} and horizon >= 1, "
                f"got {num_modes}, {horizon}"
            )
        self.num_modes = num_modes
        self.horizon = horizon
        modes = CV_MODES[:num_modes]
        self._factor = torch.tensor([m[0] for m in modes], dtype=torch.float64)
        self._yaw_rate = torch.tensor([m[1] for m in modes], dtype=torch.float64)
        prior = np.array([m[2] for m in modes], dtype=np.float64)
        self._probs = (prior / prior.sum()).astype(np.float32)

    def reset(self) -> None:
        """Nothing to forget."""

    def step(self, scene: Scene) -> JointForecast:
        agents = scene.agents
        paths = constant_velocity_paths(
            torch.from_numpy(np.ascontiguousarray(agents.position[:, -1], dtype=np.float64)),
            torch.from_numpy(np.ascontiguousarray(agents.velocity[:, -1], dtype=np.float64)),
            self._factor,
            self._yaw_rate,
            num_future=self.horizon,
            dt=scene.dt,
        )  # [N, K, F, 2]
        return JointForecast(
            track_ids=tuple(agents.track_ids),
            trajectory=paths.permute(1, 0, 2, 3).numpy().astype(np.float32),
            probs=self._probs.copy(),
            valid=agents.valid[:, -1].copy(),
        )

    def cache_len(self) -> int:
        return 0


class HPNetStream:
    """:class:`prediction.streaming.StreamingHPNet` on the newest frame: one step of model work
    per frame, the last ``window`` steps' embeddings cached (exactly the batched forward's
    last-step output on the same frames).

    The map's lane embeddings are computed once per map and kept across resets.

    Args:
        streaming: the model's streaming state (``StreamingHPNet(model)``).
    """

    num_frames = 1

    def __init__(self, streaming: StreamingHPNet) -> None:
        self.streaming = streaming
        config = streaming.model.config
        self.num_modes = config.num_modes
        self.horizon = config.future_steps
        self.window = streaming.window
        self._map_id: int | None = None

    def reset(self) -> None:
        """Forget every agent (the map's embeddings are kept)."""
        self.streaming.reset()

    def step(self, scene: Scene) -> JointForecast:
        if self._map_id != id(scene.lane_graph):
            self.streaming.set_map(scene.lane_graph)  # also resets: only at a new map
            self._map_id = id(scene.lane_graph)
        frame = StreamFrame.at(scene)
        if not frame.track_ids:
            empty = np.zeros((self.num_modes, 0, self.horizon, 2), dtype=np.float32)
            probs = np.full(self.num_modes, 1.0 / self.num_modes, dtype=np.float32)
            return JointForecast((), empty, probs, np.zeros(0, dtype=bool))
        out = self.streaming.step(frame)
        track_ids = tuple(frame.track_ids)
        return JointForecast(
            track_ids=track_ids,
            trajectory=out.trajectory.numpy().astype(np.float32),
            probs=out.probs.numpy().astype(np.float32),
            valid=np.ones(len(track_ids), dtype=bool),
        )

    def cache_len(self) -> int:
        """Past steps held in the ring buffers (at most ``window``)."""
        return min(self.streaming.time, self.window)

    def cache_shapes(self) -> dict[str, tuple[int, ...]]:
        """Shapes ``[W, C, ...]`` of every cached tensor (``C`` track slots)."""
        return self.streaming.cache_sizes()
