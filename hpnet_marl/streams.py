"""Forecast streams: one scene's forecaster state, fed one simulator frame at a time.

A stream is what :class:`hpnet_marl.ForecastObservation` and :class:`hpnet_marl.ForecastWrapper`
hold per environment: ``reset()`` at every episode start clears its cache, then ``step(scene)``
after reset and after every environment step returns the current :class:`JointForecast` of the
whole scene. ``scene`` is ``env.unwrapped.current_scene(num_frames=stream.num_frames)``: the last
``num_frames`` frames of every vehicle (map included). Forecasters make their streams
(:meth:`hpnet_marl.ConstantVelocityForecaster.stream`, :meth:`hpnet_marl.HPNetForecaster.stream`).

A :class:`StreamGroup` is the streams of ``B`` environments stepped together, so that a
forecaster that can batch scenes makes one call per frame for all of them
(:func:`make_stream_group`); :class:`LoopedStreamGroup` steps ordinary streams one after another,
:class:`HPNetStreamGroup` the HPNet streams of all of them in one model call per frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from envs.scene import Scene
from prediction.baselines import CV_MODES, constant_velocity_paths
from prediction.model import HPNet
from prediction.streaming import StreamFrame, StreamingHPNet, StreamOutput, step_streams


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
        frame = self.frame(scene)
        if not frame.track_ids:
            return self.empty_forecast()
        return self.forecast(self.streaming.step(frame))

    def frame(self, scene: Scene) -> StreamFrame:
        """The scene's newest frame, the stream's map set to the scene's first if it is new
        (by identity; setting it resets the stream)."""
        if self._map_id != id(scene.lane_graph):
            self.streaming.set_map(scene.lane_graph)  # also resets: only at a new map
            self._map_id = id(scene.lane_graph)
        return StreamFrame.at(scene)

    def empty_forecast(self) -> JointForecast:
        """The forecast of a frame without agents (the stream is not stepped): no agent,
        uniform mode probabilities."""
        empty = np.zeros((self.num_modes, 0, self.horizon, 2), dtype=np.float32)
        probs = np.full(self.num_modes, 1.0 / self.num_modes, dtype=np.float32)
        return JointForecast((), empty, probs, np.zeros(0, dtype=bool))

    @staticmethod
    def forecast(out: StreamOutput) -> JointForecast:
        """A step's output as the stream's forecast (float32, every agent observed)."""
        return JointForecast(
            track_ids=out.track_ids,
            trajectory=out.trajectory.numpy().astype(np.float32),
            probs=out.probs.numpy().astype(np.float32),
            valid=np.ones(len(out.track_ids), dtype=bool),
        )

    def cache_len(self) -> int:
        """Past steps held in the ring buffers (at most ``window``)."""
        return min(self.streaming.time, self.window)

    def cache_shapes(self) -> dict[str, tuple[int, ...]]:
        """Shapes ``[W + 1, S, ...]`` of the stream's part of every cached tensor (``S`` the
        track slots it holds; steps ``t - W .. t``)."""
        return self.streaming.cache_sizes()


@runtime_checkable
class StreamGroup(Protocol):
    """The streams of ``B`` environments (indices ``0 .. B-1``), stepped together.

    ``step`` takes the newest scene of some of the environments (those reset or stepped at this
    call) and returns their forecasts in the same order, each as its own stream's ``step`` would:
    a group that batches (one forecaster call for all the scenes) must give the same forecasts
    as its environments' separate streams, to float rounding. A group may also offer
    ``bind(index, env)``, called with the unwrapped environment ``index`` before each of its
    resets (as a stream's ``bind``).

    Attributes:
        num_frames: frames of each scene ``step`` needs (``current_scene(num_frames=...)``).
        num_modes: ``K`` of every forecast.
        horizon: ``F`` of every forecast.
    """

    num_frames: int
    num_modes: int
    horizon: int

    def __len__(self) -> int:
        """``B``, the environments of the group."""

    def reset(self, index: int) -> None:
        """Forget everything cached of environment ``index`` (its next scene starts an episode)."""

    def step(self, scenes: Sequence[Scene], indices: Sequence[int]) -> list[JointForecast]:
        """Take in the newest frame of environments ``indices`` (``scenes[i]`` is environment
        ``indices[i]``'s; indices distinct) and return their forecasts, in that order."""


def checked_index(count: int, index: int) -> int:
    """``index``, checked to be one of a group's ``count`` environments.

    Raises:
        ValueError: ``index`` is not in ``0 .. count - 1`` (a negative index would silently
            pick an environment from the end).
    """
    if not 0 <= index < count:
        raise ValueError(f"StreamGroup: environment index {index} is not in 0 .. {count - 1}")
    return index


def check_step(count: int, scenes: Sequence[Scene], indices: Sequence[int]) -> None:
    """Check a :meth:`StreamGroup.step` call of a group of ``count`` environments.

    Raises:
        ValueError: not one scene per index, repeated indices, or an index out of range.
    """
    if len(scenes) != len(indices):
        raise ValueError(f"StreamGroup.step: {len(scenes)} scenes for {len(indices)} indices")
    if len(set(indices)) != len(indices):
        raise ValueError(f"StreamGroup.step: indices must be distinct, got {list(indices)}")
    for index in indices:
        checked_index(count, index)


class LoopedStreamGroup:
    """A :class:`StreamGroup` of ordinary streams, each stepped on its own (no batching).

    Args:
        streams: one :class:`ForecastStream` per environment, all with the same
            ``num_frames``, ``num_modes`` and ``horizon``.

    Raises:
        ValueError: no stream, or streams that disagree on those three.
    """

    def __init__(self, streams: Sequence[ForecastStream]) -> None:
        if not streams:
            raise ValueError("LoopedStreamGroup: expected at least one stream, got none")
        shapes = {(s.num_frames, s.num_modes, s.horizon) for s in streams}
        if len(shapes) != 1:
            raise ValueError(
                "LoopedStreamGroup: streams disagree on (num_frames, num_modes, horizon): "
                f"{sorted(shapes)}"
            )
        self.streams = list(streams)
        self.num_frames, self.num_modes, self.horizon = shapes.pop()

    def __len__(self) -> int:
        return len(self.streams)

    def bind(self, index: int, env: Any) -> None:
        """Hand environment ``index`` to its stream, if the stream reads the simulator itself."""
        bind = getattr(self.streams[checked_index(len(self.streams), index)], "bind", None)
        if bind is not None:
            bind(env)

    def reset(self, index: int) -> None:
        self.streams[checked_index(len(self.streams), index)].reset()

    def step(self, scenes: Sequence[Scene], indices: Sequence[int]) -> list[JointForecast]:
        check_step(len(self.streams), scenes, indices)
        return [self.streams[i].step(scene) for scene, i in zip(scenes, indices, strict=True)]


def make_stream_group(forecaster: Any, count: int, streaming: bool = True) -> StreamGroup:
    """The :class:`StreamGroup` of ``count`` environments for ``forecaster``: its own
    ``stream_group(count, streaming)`` where it has one (a forecaster that batches scenes),
    else a :class:`LoopedStreamGroup` of ``count`` of its ``stream(streaming)``.

    Raises:
        ValueError: ``count`` < 1.
    """
    if count < 1:
        raise ValueError(f"make_stream_group: count must be >= 1, got {count}")
    own = getattr(forecaster, "stream_group", None)
    if own is not None:
        return own(count, streaming)
    return LoopedStreamGroup([forecaster.stream(streaming) for _ in range(count)])


class HPNetStreamGroup:
    """A :class:`StreamGroup` of ``count`` :class:`HPNetStream` s of one model, the scenes of
    a step forecast in one model call (:func:`prediction.streaming.step_streams`): each
    environment's forecast is its own stream's to float rounding.

    Each environment keeps its own map (its lane embeddings kept across resets, set anew when
    its scene's lane graph is another object), tracks and time; a scene without agents gets the
    empty forecast and does not step its stream, as :meth:`HPNetStream.step`.

    Args:
        model: the joint-mode HPNet every stream runs.
        count: ``B``, the environments.

    Raises:
        ValueError: ``count`` < 1.
    """

    num_frames = 1

    def __init__(self, model: HPNet, count: int) -> None:
        if count < 1:
            raise ValueError(f"HPNetStreamGroup: count must be >= 1, got {count}")
        self.streams = [HPNetStream(StreamingHPNet(model)) for _ in range(count)]
        self.num_modes = model.config.num_modes
        self.horizon = model.config.future_steps

    def __len__(self) -> int:
        return len(self.streams)

    def reset(self, index: int) -> None:
        self.streams[checked_index(len(self.streams), index)].reset()

    def step(self, scenes: Sequence[Scene], indices: Sequence[int]) -> list[JointForecast]:
        check_step(len(self.streams), scenes, indices)
        streams = [self.streams[index] for index in indices]
        frames = [stream.frame(scene) for stream, scene in zip(streams, scenes, strict=True)]
        busy = [i for i, frame in enumerate(frames) if frame.track_ids]
        outputs = (
            step_streams([streams[i].streaming for i in busy], [frames[i] for i in busy])
            if busy
            else []
        )
        stepped = dict(zip(busy, outputs, strict=True))
        return [
            HPNetStream.forecast(stepped[i]) if i in stepped else stream.empty_forecast()
            for i, stream in enumerate(streams)
        ]
