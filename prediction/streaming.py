"""Exact streaming inference: HPNet fed one frame at a time (the paper's "serial processing").

:class:`StreamingHPNet` keeps, per agent track, ring buffers of the last ``W = max(I1, I2)``
steps: positions, headings, validity, and for each stage the projected keys / values of the
temporal attention (agent embeddings) and of every Historical Prediction attention layer
(prediction embeddings). A step then runs the model for the current step only, reading the past
from the buffers; since everything in HPNet is causal, the result equals the batched forward's
last-step output on the same frames. Buffers are ``[W + 1, C, ...]`` (steps ``t - W .. t``)
with ``C`` slots, one per track seen in the last ``W`` steps, so memory stays bounded on
arbitrarily long streams. The streams of one model keep their buffers in one
:class:`prediction.stream_store.StreamStore` (each owning some of its slots), so a step of many
streams writes and reads them all at once.

Frames are in map metres; internally the stream works in a frame translated by ``origin`` (the
mean lane midpoint unless given), as the scene batch does.

:func:`step_streams` advances several streams of one model (each its own map, tracks and time)
by a frame each in one model call; :meth:`StreamingHPNet.step` is that call for one stream.
"""

from __future__ import annotations

import operator
import weakref
from collections.abc import Hashable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict

from envs.lanegraph import LaneGraph
from envs.scene import Scene
from prediction.data import lane_table
from prediction.model import HPNet
from prediction.stream_store import PADDING_SLOT, RingRows, StreamStore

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
    """One stream's part of a step.

    Attributes:
        track_ids: the frame's ``N`` track ids.
        arrays: the frame's agents, internal frame: ``position`` ``[N, 2]`` metres,
            ``velocity`` ``[N, 2]`` m/s, ``heading`` ``[N]`` radians (float32); ``length``,
            ``width`` ``[N]`` metres (float32), ``type`` ``[N]`` int64.
        slots: the ``N`` tracks' store slots.
        absent: the store slots of the stream's tracks that are not in the frame.
    """

    track_ids: tuple[Hashable, ...]
    arrays: dict[str, np.ndarray]
    slots: list[int]
    absent: list[int]


_FRAME_FIELDS = (
    ("position", "position", np.float64, (2,)),
    ("velocity", "velocity", np.float32, (2,)),
    ("heading", "heading", np.float32, ()),
    ("length", "length", np.float32, ()),
    ("width", "width", np.float32, ()),
    ("type", "agent_type", np.int64, ()),
)
"""What a step reads of a :class:`StreamFrame`: its name in the model's track tensors, the
frame's attribute, the dtype it is read as and its trailing shape per agent."""

_TRACK_STATE = ("position", "velocity", "heading", "valid")
"""The track tensors cached per step (the others are per agent: length, width, type)."""


def _as_array(value: np.ndarray | torch.Tensor, dtype: type) -> np.ndarray:
    if torch.is_tensor(value):
        value = value.detach().cpu().numpy()
    return np.asarray(value, dtype=dtype)


