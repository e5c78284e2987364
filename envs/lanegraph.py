"""Lane maps as the rest of the project sees them: lanelets with geometry and relations.

A :class:`LaneGraph` is built by :mod:`envs.maps` from a lanelet2 map (a real INTERACTION map
or a procedural one). Geometry is in metres, in the dataset's local frame.

Besides its data, a :class:`LaneGraph` answers the queries the simulator asks every step
(drivable area, nearest lanelet to a pose, projection onto a centerline, routes). The arrays
those queries need are built once per graph, on first use, and cached on the (frozen) graph.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from functools import cached_property

import numpy as np

HEADING_WEIGHT = 2.0
"""Metres of centerline distance that one radian of heading difference costs in
:meth:`LaneGraph.nearest_lanelet` (so a lanelet crossing at 90 degrees must be about 3 m
closer than an aligned one to win)."""

_CONTAINS_CHUNK = 4096
"""Points tested per block in :meth:`LaneGraph.contains` (bounds the temporary arrays)."""

_NEAREST_BLOCK = 8192
"""Elements (poses x segments) per block in :meth:`LaneGraph.nearest_lanelets`: blocks of
64 kB temporaries were about 1.5 times faster than one large block in
``benchmarks/maps.py``-style timings on the 2-core machine."""


@dataclass(frozen=True, eq=False)
class Lanelet:
    """One lanelet.

    Attributes:
        id: the lanelet2 id.
        centerline: ``[P, 2]`` float64 metres, from the lanelet's start to its end.
        left_bound: ``[L, 2]`` float64 metres, in driving direction.
        right_bound: ``[R, 2]`` float64 metres, in driving direction.
        length: centerline length in metres.
        type: the lanelet2 ``type`` attribute (``"lanelet"``).
        subtype: the lanelet2 ``subtype`` attribute (``"road"``, ``"highway"``, ``"crosswalk"``...).
        successors: ids of lanelets that follow this one (routing graph for vehicles).
        predecessors: ids of lanelets this one follows.
        left: id of the left neighbour (lane change possible or adjacent), or None.
        right: id of the right neighbour, or None.
    """

    id: int
    centerline: np.ndarray
    left_bound: np.ndarray
    right_bound: np.ndarray
    length: float
    type: str
    subtype: str
    successors: tuple[int, ...]
    predecessors: tuple[int, ...]
    left: int | None
    right: int | None


@dataclass(frozen=True)
class _Segments:
    """Centerline segments of the drivable lanelets, flattened over lanelets.

    Attributes:
        start: ``[S, 2]`` segment start points, metres.
        delta: ``[S, 2]`` segment vectors (end - start), metres.
        inv_length_sq: ``[S]`` 1 / squared length, 1/m² (0 for zero-length segments).
        heading: ``[S]`` segment directions, radians in [-pi, pi].
        blocked: ``[S]`` +inf for zero-length segments (never chosen), else 0.
        lanelet: ``[S]`` index into ``LaneGraph._drivable_ids``.
    """

    start: np.ndarray
    delta: np.ndarray
    inv_length_sq: np.ndarray
    heading: np.ndarray
    blocked: np.ndarray
    lanelet: np.ndarray


@dataclass(frozen=True)
class _Polygons:
    """Drivable lanelet polygons (left bound + reversed right bound) as flat edge lists.

    Attributes:
        edge_a: ``[E, 2]`` edge start points, metres.
        edge_b: ``[E, 2]`` edge end points, metres.
        offsets: ``[Q + 1]`` polygon ``q`` owns edges ``offsets[q]:offsets[q + 1]``.
        bbox: ``[Q, 4]`` ``(x_min, y_min, x_max, y_max)`` per polygon, metres.
    """

    edge_a: np.ndarray
    edge_b: np.ndarray
    offsets: np.ndarray
    bbox: np.ndarray


@dataclass(frozen=True, eq=False)
class LaneGraph:
    """A map: lanelets by id, in the file's order.

    Attributes:
        name: the map's name (file stem, e.g. ``"DR_USA_Intersection_EP0"``).
        lanelets: lanelet id -> :class:`Lanelet`.
        vehicle_ids: ids of the lanelets vehicles may use (lanelet2's traffic rules for
            vehicles), in the order of ``lanelets``; None means every lanelet. The drivable
            area, nearest lanelet, entries and exits only consider these.
    """

    name: str
    lanelets: dict[int, Lanelet]
    vehicle_ids: tuple[int, ...] | None = None

    # ------------------------------------------------------------------ comparison

    def differences(self, other: LaneGraph, atol: float = 1e-6) -> list[str]:
        """What differs between two graphs: ids, order, attributes, relations, geometry.

        Names are not compared. Geometry (bounds, centerlines, lengths) agrees when every
        coordinate is within ``atol`` metres.

        Returns:
            One line per difference; empty when the graphs are the same.
        """
        diffs: list[str] = []
        if list(self.lanelets) != list(other.lanelets):
            return [f"lanelet ids differ: {list(self.lanelets)} vs {list(other.lanelets)}"]
        if self._drivable_ids != other._drivable_ids:
            diffs.append("vehicle lanelets differ")
        for lid, a in self.lanelets.items():
            b = other.lanelets[lid]
            for name in ("type", "subtype", "successors", "predecessors", "left", "right"):
                if getattr(a, name) != getattr(b, name):
                    diffs.append(
                        f"lanelet {lid}: {name} {getattr(a, name)!r} vs {getattr(b, name)!r}"
                    )
            for name in ("centerline", "left_bound", "right_bound"):
                pa, pb = getattr(a, name), getattr(b, name)
                if pa.shape != pb.shape:
                    diffs.append(f"lanelet {lid}: {name} shape {pa.shape} vs {pb.shape}")
                elif not np.allclose(pa, pb, rtol=0.0, atol=atol):
                    err = float(np.abs(pa - pb).max())
                    diffs.append(f"lanelet {lid}: {name} differs by up to {err:.3g} m")
            if abs(a.length - b.length) > 2 * atol * max(len(a.centerline), 1):
                diffs.append(f"lanelet {lid}: length {a.length} vs {b.length}")
        return diffs

    # ------------------------------------------------------------------ relations

    def entry_lanelets(self) -> list[int]:
        """Vehicle lanelets without predecessor (where traffic enters the map), in map order."""
        return [i for i in self._drivable_ids if not self.lanelets[i].predecessors]

    def exit_lanelets(self) -> list[int]:
        """Vehicle lanelets without successor (where traffic leaves the map), in map order."""
        return [i for i in self._drivable_ids if not self.lanelets[i].successors]

    def route(self, start_id: int, goal_id: int) -> list[int] | None:
        """Shortest sequence of lanelets from ``start_id`` to ``goal_id`` along successors.

        The cost of a route is the summed centerline length of its lanelets (lane changes are
        not taken). ``route(a, a)`` is ``[a]``.

        Returns:
            Lanelet ids from start to goal, both included; None when the goal is unreachable.

        Raises:
            ValueError: an id is not a lanelet of this map.
        """
        for lid in (start_id, goal_id):
            if lid not in self.lanelets:
                raise ValueError(f"map {self.name!r}: no lanelet with id {lid}")
        best = {start_id: self.lanelets[start_id].length}
        parent: dict[int, int] = {}
        queue = [(best[start_id], start_id)]
        while queue:
            cost, lid = heapq.heappop(queue)
            if lid == goal_id:
                path = [lid]
                while path[-1] != start_id:
                    path.append(parent[path[-1]])
                return path[::-1]
            if cost > best[lid]:
                continue
            for nxt in self.lanelets[lid].successors:
                new = cost + self.lanelets[nxt].length
                if new < best.get(nxt, np.inf):
                    best[nxt] = new
                    parent[nxt] = lid
                    heapq.heappush(queue, (new, nxt))
        return None

    # ------------------------------------------------------------------ geometry queries

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether points lie in the drivable area (union of the vehicle lanelets' polygons).

        Args:
            points: ``[..., 2]`` metres.

        Returns:
            ``[...]`` bool. Points exactly on a boundary may fall either way.
        """
        pts = np.asarray(points, dtype=np.float64)
        if pts.shape[-1:] != (2,):
            raise ValueError(f"contains: points must have shape [..., 2], got {pts.shape}")
        flat = pts.reshape(-1, 2)
        inside = np.zeros(len(flat), dtype=bool)
        polys = self._polygons
        for lo in range(0, len(flat), _CONTAINS_CHUNK):
            inside[lo : lo + _CONTAINS_CHUNK] = _inside_any(flat[lo : lo + _CONTAINS_CHUNK], polys)
        return inside.reshape(pts.shape[:-1])

    def nearest_lanelet(self, position: np.ndarray, heading: float | None = None) -> int:
        """The vehicle lanelet nearest to a pose.

        Without ``heading``: the lanelet whose centerline is closest to ``position``. With it:
        the lanelet minimising ``distance + HEADING_WEIGHT * |heading difference|`` over its
        centerline segments, which picks the lanelet the vehicle drives along where lanelets
        overlap (intersections, merges).

        Args:
            position: ``[2]`` metres.
            heading: radians in the map frame, or None.
        """
        p = _as_point(position, "nearest_lanelet")
        headings = None if heading is None else np.array([float(heading)])
        return int(self.nearest_lanelets(p[None], headings)[0])

    def nearest_lanelets(
        self, positions: np.ndarray, headings: np.ndarray | None = None
    ) -> np.ndarray:
        """:meth:`nearest_lanelet` for many poses at once.

        Args:
            positions: ``[N, 2]`` metres.
            headings: ``[N]`` radians, or None.

        Returns:
            ``[N]`` int64 lanelet ids.
        """
        pos = np.asarray(positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 2 or not np.isfinite(pos).all():
            raise ValueError(
                f"nearest_lanelets: positions must be [N, 2] finite metres, got shape {pos.shape}"
            )
        head = None
        if headings is not None:
            head = np.asarray(headings, dtype=np.float64)
            if head.shape != (len(pos),) or not np.isfinite(head).all():
                raise ValueError(
                    f"nearest_lanelets: headings must be [{len(pos)}] finite "
                    f"radians, got shape {head.shape}"
                )
        seg = self._segments
        ids = np.asarray(self._drivable_ids, dtype=np.int64)
        out = np.empty(len(pos), dtype=np.int64)
        rows = max(1, _NEAREST_BLOCK // len(seg.lanelet))
        for lo in range(0, len(pos), rows):
            p = pos[lo : lo + rows]
            score = _distance_to_segments(p, seg) + seg.blocked
            if head is not None:
                wrapped = np.angle(np.exp(1j * head[lo : lo + rows]))  # [-pi, pi]
                turn = np.abs(wrapped[:, None] - seg.heading[None, :])  # [0, 2 pi]
                score += HEADING_WEIGHT * np.minimum(turn, 2 * np.pi - turn)
            out[lo : lo + rows] = ids[seg.lanelet[np.argmin(score, axis=1)]]
        return out

    def project(self, position: np.ndarray, lanelet_id: int) -> tuple[float, float]:
        """Frenet coordinates of a point on a lanelet's centerline.

        The point is projected onto the nearest centerline segment; before the first and past
        the last point the end segments are extended, so arc lengths there are negative or
        exceed the length, and progress stays continuous.

        Args:
            position: ``[2]`` metres.
            lanelet_id: a lanelet of this map.

        Returns:
            ``(s, d)``: arc length along the centerline from its start, and signed lateral
            offset (left of the driving direction positive), both in metres.
        """
        if lanelet_id not in self.lanelets:
            raise ValueError(f"map {self.name!r}: no lanelet with id {lanelet_id}")
        p = _as_point(position, "project")
        line = self.lanelets[lanelet_id].centerline
        start, delta = line[:-1], np.diff(line, axis=0)
        length = np.hypot(delta[:, 0], delta[:, 1])
        keep = length > 0
        if not keep.any():
            off = p - line[0]
            return 0.0, float(np.hypot(off[0], off[1]))
        start, delta, length = start[keep], delta[keep], length[keep]
        arc = np.concatenate([[0.0], np.cumsum(length)[:-1]])
        first = np.zeros(len(start), dtype=bool)
        last = np.zeros(len(start), dtype=bool)
        first[0] = last[-1] = True
        t, lateral, dist = _project_on_segments(p, start, delta, length, first, last)
        k = int(np.argmin(dist))
        return float(arc[k] + t[k] * length[k]), float(lateral[k])

    # ------------------------------------------------------------------ caches

    @cached_property
    def _drivable_ids(self) -> tuple[int, ...]:
        if self.vehicle_ids is None:
            return tuple(self.lanelets)
        return tuple(self.vehicle_ids)

    @cached_property
    def _segments(self) -> _Segments:
        if not self._drivable_ids:
            raise ValueError(f"map {self.name!r} has no vehicle lanelets")
        lines = [self.lanelets[lid].centerline for lid in self._drivable_ids]
        start = np.concatenate([line[:-1] for line in lines])
        delta = np.concatenate([np.diff(line, axis=0) for line in lines])
        length_sq = (delta**2).sum(axis=1)
        empty = length_sq <= 0
        return _Segments(
            start=start,
            delta=delta,
            inv_length_sq=np.divide(1.0, length_sq, out=np.zeros_like(length_sq), where=~empty),
            heading=np.arctan2(delta[:, 1], delta[:, 0]),
            blocked=np.where(empty, np.inf, 0.0),
            lanelet=np.repeat(np.arange(len(lines)), [len(line) - 1 for line in lines]),
        )

    @cached_property
    def _polygons(self) -> _Polygons:
        rings = []
        for lid in self._drivable_ids:
            lane = self.lanelets[lid]
            rings.append(np.concatenate([lane.left_bound, lane.right_bound[::-1]]))
        counts = np.array([len(r) for r in rings], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)])
        edge_a = np.concatenate(rings) if rings else np.zeros((0, 2))
        edge_b = (
            np.concatenate([np.roll(r, -1, axis=0) for r in rings]) if rings else np.zeros((0, 2))
        )
        bbox = (
            np.array([[*r.min(axis=0), *r.max(axis=0)] for r in rings])
            if rings
            else np.zeros((0, 4))
        )
        return _Polygons(edge_a=edge_a, edge_b=edge_b, offsets=offsets, bbox=bbox)


