"""Dense driving paths: polylines resampled at a fixed arc-length spacing, stacked and padded.

Every vehicle of the simulator drives along one path (its route through the lane graph, or, for
logged vehicles of a recording, its own logged trajectory). Resampling every path at the same
spacing ``DS`` makes "the point at arc length s" an index computation, so projection, lookahead
and interpolation are vectorised gathers over all vehicles at once.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from envs.lanegraph import LaneGraph

DS = 0.5
"""Arc-length spacing of path points, metres."""


def nearest_point(s: np.ndarray, last_point: np.ndarray) -> np.ndarray:
    """``[N]`` int, the index of the path point nearest arc length ``s`` (``[N]`` metres, never
    negative: no clip below) on paths whose last point has index ``last_point`` (``[N]``)."""
    return np.minimum(np.rint(s / DS).astype(np.int64), last_point)


def segment_lengths(points: np.ndarray) -> np.ndarray:
    """``[P - 1]`` metres between consecutive points of a ``[P, 2]`` polyline."""
    return np.linalg.norm(np.diff(points, axis=0), axis=-1)


def resample_polyline(points: np.ndarray, spacing: float = DS) -> np.ndarray:
    """Resample a polyline at equal arc-length steps.

    Args:
        points: ``[P, 2]`` metres, at least one point; repeated points are dropped.
        spacing: metres between output points.

    Returns:
        ``[Q, 2]`` points from the first to (within ``spacing`` of) the last, ``Q >= 2``.
    """
    points = np.asarray(points, dtype=np.float64)
    seg = segment_lengths(points)
    keep = seg > 1e-9
    if not keep.all():
        points = points[np.concatenate([[True], keep])]
        seg = segment_lengths(points)
    if len(points) < 2:
        raise ValueError(f"a path needs two distinct points, got {len(points)}")
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    samples = np.arange(0.0, arc[-1] + 1e-9, spacing)
    if len(samples) < 2:
        samples = np.array([0.0, arc[-1]])
    out = np.empty((len(samples), 2))
    out[:, 0] = np.interp(samples, arc, points[:, 0])
    out[:, 1] = np.interp(samples, arc, points[:, 1])
    return out


CURVATURE_LENGTH = 4.0
"""Metres over which :func:`path_curvature` averages the heading change: two vertices of the
procedural maps' polylines (every 2 m), whose turn sits at the vertices."""


def path_curvature(heading: np.ndarray, num_points: np.ndarray, length: float) -> np.ndarray:
    """``[R, P]`` 1/m, the mean curvature over ``length`` metres centred on each point.

    A polyline turns only at its vertices, so the heading change between neighbouring points
    ``DS`` apart reads a circle drawn with vertices every 2 m as a chain of kinks: a ring of
    radius 18 m as one of radius 4.5 m (which slowed the roundabout's traffic to 2.5 m/s).
    Averaged over ``length`` (clipped to each path's ends) the same ring reads 18 m.

    Args:
        heading: ``[R, P]`` radians, the direction of the segment leaving each point.
        num_points: ``[R]`` real points per path (the padding after them is not read).
        length: metres, > 0.
    """
    if length <= 0.0:
        raise ValueError(f"path_curvature: length must be > 0 metres, got {length}")
    half = max(1, round(length / (2.0 * DS)))
    k = np.arange(heading.shape[1])
    last = np.maximum(np.asarray(num_points) - 2, 0)[:, None]  # the last real segment
    ahead = np.minimum(k + half, last)
    behind = np.minimum(np.maximum(k - half, 0), last)
    turned = np.unwrap(heading, axis=1)
    change = np.take_along_axis(turned, ahead, 1) - np.take_along_axis(turned, behind, 1)
    span = np.maximum(ahead - behind, 1) * DS
    return np.abs(change) / span


def _window_max(x: np.ndarray, w: int) -> np.ndarray:
    """``[R, N - w + 1]`` the maximum of every ``w`` consecutive values along the rows of ``x``
    (``[R, N]``), from maxima over power-of-two windows (overlapping windows do not change a
    maximum)."""
    m, size = x, 1
    while 2 * size <= w:
        m = np.maximum(m[:, :-size], m[:, size:])
        size *= 2
    n = x.shape[1] - w + 1
    return np.maximum(m[:, :n], m[:, w - size : w - size + n])


