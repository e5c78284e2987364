"""Exact streaming inference: HPNet fed one frame at a time (the paper's "serial processing").

:class:`StreamingHPNet` keeps, per agent track, ring buffers of the last ``W = max(I1, I2)``
steps: positions, headings, validity, and for each stage the projected keys / values of the
temporal attention (agent embeddings) and of every Historical Prediction attention layer
(prediction embeddings). A step then runs the model for the current step only, reading the past
from the buffers; since everything in HPNet is causal, the result equals the batched forward's
last-step output on the same frames. Buffers are ``[W, C, ...]`` with ``C`` slots, one per
track seen in the last ``W`` steps, so memory stays bounded on arbitrarily long streams.

Frames are in map metres; internally the stream works in a frame translated by ``origin`` (the
mean lane midpoint unless given), as the scene batch does.

:func:`step_streams` advances several streams of one model (each its own map, tracks and time)
by a frame each in one model call; :meth:`StreamingHPNet.step` is that call for one stream.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict

from envs.lanegraph import LaneGraph
from envs.scene import Scene
from prediction.data import lane_table
from prediction.model import HPNet

_LANE_KEYS = ("position", "heading", "length", "type", "points", "mask", "relation")
_BOUND_KEYS = ("left_bound", "right_bound")
"""Lane keys the model reads only with ``lane_boundaries`` (points in map metres)."""


@dataclass(frozen=True)
class StreamFrame:
    """The agents present at one frame, map metres.

    Attributes:
        track_ids: ``N`` hashable track ids (unique within the frame).
        position: ``[N, 2]`` metres.
        velocity: ``[N, 2]`` m/s.
        heading: ``[N]`` radians.
        length: ``[N]`` metres.
        width: ``[N]`` metres.
        agent_type: ``[N]`` :class:`envs.AgentType` values.
    """

    track_ids: Sequence[Hashable]
    position: np.ndarray | torch.Tensor
    velocity: np.ndarray | torch.Tensor
    heading: np.ndarray | torch.Tensor
    length: np.ndarray | torch.Tensor
    width: np.ndarray | torch.Tensor
    agent_type: np.ndarray | torch.Tensor

    @classmethod
    def at(cls, scene: Scene, frame: int = -1) -> StreamFrame:
        """The agents of ``scene`` observed at frame index ``frame`` (default: the last one),
        in the scene's agent order."""
        agents = scene.agents
        present = np.flatnonzero(agents.valid[:, frame])
        return cls(
            track_ids=[agents.track_ids[i] for i in present],
            position=agents.position[present, frame],
            velocity=agents.velocity[present, frame],
            heading=agents.heading[present, frame],
            length=agents.length[present],
            width=agents.width[present],
            agent_type=agents.agent_type[present],
        )


@dataclass(frozen=True)
class StreamOutput:
    """The forecast at the current frame, for the frame's agents in its order.

    Attributes:
        track_ids: the ``N`` track ids, in the order of the agent axis.
        trajectory: ``[K, N, F, 2]`` float64, map metres (refined, ``L²``).
        proposal: ``[K, N, F, 2]`` float64, map metres (``L¹``).
        logits: ``[K]`` (joint) or ``[N, K]`` (marginal) float32.
        probs: softmax of ``logits`` over the modes.
    """

    track_ids: tuple[Hashable, ...]
    trajectory: torch.Tensor
    proposal: torch.Tensor
    logits: torch.Tensor
    probs: torch.Tensor


def largest_difference(one: Sequence[StreamOutput], other: Sequence[StreamOutput]) -> float:
    """Largest absolute difference between two runs' forecasts of the same frames: refined
    trajectories (metres) and logits, over every pair of outputs."""
    return max(
        max(
            (a.trajectory - b.trajectory).abs().max().item(),
            (a.logits - b.logits).abs().max().item(),
        )
        for a, b in zip(one, other, strict=True)
    )


