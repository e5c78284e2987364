"""The ring buffers of every stream of one model in one set of tensors.

A :class:`StreamStore` holds, for the steps ``t - W .. t`` (``W + 1`` ring rows, step ``s`` in
row ``s % (W + 1)``) and ``C`` track slots, what :class:`prediction.streaming.StreamingHPNet`
caches: each track's state (``tracks``: position, velocity, heading, validity) and each
attention's projected keys and values (``buffers``), all ``[W + 1, C, ...]``. Every stream of a
model owns some of the slots, so one step of many streams writes every stream's present with
one scatter per cached tensor into the row of now (which held step ``t - W - 1``, no longer
read) and reads its window ``t - W .. t`` with one gather, however many streams there are (or
leaves it in place, :class:`RingRows`, for the attention kernel to read through its cells).

Slot 0 belongs to no stream: the padded agents of a batch read and write it, and since they
write only "not valid" there, it never reads as valid. A slot's rows are marked not valid when
a stream takes it, so a track never sees another's past.
"""

from __future__ import annotations

import weakref
from collections.abc import Iterable
from dataclasses import dataclass

import torch

PADDING_SLOT = 0
"""The slot padded agents read and write (never valid)."""


@dataclass(frozen=True, eq=False)
class RingRows:
    """The rows of a ring buffer at some of its cells, not gathered: what an attention of a
    streamed step reads of its past. :func:`prediction.native_attention.attend` reads them
    where they lie; anything else takes :meth:`gathered`.

    Attributes:
        buffer: a :class:`StreamStore` ring buffer ``[W + 1, C, ...]``.
        cells: int64 flat cells ``row * C + slot`` ``[*cells]``.
    """

    buffer: torch.Tensor
    cells: torch.Tensor

    @property
    def shape(self) -> tuple[int, ...]:
        """The shape of :meth:`gathered`: ``[*cells, ...]``."""
        return (*self.cells.shape, *self.buffer.shape[2:])

    def gathered(self) -> torch.Tensor:
        """The rows as one tensor ``[*cells, ...]`` (:meth:`StreamStore.gather`)."""
        return StreamStore.gather(self.buffer, self.cells)


Operand = torch.Tensor | RingRows
"""A source key or value of an attention: a tensor, or ring-buffer rows read through their
cells."""

_STORES: weakref.WeakKeyDictionary[torch.nn.Module, StreamStore] = weakref.WeakKeyDictionary()


class StreamStore:
    """Ring buffers ``[W + 1, C, ...]`` shared by the streams of one model.

    Args:
        window: ``W``, the past steps read besides now.
    """

    def __init__(self, window: int) -> None:
        self.window = window
        self.capacity = PADDING_SLOT + 1
        self.free: list[int] = []
        self.tracks: dict[str, torch.Tensor] = {}
        self.buffers: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        self.lane_batch: tuple | None = None
        """The lane batch of the last step of several of the streams, with the lane embeddings
        it was built from (:func:`prediction.streaming._batched_lanes` reuses it while the
        same streams step on the same maps)."""

    @property
    def rows(self) -> int:
        """Ring rows, ``W + 1``: steps ``t - W .. t``."""
        return self.window + 1

    @classmethod
    def of(cls, model: torch.nn.Module, window: int) -> StreamStore:
        """The store every stream of ``model`` shares unless given its own (created with
        ``window``, the model's, on first use; dropped with the model)."""
        if model not in _STORES:
            _STORES[model] = cls(window)
        return _STORES[model]

    def sizes(self) -> dict[str, tuple[int, ...]]:
        """Shapes of every cached tensor (``[W + 1, C, ...]``): for checking memory bounds."""
        sizes = {f"track.{name}": tuple(t.shape) for name, t in self.tracks.items()}
        for name, (key, value) in self.buffers.items():
            sizes[f"{name}.key"], sizes[f"{name}.value"] = tuple(key.shape), tuple(value.shape)
        return sizes

    # ------------------------------------------------------------------------------ slots
    def allocate(self, count: int) -> list[int]:
        """``count`` free slots (the lowest first, the store grown when too few are free),
        their rows marked not valid."""
        if count > len(self.free):
            needed = self.capacity + count - len(self.free)
            self._grow(max(2 * self.capacity, needed, 8))
        self.free.sort(reverse=True)
        slots = [self.free.pop() for _ in range(count)]
        if slots and "valid" in self.tracks:
            self.tracks["valid"][:, slots] = False
        return slots

    def release(self, slots: Iterable[int]) -> None:
        """Give ``slots`` back (their rows are cleared when they are taken again)."""
        self.free.extend(slots)

    def _grow(self, capacity: int) -> None:
        """Enlarge every slot axis to ``capacity`` (new slots free, their rows zero)."""

        def pad(t: torch.Tensor) -> torch.Tensor:
            extra = t.new_zeros((t.shape[0], capacity - t.shape[1], *t.shape[2:]))
            return torch.cat([t, extra], dim=1)

        self.tracks = {name: pad(t) for name, t in self.tracks.items()}
        self.buffers = {name: (pad(k), pad(v)) for name, (k, v) in self.buffers.items()}
        self.free.extend(range(self.capacity, capacity))
        self.capacity = capacity

    # ------------------------------------------------------------------------------ tensors
    def track(self, name: str, like: torch.Tensor) -> torch.Tensor:
        """The ring buffer ``[W + 1, C, *like.shape[2:]]`` of track quantity ``name`` (created
        with ``like``'s dtype, zeros, on first use; ``like`` ``[B, N, ...]``)."""
        if name not in self.tracks:
            self.tracks[name] = like.new_zeros((self.rows, self.capacity, *like.shape[2:]))
        return self.tracks[name]

    def buffer(self, name: str, shape: torch.Size) -> tuple[torch.Tensor, torch.Tensor]:
        """The key and value ring buffers ``[W + 1, C, *shape]`` of one attention (float32
        zeros on first use)."""
        if name not in self.buffers:
            zeros = torch.zeros(self.rows, self.capacity, *shape)
            self.buffers[name] = (zeros, zeros.clone())
        return self.buffers[name]

    @staticmethod
    def gather(buffer: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
        """Rows of a ``[W + 1, C, ...]`` buffer at flat cells ``row * C + slot`` (any shape),
        ``[*cells.shape, ...]``."""
        rows = buffer.flatten(0, 1).index_select(0, cells.reshape(-1))
        return rows.view(*cells.shape, *buffer.shape[2:])

    @staticmethod
    def scatter(buffer: torch.Tensor, cells: torch.Tensor, values: torch.Tensor) -> None:
        """Write ``values`` ``[*cells.shape, ...]`` into a ``[W + 1, C, ...]`` buffer at flat cells
        ``row * C + slot`` (cells given twice, padding only, keep either value)."""
        rows = values.reshape(-1, *buffer.shape[2:])
        buffer.flatten(0, 1).index_copy_(0, cells.reshape(-1), rows)