@functools.lru_cache(maxsize=64)
def _row_starts(rows: int, width: int) -> np.ndarray:
    """``[rows]`` flat index of the first element of each row of a ``[rows, width]`` array
    (cached; read-only)."""
    out = width * np.arange(rows)
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=8)
def _window(start: int, stop: int) -> np.ndarray:
    """``[1, W]`` point offsets ``start .. stop - 1`` (cached; read-only)."""
    out = np.arange(start, stop)[None, :]
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class PathSet:
    """``R`` paths padded to ``P`` points.

    Attributes:
        points: ``[R, P, 2]`` metres, point ``k`` at arc length ``k * DS``; padded by repeating
            the last point.
        heading: ``[R, P]`` radians, direction of the segment leaving each point (the last
            segment's direction for the last point and the padding).
        curvature_speed: ``[R, P]`` m/s, the speed that keeps lateral acceleration under the
            limit given to :meth:`from_polylines` over the next ``lookahead`` metres.
        square_norm: ``[R, P]`` m², squared distance of each point from the origin.
        segment: ``[R, P, 2]`` metres, point ``k + 1`` minus point ``k`` (zero at the last).
        num_points: ``[R]`` int, real points per path.
        last_segment: ``[R]`` int, index of each path's last segment, ``max(num_points - 2, 0)``.
        last_point: ``[R]`` int, index of each path's last point, ``num_points - 1``.
        flat_segment: ``[4, R * P]`` the points' ``x``, ``y`` and their segments' ``x``, ``y``
            (metres), component by component, point ``k`` of path ``r`` at ``r * P + k``.
        flat_direction: ``[4, R * P]`` the points' ``x``, ``y`` (metres) and the cosine and sine
            of their ``heading``, laid out as ``flat_segment``.
        flat_minus_two_points: ``[R * P, 2]`` metres, ``-2 * points``.
        flat_square_norm, flat_heading, flat_curvature_speed: ``[R * P]`` views of those tables.
        length: ``[R]`` metres, ``(num_points - 1) * DS``.
        lanelets: per path the lanelet ids it was built from (empty for logged paths).

    The flat tables serve the simulator's gathers: one index ``r * P + k`` per sample (numpy's
    ``take``) costs a fraction of indexing with a path and a point array, and component-major
    rows keep the arithmetic on contiguous arrays.
    """

    points: np.ndarray
    heading: np.ndarray
    curvature_speed: np.ndarray
    square_norm: np.ndarray
    segment: np.ndarray
    num_points: np.ndarray
    last_segment: np.ndarray
    last_point: np.ndarray
    flat_segment: np.ndarray
    flat_direction: np.ndarray
    flat_minus_two_points: np.ndarray
    flat_square_norm: np.ndarray
    flat_heading: np.ndarray
    flat_curvature_speed: np.ndarray
    length: np.ndarray
    lanelets: tuple[tuple[int, ...], ...]

    @property
    def num_paths(self) -> int:
        return int(self.points.shape[0])

    @property
    def stride(self) -> int:
        """``P``: the flat index of point ``k`` of path ``r`` is ``r * P + k``."""
        return int(self.points.shape[1])

    @classmethod
    def from_polylines(
        cls,
        polylines: list[np.ndarray],
        lanelets: list[tuple[int, ...]] | None = None,
        lateral_accel: float = 2.5,
        lookahead: float = 20.0,
        curvature_length: float = CURVATURE_LENGTH,
    ) -> PathSet:
        """Build from polylines (each ``[P_i, 2]`` metres); ``lateral_accel`` in m/s²; the
        curvature is the heading change over ``curvature_length`` metres centred on each point
        (:func:`path_curvature`)."""
        dense = [resample_polyline(p) for p in polylines]
        num = np.array([len(d) for d in dense])
        width = int(num.max())
        points = np.stack(
            [np.concatenate([d, np.repeat(d[-1:], width - len(d), 0)]) for d in dense]
        )
        diff = np.diff(points, axis=1)
        heading = np.arctan2(diff[..., 1], diff[..., 0])
        # padding repeats points: give them the last real segment's heading
        last = np.clip(num - 2, 0, None)
        idx = np.minimum(np.arange(width - 1)[None, :], last[:, None])
        heading = np.take_along_axis(heading, idx, axis=1)
        heading = np.concatenate([heading, heading[:, -1:]], axis=1)
        kappa = path_curvature(heading, num, curvature_length)
        window = max(1, round(lookahead / DS))
        padded = np.concatenate([kappa, np.zeros((len(dense), window))], axis=1)
        ahead = _window_max(padded, window)[:, :width]
        curvature_speed = np.sqrt(lateral_accel / np.maximum(ahead, 1e-6))
        segment = np.concatenate(
            [points[:, 1:] - points[:, :-1], np.zeros((len(dense), 1, 2))], axis=1
        )
        square_norm = (points * points).sum(-1)
        xy = points.reshape(-1, 2).T
        return cls(
            points=points,
            heading=heading,
            curvature_speed=curvature_speed,
            square_norm=square_norm,
            segment=segment,
            num_points=num,
            last_segment=np.maximum(num - 2, 0),
            last_point=num - 1,
            flat_segment=np.ascontiguousarray(np.concatenate([xy, segment.reshape(-1, 2).T])),
            flat_direction=np.ascontiguousarray(
                np.concatenate([xy, np.cos(heading).reshape(1, -1), np.sin(heading).reshape(1, -1)])
            ),
            flat_minus_two_points=(-2.0 * points).reshape(-1, 2),
            flat_square_norm=square_norm.reshape(-1),
            flat_heading=heading.reshape(-1),
            flat_curvature_speed=curvature_speed.reshape(-1),
            length=(num - 1) * DS,
            lanelets=tuple(lanelets) if lanelets is not None else tuple(() for _ in dense),
        )

    def interpolate(self, path: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position ``[N, 2]`` and heading ``[N]`` at arc lengths ``s`` ``[N]`` (clipped to the
        path)."""
        return self.interpolate_flat(
            path * self.stride, self.length[path], self.last_segment[path], s
        )

    def interpolate_flat(
        self, base: np.ndarray, length: np.ndarray, last_segment: np.ndarray, s: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`interpolate` given each path's flat index ``base = path * stride``, its
        ``length`` (metres) and ``last_segment`` (``[N]`` each), for callers that keep them.
        The positions are a transposed view of a ``[2, N]`` array."""
        xy, flat = self.sample(base, length, last_segment, s)
        return xy.T, self.flat_heading.take(flat)

    def sample(
        self, base: np.ndarray, length: np.ndarray, last_segment: np.ndarray, s: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The points at arc lengths ``s`` (any shape ``S``, metres; clipped to
        ``[0, length]``), linearly between the path points either side::

            k = min(floor(s / DS), last_segment),  point = points[k] + (s / DS - k) segment[k]

        Args:
            base: the paths' flat index ``path * stride``, int, broadcast against ``s``.
            length: metres, the paths' lengths, broadcast against ``s``.
            last_segment: int, the paths' last segment index, broadcast against ``s``.
            s: ``[*S]`` metres.

        Returns:
            ``(xy [2, *S], flat [*S])``: the points' ``x`` and ``y`` (metres), and the flat index
            ``base + k`` of the segment each lies on (for lookups in the other flat tables).
        """
        # min/max: np.clip's Python wrapper is slower (docs/envs.md, Speed)
        s = np.minimum(np.maximum(s, 0.0), length)
        k = np.minimum((s / DS).astype(np.int64), last_segment)
        frac = (s - k * DS) / DS
        flat = base + k
        g = self.flat_segment.take(flat, axis=1)  # [4, *S]: point k, segment to k + 1
        return g[:2] + g[2:] * frac, flat

    def project(
        self,
        path: np.ndarray,
        position: np.ndarray,
        s_guess: np.ndarray,
        behind: float = 4.0,
        ahead: float = 16.0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Project positions onto their paths, searching near a previous arc length.

        Args:
            path: ``[N]`` path indices.
            position: ``[N, 2]`` metres.
            s_guess: ``[N]`` metres, the previous arc length; the search spans
                ``[s_guess - behind, s_guess + ahead]``.

        Returns:
            ``(s [N], lateral [N])``: arc length in metres and signed lateral offset in metres
            (positive to the left of the path).
        """
        return self.project_flat(
            path * self.stride, self.last_segment[path], position, s_guess, behind, ahead
        )

    def project_flat(
        self,
        base: np.ndarray,
        last_segment: np.ndarray,
        position: np.ndarray,
        s_guess: np.ndarray,
        behind: float = 4.0,
        ahead: float = 16.0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`project` given each path's flat index ``base = path * stride`` and its
        ``last_segment`` (``[N]`` int each), for callers that keep them."""
        offsets = _window(-int(behind / DS), int(ahead / DS) + 1)
        centre = np.rint(s_guess / DS).astype(np.int64)
        # [N, W], clipped to the path (not np.clip: see sample)
        idx = np.minimum(np.maximum(centre[:, None] + offsets, 0), last_segment[:, None])
        flat = base[:, None] + idx  # [N, W]
        g = self.flat_segment.take(flat, axis=1)  # [4, N, W]: points x, y, segments x, y
        seg = g[2:]
        r = position.T[:, :, None] - g[:2]  # [2, N, W] from each point to the position
        rs = r * seg
        t = np.minimum(np.maximum((rs[0] + rs[1]) / (DS * DS), 0.0), 1.0)  # |segment| = DS
        o = r - seg * t  # from the nearest point of each segment
        o *= o
        dist = np.sqrt(o[0] + o[1])
        best = dist.argmin(axis=1)
        b = best + _row_starts(len(base), offsets.shape[1])  # [N] into the [N, W] arrays
        s = (idx.take(b) + t.take(b)) * DS
        rb, sb = r.reshape(2, -1).take(b, axis=1), seg.reshape(2, -1).take(b, axis=1)  # [2, N]
        lateral = np.sign(sb[0] * rb[1] - sb[1] * rb[0]) * dist.take(b)
        return s, lateral


def lane_routes(graph: LaneGraph, max_lanelets: int = 30) -> list[tuple[int, ...]]:
    """All simple vehicle routes from an entry lanelet (no predecessor) to an exit (no successor).

    Args:
        graph: the map.
        max_lanelets: routes longer than this are cut there.

    Returns:
        Routes as tuples of lanelet ids, in a deterministic order.
    """
    lanelets = graph.lanelets
    usable = set(graph.vehicle_ids if graph.vehicle_ids is not None else lanelets)
    entries = graph.entry_lanelets()
    routes: list[tuple[int, ...]] = []
    stack: list[tuple[int, ...]] = [(e,) for e in reversed(entries)]
    while stack:
        route = stack.pop()
        succ = [s for s in lanelets[route[-1]].successors if s in usable and s not in route]
        if not succ or len(route) >= max_lanelets:
            routes.append(route)
            continue
        stack.extend((*route, s) for s in reversed(succ))
    return routes


def route_polyline(graph: LaneGraph, route: tuple[int, ...]) -> np.ndarray:
    """The centerlines of a lanelet route joined into one ``[P, 2]`` polyline (metres)."""
    parts = [graph.lanelets[route[0]].centerline]
    parts += [graph.lanelets[i].centerline[1:] for i in route[1:]]
    return np.concatenate(parts, axis=0)


def path_set_from_graph(graph: LaneGraph, **kwargs: float) -> PathSet:
    """A :class:`PathSet` of every entry-to-exit route of ``graph`` (see :func:`lane_routes`)."""
    routes = lane_routes(graph)
    if not routes:
        raise ValueError(f"map {graph.name!r} has no entry-to-exit lanelet route")
    return PathSet.from_polylines([route_polyline(graph, r) for r in routes], routes, **kwargs)