def _as_tensor(value: np.ndarray | torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    return torch.as_tensor(np.asarray(value) if not torch.is_tensor(value) else value).to(dtype)


def lane_graph_tensors(graph: LaneGraph) -> TensorDict:
    """Every lanelet of a map as lane tensors (keys of :mod:`prediction.batch`), map metres,
    ``batch_size=[M]`` (position, points and bounds float64)."""
    table = lane_table(graph)
    count = table.length.shape[0]
    return TensorDict(
        {
            "position": torch.from_numpy(table.position),
            "heading": torch.from_numpy(table.heading.astype(np.float32)),
            "length": torch.from_numpy(table.length.astype(np.float32)),
            "type": torch.from_numpy(table.type),
            "points": torch.from_numpy(table.points),
            "left_bound": torch.from_numpy(table.left_bound),
            "right_bound": torch.from_numpy(table.right_bound),
            "mask": torch.ones(count, dtype=torch.bool),
            "relation": torch.from_numpy(table.relation),
        },
        batch_size=[count],
    )


@dataclass(frozen=True)
class _StepInput:
    """One stream's part of a step, internal frame.

    Attributes:
        track_ids: the frame's ``N`` track ids.
        current: ``position`` ``[N, 2]`` metres, ``velocity`` ``[N, 2]`` m/s, ``heading``
            ``[N]`` radians, ``valid`` ``[N]`` bool at the current frame (what is stored).
        static: ``length``, ``width`` ``[N]`` metres, ``type`` ``[N]`` int64.
        track: the ``current`` keys over the cached steps and now, ``[W + 1, N, ...]``
            (``valid`` False where a slot's row is not of this track's past).
        slots: ``[N]`` int64, each track's slot.
        rows: ``[W]`` int64, the ring rows of steps ``t - W .. t - 1``.
    """

    track_ids: tuple[Hashable, ...]
    current: dict[str, torch.Tensor]
    static: dict[str, torch.Tensor]
    track: dict[str, torch.Tensor]
    slots: torch.Tensor
    rows: torch.Tensor


class _RingMemory:
    """The :class:`prediction.model.SourceMemory` of one step of ``B`` streams: prepends each
    stream's cached past ``W`` steps of its current agents' slots (zeros for the padded agents
    of the batch's agent axis), and records per stream what the step computed."""

    def __init__(self, streams: Sequence[StreamingHPNet], inputs: Sequence[_StepInput]) -> None:
        self.streams = streams
        self.counts = [len(step.slots) for step in inputs]
        # rows of each stream's flattened [W * C, ...] buffers: steps t-W .. t-1 of its slots
        self.index = [
            (step.rows[:, None] * stream.capacity + step.slots[None, :]).flatten()
            for stream, step in zip(streams, inputs, strict=True)
        ]
        self.recorded: list[dict[str, tuple[torch.Tensor, torch.Tensor]]] = [{} for _ in streams]

    def extend(
        self, name: str, key: torch.Tensor, value: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``key``/``value`` ``[B, 1, N, ..., H, d]`` -> ``[B, W + 1, N, ..., H, d]``."""
        for recorded, count, k, v in zip(self.recorded, self.counts, key, value, strict=True):
            recorded[name] = (k[0, :count], v[0, :count])
        window = self.streams[0].window
        if window == 0:
            return key, value
        buffers = [stream._buffer(name, key.shape[3:]) for stream in self.streams]
        out = []
        for which, now in enumerate((key, value)):
            full = now.new_empty((now.shape[0], window + 1, *now.shape[2:]))
            for b, (pair, index, count) in enumerate(
                zip(buffers, self.index, self.counts, strict=True)
            ):
                past, source = full[b, :window], pair[which].flatten(0, 1)
                if count == now.shape[2]:  # gather the past straight into place (no copy)
                    torch.index_select(source, 0, index, out=past.flatten(0, 1))
                else:
                    past[:, :count] = torch.index_select(source, 0, index).unflatten(
                        0, (window, count)
                    )
                    past[:, count:] = 0.0
            full[:, window] = now[:, 0]
            out.append(full)
        return out[0], out[1]


class StreamingHPNet:
    """Feed HPNet one frame at a time; each step costs one time step's work.

    Call :meth:`set_map` once per stream (it also resets), then :meth:`step` per frame. The
    model is used in eval mode without gradients.

    Args:
        model: a trained :class:`prediction.HPNet`.
    """

    def __init__(self, model: HPNet) -> None:
        self.model = model
        cfg = model.config
        spans = [cfg.temporal_span] + ([cfg.hp_span] if cfg.use_hp_attention else [])
        self.window = max(spans)
        self.origin: np.ndarray | None = None
        self._lane: dict[str, torch.Tensor] | None = None
        self._lane_embedding: torch.Tensor | None = None
        self._lane_sources: tuple | None = None
        self.reset()

    # ------------------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget every agent (keeps the map): the next step is the stream's first."""
        self.time = 0
        self.capacity = 0
        self._slots: dict[Hashable, int] = {}
        self._last_seen: dict[int, int] = {}
        self._free: list[int] = []
        window = max(self.window, 1)
        self._row_step = torch.full((window,), -1, dtype=torch.long)
        self._tracks: dict[str, torch.Tensor] = {}
        self._buffers: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}

    def set_map(
        self,
        lanes: LaneGraph | TensorDict | dict[str, torch.Tensor],
        origin: Sequence[float] | np.ndarray | None = None,
    ) -> None:
        """Set the stream's map and reset its agents.

        Args:
            lanes: a :class:`envs.LaneGraph` (every lanelet is used), or lane tensors with the
                keys of :mod:`prediction.batch` (``position`` ``[M, 2]``, ``points`` and, for
                a model with ``lane_boundaries``, ``left_bound`` / ``right_bound``
                ``[M, P, 2]`` in map metres, any float dtype).
            origin: ``[2]`` map metres of the internal frame's origin; default: the mean lane
                midpoint.

        Raises:
            ValueError: a lane key is missing, or the map has no lane.
        """
        if isinstance(lanes, LaneGraph):
            lanes = lane_graph_tensors(lanes)
        needed = _LANE_KEYS + (_BOUND_KEYS if self.model.config.lane_boundaries else ())
        missing = [key for key in needed if key not in lanes]
        if missing:
            raise ValueError(f"StreamingHPNet.set_map: lane tensors lack {missing}")
        position = _as_tensor(lanes["position"], torch.float64)
        if position.dim() != 2 or position.shape[0] == 0:
            raise ValueError(
                f"StreamingHPNet.set_map: lane position must be [M, 2] with M >= 1, got "
                f"{tuple(position.shape)}"
            )
        if origin is None:
            origin = position.mean(0).numpy()
        self.origin = np.asarray(origin, dtype=np.float64).reshape(2)
        shift = torch.from_numpy(self.origin)
        lane = {
            "position": (position - shift).float(),
            "points": (_as_tensor(lanes["points"], torch.float64) - shift).float(),
            "heading": _as_tensor(lanes["heading"], torch.float32),
            "length": _as_tensor(lanes["length"], torch.float32),
            "type": _as_tensor(lanes["type"], torch.long),
            "mask": _as_tensor(lanes["mask"], torch.bool),
            "relation": _as_tensor(lanes["relation"], torch.long),
        }
        for key in _BOUND_KEYS:
            if key in lanes:
                lane[key] = (_as_tensor(lanes[key], torch.float64) - shift).float()
        self._lane = {key: value.unsqueeze(0) for key, value in lane.items()}
        with torch.no_grad():
            self.model.eval()
            self._lane_embedding = self.model.encode_lanes(self._lane)
            self._lane_sources = self.model.lane_sources(self._lane_embedding)
        self.reset()

    def cache_sizes(self) -> dict[str, tuple[int, ...]]:
        """Shapes of every cached tensor (``[W, C, ...]``): for checking memory bounds."""
        sizes = {f"track.{name}": tuple(t.shape) for name, t in self._tracks.items()}
        for name, (key, value) in self._buffers.items():
            sizes[f"{name}.key"], sizes[f"{name}.value"] = tuple(key.shape), tuple(value.shape)
        return sizes

    def _buffer(self, name: str, shape: torch.Size) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The ring buffers ``[W, C, *shape]`` of one cached quantity (None when W is 0)."""
        if self.window == 0:
            return None
        if name not in self._buffers:
            zeros = torch.zeros(self.window, self.capacity, *shape)
            self._buffers[name] = (zeros, zeros.clone())
        return self._buffers[name]

    def _grow(self, capacity: int) -> None:
        """Enlarge every slot axis to ``capacity``."""

        def pad(t: torch.Tensor) -> torch.Tensor:
            extra = t.new_zeros((t.shape[0], capacity - t.shape[1], *t.shape[2:]))
            return torch.cat([t, extra], dim=1)

        self._tracks = {name: pad(t) for name, t in self._tracks.items()}
        self._buffers = {name: (pad(k), pad(v)) for name, (k, v) in self._buffers.items()}
        self._free.extend(range(self.capacity, capacity))
        self.capacity = capacity

    def _assign_slots(self, track_ids: Sequence[Hashable]) -> torch.Tensor:
        """Slot index ``[N]`` of each track; new tracks take free slots (stale ones freed)."""
        for track, slot in list(self._slots.items()):
            if self.time - self._last_seen[slot] > self.window and track not in track_ids:
                del self._slots[track]
                self._free.append(slot)
        new = [track for track in track_ids if track not in self._slots]
        if len(new) > len(self._free):
            self._grow(max(2 * self.capacity, self.capacity + len(new) - len(self._free), 8))
        self._free.sort(reverse=True)
        for track in new:
            slot = self._free.pop()
            self._slots[track] = slot  # its old rows are all invalid: rows are reset on write
        slots = [self._slots[track] for track in track_ids]
        for slot in slots:
            self._last_seen[slot] = self.time
        return torch.tensor(slots, dtype=torch.long)

    # ------------------------------------------------------------------------------ step
    def step(self, frame: StreamFrame) -> StreamOutput:
        """Advance one frame and return the current joint forecast (:func:`step_streams` of
        this stream alone).

        Raises:
            ValueError: no map set, a frame without agents, inconsistent array shapes, or
                duplicate track ids.
        """
        return step_streams([self], [frame])[0]

    def _frame_tensors(
        self, frame: StreamFrame
    ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """``frame`` checked, as the current and static tensors of :class:`_StepInput`."""
        if self._lane is None or self.origin is None:
            raise ValueError("StreamingHPNet.step: call set_map(...) first")
        count = len(frame.track_ids)
        if count == 0:
            raise ValueError("StreamingHPNet.step: the frame has no agent (track_ids is empty)")
        position = _as_tensor(frame.position, torch.float64).reshape(-1, 2)
        current = {
            "position": (position - torch.from_numpy(self.origin)).float(),
            "velocity": _as_tensor(frame.velocity, torch.float32).reshape(-1, 2),
            "heading": _as_tensor(frame.heading, torch.float32).reshape(-1),
            "valid": torch.ones(count, dtype=torch.bool),
        }
        static = {
            "length": _as_tensor(frame.length, torch.float32).reshape(-1),
            "width": _as_tensor(frame.width, torch.float32).reshape(-1),
            "type": _as_tensor(frame.agent_type, torch.long).reshape(-1),
        }
        for name, value in {**current, **static}.items():
            if value.shape[0] != count:
                raise ValueError(
                    f"StreamingHPNet.step: {name} has {value.shape[0]} rows, track_ids has {count}"
                )
        if len(set(frame.track_ids)) != count:
            raise ValueError(f"StreamingHPNet.step: duplicate track ids in {list(frame.track_ids)}")
        return current, static

    def _step_input(
        self,
        frame: StreamFrame,
        current: dict[str, torch.Tensor],
        static: dict[str, torch.Tensor],
    ) -> _StepInput:
        """Give the frame's tracks slots and read their past rows from the buffers."""
        slots = self._assign_slots(list(frame.track_ids))
        window = self.window
        steps = torch.arange(self.time - window, self.time)  # [W]
        rows = torch.remainder(steps, max(window, 1))
        track: dict[str, torch.Tensor] = {}
        for name, value in current.items():
            value = value.unsqueeze(0)  # [1, N, ...]
            if window and name in self._tracks:
                past = self._tracks[name][rows[:, None], slots[None, :]]  # [W, N, ...]
                if name == "valid":
                    past = past & (self._row_step[rows] == steps)[:, None]
                value = torch.cat([past, value], dim=0)
            elif window:
                past = value.new_zeros((window, *value.shape[1:]))
                value = torch.cat([past, value], dim=0)
            track[name] = value  # [W + 1, N, ...]
        return _StepInput(tuple(frame.track_ids), current, static, track, slots, rows)

    def _output(self, step: _StepInput, out: TensorDict, b: int) -> StreamOutput:
        """Scene ``b`` of the model's output as this stream's forecast (padded agents dropped),
        map metres."""
        count = len(step.track_ids)
        origin = torch.from_numpy(self.origin)
        logits = out["logits"][b, 0]
        if logits.dim() == 2:  # marginal: [N, K]
            logits = logits[:count]
        return StreamOutput(
            track_ids=step.track_ids,
            trajectory=out["trajectory"][b, 0, :, :count].double() + origin,
            proposal=out["proposal"][b, 0, :, :count].double() + origin,
            logits=logits,
            probs=torch.softmax(logits, dim=-1),
        )

    def _store(
        self,
        current: dict[str, torch.Tensor],
        recorded: dict[str, tuple[torch.Tensor, torch.Tensor]],
        slots: torch.Tensor,
    ) -> None:
        """Write this step's track state and keys/values into ring row ``time % W``."""
        if self.window == 0:
            return
        row = self.time % self.window
        for name, value in current.items():
            if name not in self._tracks:
                self._tracks[name] = value.new_zeros((self.window, self.capacity, *value.shape[1:]))
            self._tracks[name][row, slots] = value
        self._tracks["valid"][row] = False
        self._tracks["valid"][row, slots] = True
        self._row_step[row] = self.time
        for name, (key, value) in recorded.items():
            buffers = self._buffer(name, key.shape[1:])
            buffers[0][row, slots] = key
            buffers[1][row, slots] = value


def _padded(tensors: Sequence[torch.Tensor], dim: int, size: int, fill: float = 0) -> torch.Tensor:
    """``tensors`` padded with ``fill`` to ``size`` along ``dim``, stacked on a new axis 0
    (a lone tensor of that size is only given the new axis)."""
    if len(tensors) == 1 and tensors[0].shape[dim] == size:
        return tensors[0].unsqueeze(0)
    out = []
    for tensor in tensors:
        if tensor.shape[dim] == size:  # nothing to pad (the usual case: equal agent counts)
            out.append(tensor)
            continue
        shape = list(tensor.shape)
        shape[dim] = size - shape[dim]
        out.append(torch.cat([tensor, tensor.new_full(shape, fill)], dim=dim))
    return torch.stack(out)


def _batched_lanes(
    streams: Sequence[StreamingHPNet],
) -> tuple[dict[str, torch.Tensor], torch.Tensor, tuple]:
    """The streams' maps as one lane batch ``[B, M]`` (``M`` the most lanes, padded lanes
    masked out; only the keys :meth:`prediction.HPNet.context` reads), their lane embeddings
    ``[B, M, D]`` and lane sources (per stage, keys and values ``[B, M, H, d]``)."""
    if len(streams) == 1:
        (stream,) = streams
        return stream._lane, stream._lane_embedding, stream._lane_sources
    lanes = max(stream._lane["mask"].shape[1] for stream in streams)

    def stack(tensors: Sequence[torch.Tensor], fill: float = 0) -> torch.Tensor:
        return _padded([t[0] for t in tensors], 0, lanes, fill)

    lane = {key: stack([s._lane[key] for s in streams]) for key in ("position", "heading")}
    lane["mask"] = stack([s._lane["mask"] for s in streams], fill=False)
    embedding = stack([s._lane_embedding for s in streams])
    sources = tuple(
        tuple(stack([s._lane_sources[stage][i] for s in streams]) for i in range(2))
        for stage in range(2)
    )
    return lane, embedding, sources


@torch.inference_mode()
def step_streams(
    streams: Sequence[StreamingHPNet], frames: Sequence[StreamFrame]
) -> list[StreamOutput]:
    """Advance each of several streams of one model by its own frame, in one model call.

    The streams keep their own maps, slots, times and origins: their frames are padded to the
    most agents and their maps to the most lanes (padded agents invalid, padded lanes masked
    out), source steps counted relative to now (``-W .. 0``), and each stream's past is read
    from its own buffers. Each stream's forecast equals its :meth:`StreamingHPNet.step` alone
    to float rounding (batched matmuls may round differently); one stream gives exactly that.

    Args:
        streams: ``B`` distinct streams of the same model, each with a map set.
        frames: ``B`` frames, ``frames[b]`` for ``streams[b]``, each with at least one agent.

    Returns:
        ``B`` forecasts, in the order of ``streams``.

    Raises:
        ValueError: no stream, counts that differ, a stream given twice, streams of different
            models, or a frame :meth:`StreamingHPNet.step` refuses.
    """
    if not streams or len(streams) != len(frames):
        raise ValueError(
            f"step_streams: expected one frame per stream and at least one stream, got "
            f"{len(streams)} streams and {len(frames)} frames"
        )
    if len({id(stream) for stream in streams}) != len(streams):
        raise ValueError("step_streams: a stream is given twice")
    model = streams[0].model
    if any(stream.model is not model for stream in streams):
        raise ValueError("step_streams: the streams must share one model")
    if model.training:  # eval() walks every module: only when needed
        model.eval()
    checked = [stream._frame_tensors(frame) for stream, frame in zip(streams, frames, strict=True)]
    inputs = [  # only once every frame is checked: a refused batch changes no stream
        stream._step_input(frame, *tensors)
        for stream, frame, tensors in zip(streams, frames, checked, strict=True)
    ]
    agents = max(len(step.slots) for step in inputs)
    track = {
        name: _padded([step.track[name] for step in inputs], 1, agents) for name in inputs[0].track
    }  # [B, W + 1, N, ...]
    track.update(
        {
            name: _padded([step.static[name] for step in inputs], 0, agents)
            for name in inputs[0].static
        }
    )  # [B, N]
    window = streams[0].window
    times = torch.arange(-window, 1)  # each stream's own steps t - W .. t: only lags are read
    memory = _RingMemory(streams, inputs)
    lane, lane_embedding, lane_sources = _batched_lanes(streams)
    context = model.context(track, times, 1, lane, lane_embedding, lane_sources)
    out = model.decode(context, memory)
    for stream, step, recorded in zip(streams, inputs, memory.recorded, strict=True):
        stream._store(step.current, recorded, step.slots)
        stream.time += 1
    return [
        stream._output(step, out, b)
        for b, (stream, step) in enumerate(zip(streams, inputs, strict=True))
    ]
