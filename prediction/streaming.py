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


class _RingMemory:
    """The stream's :class:`prediction.model.SourceMemory` for one step: prepends the cached
    past ``W`` steps of the current agents' slots, and records what the step computed."""

    def __init__(self, stream: StreamingHPNet, rows: torch.Tensor, slots: torch.Tensor) -> None:
        self.stream = stream
        # rows of the flattened [W * C, ...] buffers: steps t-W .. t-1 of each current slot
        self.index = (rows[:, None] * stream.capacity + slots[None, :]).flatten()
        self.recorded: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}

    def extend(
        self, name: str, key: torch.Tensor, value: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``key``/``value`` ``[1, 1, N, ..., H, d]`` -> ``[1, W + 1, N, ..., H, d]``."""
        self.recorded[name] = (key[0, 0], value[0, 0])
        buffers = self.stream._buffer(name, key.shape[3:])
        if buffers is None:
            return key, value
        window = self.stream.window
        out = []
        for buffer, now in zip(buffers, (key, value), strict=True):
            full = now.new_empty((1, window + 1, *now.shape[2:]))
            # gather the past straight into place (no concatenation copy)
            torch.index_select(
                buffer.flatten(0, 1), 0, self.index, out=full[0, :window].flatten(0, 1)
            )
            full[0, window] = now[0, 0]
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
        if len(set(track_ids)) != len(track_ids):
            raise ValueError(f"StreamingHPNet.step: duplicate track ids in {list(track_ids)}")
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
    @torch.inference_mode()
    def step(self, frame: StreamFrame) -> StreamOutput:
        """Advance one frame and return the current joint forecast.

        Raises:
            ValueError: no map set, inconsistent array shapes, or duplicate track ids.
        """
        if self._lane is None or self.origin is None:
            raise ValueError("StreamingHPNet.step: call set_map(...) first")
        if self.model.training:  # eval() walks every module: only when needed
            self.model.eval()
        count = len(frame.track_ids)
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
        slots = self._assign_slots(list(frame.track_ids))
        window = self.window
        steps = torch.arange(self.time - window, self.time)  # [W]
        rows = torch.remainder(steps, max(window, 1))
        track: dict[str, torch.Tensor] = dict(static)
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
            track[name] = value.unsqueeze(0)  # [1, W + 1, N, ...]
        track = {
            name: value.unsqueeze(0) if name in static else value for name, value in track.items()
        }
        times = torch.arange(self.time - window, self.time + 1)
        memory = _RingMemory(self, rows, slots)
        context = self.model.context(
            track, times, 1, self._lane, self._lane_embedding, self._lane_sources
        )
        out = self.model.decode(context, memory)
        self._store(current, memory.recorded, slots)
        self.time += 1

        origin = torch.from_numpy(self.origin)
        logits = out["logits"][0, 0]
        return StreamOutput(
            track_ids=tuple(frame.track_ids),
            trajectory=out["trajectory"][0, 0].double() + origin,
            proposal=out["proposal"][0, 0].double() + origin,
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