def _as_point(position: np.ndarray, query: str) -> np.ndarray:
    p = np.asarray(position, dtype=np.float64)
    if p.shape != (2,) or not np.isfinite(p).all():
        raise ValueError(f"{query}: position must be 2 finite metres, got {position!r}")
    return p


def _distance_to_segments(p: np.ndarray, seg: _Segments) -> np.ndarray:
    """``[N, S]`` distances (metres) from points ``p`` ``[N, 2]`` to the segments ``seg``.

    Written with products, ``clip`` and ``sqrt`` only: ``hypot``, ``where`` and ``%`` cost
    20-60 times more per element with this numpy build.
    """
    off_x = p[:, None, 0] - seg.start[None, :, 0]
    off_y = p[:, None, 1] - seg.start[None, :, 1]
    t = (off_x * seg.delta[:, 0] + off_y * seg.delta[:, 1]) * seg.inv_length_sq
    np.clip(t, 0.0, 1.0, out=t)
    off_x -= t * seg.delta[:, 0]
    off_y -= t * seg.delta[:, 1]
    return np.sqrt(off_x * off_x + off_y * off_y)


def _project_on_segments(
    p: np.ndarray,
    start: np.ndarray,
    delta: np.ndarray,
    length: np.ndarray,
    open_start: np.ndarray,
    open_end: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project point ``p`` ``[2]`` onto ``S`` segments.

    Args:
        start, delta: ``[S, 2]`` segment starts and vectors, metres.
        length: ``[S]`` segment lengths, metres.
        open_start, open_end: ``[S]`` bool, extend the segment backwards / forwards as a ray.

    Returns:
        ``t`` ``[S]`` (fraction along the segment), ``lateral`` ``[S]`` (signed offset, left
        positive, metres) and ``dist`` ``[S]`` (distance to the possibly extended segment).
    """
    safe = np.where(length > 0, length, 1.0)
    off = p - start
    t = (off[:, 0] * delta[:, 0] + off[:, 1] * delta[:, 1]) / safe**2
    t = np.where(open_start, t, np.maximum(t, 0.0))
    t = np.where(open_end, t, np.minimum(t, 1.0))
    foot = start + t[:, None] * delta
    dist = np.hypot(p[0] - foot[:, 0], p[1] - foot[:, 1])
    cross = (delta[:, 0] * off[:, 1] - delta[:, 1] * off[:, 0]) / safe
    return t, np.where(cross >= 0, dist, -dist), dist


def _inside_any(pts: np.ndarray, polys: _Polygons) -> np.ndarray:
    """``[M]`` bool: whether each of ``pts`` ``[M, 2]`` lies inside at least one polygon.

    Candidate (point, polygon) pairs come from the polygons' bounding boxes; each pair is then
    decided by the even-odd rule with a ray towards +x.
    """
    bb = polys.bbox
    hit = (
        (pts[:, None, 0] >= bb[None, :, 0])
        & (pts[:, None, 0] <= bb[None, :, 2])
        & (pts[:, None, 1] >= bb[None, :, 1])
        & (pts[:, None, 1] <= bb[None, :, 3])
    )
    pair_pt, pair_poly = np.nonzero(hit)
    result = np.zeros(len(pts), dtype=bool)
    if len(pair_pt) == 0:
        return result
    counts = polys.offsets[pair_poly + 1] - polys.offsets[pair_poly]
    pair_of_edge = np.repeat(np.arange(len(pair_pt)), counts)
    first_edge = np.repeat(polys.offsets[pair_poly] - np.cumsum(counts) + counts, counts)
    edge = first_edge + np.arange(len(pair_of_edge))
    p = pts[pair_pt[pair_of_edge]]
    a, b = polys.edge_a[edge], polys.edge_b[edge]
    straddles = (a[:, 1] > p[:, 1]) != (b[:, 1] > p[:, 1])
    dy = np.where(straddles, b[:, 1] - a[:, 1], 1.0)
    x_cross = a[:, 0] + (p[:, 1] - a[:, 1]) * (b[:, 0] - a[:, 0]) / dy
    crossings = np.bincount(
        pair_of_edge, weights=straddles & (p[:, 0] < x_cross), minlength=len(pair_pt)
    )
    result[pair_pt[crossings % 2 == 1]] = True
    return result