class _RingMemory:
    """The :class:`prediction.model.SourceMemory` of one step of ``B`` streams of one store:
    writes what the step computed into each stream's ring row of now, then reads its agents'
    rows of steps ``t - W .. t`` (padded agents write and read the padding slot).

    Args:
        store: the streams' store.
        cells: ``[B, W + 1, N]`` int64 flat store cells (``row * C + slot``) of steps
            ``t - W .. t`` of each stream's agents (``t`` the stream's own time).
    """

    def __init__(self, store: StreamStore, cells: torch.Tensor) -> None:
        self.store = store
        self.cells = cells
        self.now = cells[:, -1].contiguous()  # [B, N]: the cells of step t

    def extend(
        self, name: str, key: torch.Tensor, value: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``key``/``value`` ``[B, 1, N, ..., H, d]`` -> ``[B, W + 1, N, ..., H, d]``."""
        key_rows, value_rows = self.extend_sources(name, key, value)
        return key_rows.gathered(), value_rows.gathered()

    def extend_sources(
        self, name: str, key: torch.Tensor, value: torch.Tensor
    ) -> tuple[RingRows, RingRows]:
        """:meth:`extend`, the window left in the ring buffers (``[B, W + 1, N, ..., H, d]``
        once gathered): the attention kernel reads it there."""
        buffers = self.store.buffer(name, key.shape[3:])
        for buffer, now in zip(buffers, (key, value), strict=True):
            StreamStore.scatter(buffer, self.now, now)
        return RingRows(buffers[0], self.cells), RingRows(buffers[1], self.cells)


class StreamingHPNet:
    """Feed HPNet one frame at a time; each step costs one time step's work.

    Call :meth:`set_map` once per stream (it also resets), then :meth:`step` per frame. The
    model is used in eval mode without gradients. The stream's caches live in ``store``, by
    default the one every stream of ``model`` shares (:meth:`StreamStore.of`): step a model's
    streams from one thread.

    Args:
        model: a trained :class:`prediction.HPNet`.
        store: where the caches live (a store of the model's window); None: the model's.
    """

    def __init__(self, model: HPNet, store: StreamStore | None = None) -> None:
        self.model = model
        cfg = model.config
        spans = [cfg.temporal_span] + ([cfg.hp_span] if cfg.use_hp_attention else [])
        self.window = max(spans)
        if store is not None and store.window != self.window:
            raise ValueError(
                f"StreamingHPNet: the store keeps {store.window} steps, the model needs "
                f"{self.window}"
            )
        self.store = StreamStore.of(model, self.window) if store is None else store
        self.origin: np.ndarray | None = None
        self._lane: dict[str, torch.Tensor] | None = None
        self._lane_embedding: torch.Tensor | None = None
        self._lane_sources: tuple | None = None
        self.time = 0
        self._slots: dict[Hashable, int] = {}  # cleared in place: the finaliser holds it
        self._last_seen: dict[int, int] = {}
        weakref.finalize(self, _release_slots, self.store, self._slots)

    # ------------------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget every agent (keeps the map): the next step is the stream's first."""
        self.time = 0
        self.store.release(self._slots.values())
        self._slots.clear()
        self._last_seen.clear()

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
        """Shapes of the stream's part of every cached tensor, ``[W + 1, S, ...]`` with ``S`` the
        slots it holds (empty while it holds none): for checking memory bounds. The store's
        whole tensors, every stream's slots and the free ones: ``self.store.sizes()``."""
        count = len(self._slots)
        if not count:
            return {}
        return {name: (size[0], count, *size[2:]) for name, size in self.store.sizes().items()}

    def cached(self) -> dict[Hashable, dict[str, torch.Tensor]]:
        """Per track of the stream, its cached rows ``[W + 1, ...]`` of every cached tensor, ring
        row ``r`` holding step ``t`` with ``t % (W + 1) == r`` (``track.valid`` says which rows are
        the track's past; the others hold whatever the slot held)."""
        out = {}
        for track, slot in self._slots.items():
            rows = {f"track.{name}": t[:, slot] for name, t in self.store.tracks.items()}
            for name, (key, value) in self.store.buffers.items():
                rows[f"{name}.key"], rows[f"{name}.value"] = key[:, slot], value[:, slot]
            out[track] = rows
        return out

    def _assign_slots(self, track_ids: Sequence[Hashable]) -> tuple[list[int], list[int]]:
        """Store slots of the frame's tracks (new tracks take free slots, stale ones are
        given back), and the slots of the stream's tracks not in the frame."""
        present = set(track_ids)
        stale = [
            track
            for track, slot in self._slots.items()
            if self.time - self._last_seen[slot] > self.window and track not in present
        ]
        released = [self._slots.pop(track) for track in stale]
        for slot in released:
            del self._last_seen[slot]
        self.store.release(released)
        new = [track for track in track_ids if track not in self._slots]
        self._slots.update(zip(new, self.store.allocate(len(new)), strict=True))
        slots = [self._slots[track] for track in track_ids]
        for slot in slots:
            self._last_seen[slot] = self.time
        absent = [slot for track, slot in self._slots.items() if track not in present]
        return slots, absent

    # ------------------------------------------------------------------------------ step
    def step(self, frame: StreamFrame) -> StreamOutput:
        """Advance one frame and return the current joint forecast (:func:`step_streams` of
        this stream alone).

        Raises:
            ValueError: no map set, a frame without agents, inconsistent array shapes, or
                duplicate track ids.
        """
        return step_streams([self], [frame])[0]

    def _frame_arrays(self, frame: StreamFrame) -> dict[str, np.ndarray]:
        """``frame`` checked, as the arrays of :attr:`_StepInput.arrays`."""
        if self._lane is None or self.origin is None:
            raise ValueError("StreamingHPNet.step: call set_map(...) first")
        count = len(frame.track_ids)
        if count == 0:
            raise ValueError("StreamingHPNet.step: the frame has no agent (track_ids is empty)")
        arrays = {}
        for name, attribute, dtype, trailing in _FRAME_FIELDS:
            value = _as_array(getattr(frame, attribute), dtype).reshape(-1, *trailing)
            if value.shape[0] != count:
                raise ValueError(
                    f"StreamingHPNet.step: {name} has {value.shape[0]} rows, track_ids has {count}"
                )
            arrays[name] = value
        arrays["position"] = (arrays["position"] - self.origin).astype(np.float32)
        if len(set(frame.track_ids)) != count:
            raise ValueError(f"StreamingHPNet.step: duplicate track ids in {list(frame.track_ids)}")
        return arrays

    def _step_input(self, frame: StreamFrame, arrays: dict[str, np.ndarray]) -> _StepInput:
        """Give the frame's tracks their store slots."""
        slots, absent = self._assign_slots(list(frame.track_ids))
        return _StepInput(tuple(frame.track_ids), arrays, slots, absent)


def _padded(tensors: Sequence[torch.Tensor], size: int, fill: float = 0) -> torch.Tensor:
    """``tensors`` padded with ``fill`` to ``size`` along dim 0, stacked on a new axis 0."""
    out = []
    for tensor in tensors:
        if tensor.shape[0] == size:  # nothing to pad (the usual case: one map for every stream)
            out.append(tensor)
            continue
        extra = tensor.new_full((size - tensor.shape[0], *tensor.shape[1:]), fill)
        out.append(torch.cat([tensor, extra]))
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
    store = streams[0].store
    maps = tuple(stream._lane_embedding for stream in streams)  # a new tensor per set_map
    last = store.lane_batch
    if last is not None and len(last[0]) == len(maps) and all(map(operator.is_, last[0], maps)):
        return last[1]  # the same streams on the same maps as last step
    lanes = max(stream._lane["mask"].shape[1] for stream in streams)

    def stack(tensors: Sequence[torch.Tensor], fill: float = 0) -> torch.Tensor:
        return _padded([t[0] for t in tensors], lanes, fill)

    lane = {key: stack([s._lane[key] for s in streams]) for key in ("position", "heading")}
    lane["mask"] = stack([s._lane["mask"] for s in streams], fill=False)
    embedding = stack([s._lane_embedding for s in streams])
    sources = tuple(
        tuple(stack([s._lane_sources[stage][i] for s in streams]) for i in range(2))
        for stage in range(2)
    )
    store.lane_batch = (maps, (lane, embedding, sources))
    return lane, embedding, sources


@torch.inference_mode()
def step_streams(
    streams: Sequence[StreamingHPNet], frames: Sequence[StreamFrame]
) -> list[StreamOutput]:
    """Advance each of several streams of one model by its own frame, in one model call.

    The streams keep their own maps, slots, times and origins: their frames are padded to the
    most agents and their maps to the most lanes (padded agents invalid, padded lanes masked
    out), source steps counted relative to now (``-W .. 0``), and each stream's past is read
    from its own slots and ring rows of the store they share (one scatter and one gather per
    cached tensor for all of them). Each stream's forecast equals its
    :meth:`StreamingHPNet.step` alone to float rounding (batched matmuls may round
    differently); one stream gives exactly that.

    Args:
        streams: ``B`` distinct streams of the same model, each with a map set.
        frames: ``B`` frames, ``frames[b]`` for ``streams[b]``, each with at least one agent.

    Returns:
        ``B`` forecasts, in the order of ``streams``.

    Raises:
        ValueError: no stream, counts that differ, a stream given twice, streams of different
            models or stores, or a frame :meth:`StreamingHPNet.step` refuses.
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
    store = streams[0].store
    if any(stream.store is not store for stream in streams):
        raise ValueError("step_streams: the streams must share one store")
    checked = [stream._frame_arrays(frame) for stream, frame in zip(streams, frames, strict=True)]
    inputs = [  # only once every frame is checked: a refused batch changes no stream
        stream._step_input(frame, arrays)
        for stream, frame, arrays in zip(streams, frames, checked, strict=True)
    ]
    track = _batched_frames(inputs)  # [B, N, ...]
    memory = _RingMemory(store, _cells(streams, inputs, track["valid"].shape[1]))
    for name in _TRACK_STATE:  # now into each stream's ring row, then its window
        buffer = store.track(name, track[name])
        StreamStore.scatter(buffer, memory.now, track[name])
        track[name] = StreamStore.gather(buffer, memory.cells)  # [B, W + 1, N, ...]
    _mark_absent(store, streams, inputs)
    window = streams[0].window
    times = torch.arange(-window, 1)  # each stream's own steps t - W .. t: only lags are read
    lane, lane_embedding, lane_sources = _batched_lanes(streams)
    context = model.context(track, times, 1, lane, lane_embedding, lane_sources)
    out = model.decode(context, memory)
    for stream in streams:
        stream.time += 1
    return _outputs(streams, inputs, out)


def _batched_frames(inputs: Sequence[_StepInput]) -> dict[str, torch.Tensor]:
    """The streams' frames as track tensors ``[B, N, ...]`` (:meth:`HPNet.context`'s keys, ``N``
    the most agents; padded agents zero and not valid)."""
    counts = np.array([len(step.track_ids) for step in inputs])
    agents = int(counts.max())
    track = {}
    for name, array in inputs[0].arrays.items():
        batch = np.zeros((len(inputs), agents, *array.shape[1:]), dtype=array.dtype)
        for b, step in enumerate(inputs):
            batch[b, : counts[b]] = step.arrays[name]
        track[name] = torch.from_numpy(batch)
    track["valid"] = torch.from_numpy(np.arange(agents) < counts[:, None])
    return track


def _outputs(
    streams: Sequence[StreamingHPNet], inputs: Sequence[_StepInput], out: TensorDict
) -> list[StreamOutput]:
    """The model's output as each stream's forecast (padded agents dropped), map metres."""
    origins = torch.from_numpy(np.stack([stream.origin for stream in streams]))
    origins = origins[:, None, None, None]  # [B, 1, 1, 1, 2]
    trajectory = out["trajectory"][:, 0].double() + origins  # [B, K, N, F, 2]
    proposal = out["proposal"][:, 0].double() + origins
    logits = out["logits"][:, 0]  # [B, K] joint, [B, N, K] marginal
    probs = torch.softmax(logits, dim=-1)
    outputs = []
    for b, step in enumerate(inputs):
        count = len(step.track_ids)
        scene_logits, scene_probs = logits[b], probs[b]
        if scene_logits.dim() == 2:  # marginal
            scene_logits, scene_probs = scene_logits[:count], scene_probs[:count]
        outputs.append(
            StreamOutput(
                track_ids=step.track_ids,
                trajectory=trajectory[b, :, :count],
                proposal=proposal[b, :, :count],
                logits=scene_logits,
                probs=scene_probs,
            )
        )
    return outputs


def _release_slots(store: StreamStore, slots: dict[Hashable, int]) -> None:
    """Give a collected stream's slots back to its store."""
    store.release(slots.values())


def _cells(
    streams: Sequence[StreamingHPNet], inputs: Sequence[_StepInput], agents: int
) -> torch.Tensor:
    """``[B, W + 1, N]`` flat store cells (``row * C + slot``) of each stream's steps
    ``t - W .. t`` (step ``s`` in ring row ``s % (W + 1)``), for its agents then the padding
    slot."""
    store = streams[0].store
    slots = np.full((len(inputs), agents), PADDING_SLOT, dtype=np.int64)
    for b, step in enumerate(inputs):
        slots[b, : len(step.slots)] = step.slots
    times = np.array([stream.time for stream in streams], dtype=np.int64)
    rows = (times[:, None] + np.arange(-store.window, 1)) % store.rows  # [B, W + 1]
    return torch.from_numpy(rows[:, :, None] * store.capacity + slots[:, None, :])


def _mark_absent(
    store: StreamStore, streams: Sequence[StreamingHPNet], inputs: Sequence[_StepInput]
) -> None:
    """Mark the ring row of now not valid for each stream's tracks that are not in its frame
    (they keep their slots a while)."""
    absent = [
        (stream.time % store.rows) * store.capacity + slot
        for stream, step in zip(streams, inputs, strict=True)
        for slot in step.absent
    ]
    if absent:
        store.tracks["valid"].view(-1).index_fill_(0, torch.tensor(absent), False)
