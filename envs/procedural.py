"""Procedural lanelet2 maps: a four-way intersection, a roundabout and a highway merge.

Each builder returns a :class:`lanelet2.core.LaneletMap` in local metres (right-hand traffic,
x east, y north), with ids numbered from 1 in creation order, so a given set of parameters
always gives the same map. Lanelets that follow each other share their end points, and
neighbouring lanes in one direction share their bound, which is how lanelet2's routing graph
finds successors and neighbours. Dashed lines allow lane changes, solid ones do not; bounds
inside a junction are ``virtual``.

:func:`write_osm` writes a map as ``.osm`` (lat/lon through the same UTM projection that
:func:`envs.maps.load_lane_graph` uses), and :func:`procedural_lane_graph` builds the
:class:`~envs.lanegraph.LaneGraph` of one of the three kinds directly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import lanelet2
import numpy as np
from lanelet2.core import AttributeMap, Lanelet, LaneletMap, LineString3d, Point3d

from envs.lanegraph import LaneGraph
from envs.maps import lane_graph_from_lanelet_map, projector

LANE_WIDTH = 3.5
"""Default lane width, metres."""

_SOLID = {"type": "line_thin", "subtype": "solid"}
_DASHED = {"type": "line_thin", "subtype": "dashed"}
_CENTRE = {"type": "line_thin", "subtype": "solid_solid"}
_BORDER = {"type": "road_border"}
_VIRTUAL = {"type": "virtual"}


class _Builder:
    """Creates lanelet2 primitives with consecutive ids and collects the lanelets."""

    def __init__(self, subtype: str, location: str) -> None:
        self._next_id = 1
        self._attrs = {
            "type": "lanelet",
            "subtype": subtype,
            "location": location,
            "one_way": "yes",
            "region": "de",
        }
        self.map = LaneletMap()

    def _id(self) -> int:
        self._next_id += 1
        return self._next_id - 1

    def points(self, xy: np.ndarray) -> list[Point3d]:
        """New points at ``xy`` ``[P, 2]`` metres."""
        return [Point3d(self._id(), float(x), float(y), 0.0) for x, y in xy]

    def line(self, points: list[Point3d], kind: dict[str, str]) -> LineString3d:
        """A line string through ``points`` with the attributes ``kind``."""
        return LineString3d(self._id(), points, AttributeMap(kind))

    def lanelet(self, left: LineString3d, right: LineString3d) -> Lanelet:
        """A lanelet between two bounds (both in driving direction), added to the map."""
        lanelet = Lanelet(self._id(), left, right, AttributeMap(self._attrs))
        self.map.add(lanelet)
        return lanelet


def _rot(angle: float) -> np.ndarray:
    """``[2, 2]`` rotation matrix by ``angle`` radians."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _segment(a: np.ndarray, b: np.ndarray, spacing: float) -> np.ndarray:
    """``[P, 2]`` points from ``a`` to ``b`` at most ``spacing`` metres apart."""
    n = max(2, math.ceil(float(np.hypot(*(b - a))) / spacing) + 1)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def _hermite(p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, n: int) -> np.ndarray:
    """``[n, 2]`` points of a cubic Hermite curve from ``p0`` (heading ``h0``) to ``p1``.

    Tangent magnitudes equal the chord length, which gives a smooth, near-circular curve for
    turns up to about 90 degrees.
    """
    chord = float(np.hypot(*(p1 - p0)))
    t0 = chord * np.array([math.cos(h0), math.sin(h0)])
    t1 = chord * np.array([math.cos(h1), math.sin(h1)])
    s = np.linspace(0.0, 1.0, n)[:, None]
    return (
        (2 * s**3 - 3 * s**2 + 1) * p0
        + (s**3 - 2 * s**2 + s) * t0
        + (-2 * s**3 + 3 * s**2) * p1
        + (s**3 - s**2) * t1
    )


def _arc(centre: np.ndarray, radius: float, a0: float, a1: float, spacing: float) -> np.ndarray:
    """``[P, 2]`` points on a circle from angle ``a0`` to ``a1`` (radians), ~``spacing`` apart."""
    n = max(2, math.ceil(abs(a1 - a0) * radius / spacing) + 1)
    a = np.linspace(a0, a1, n)
    return centre + radius * np.stack([np.cos(a), np.sin(a)], axis=-1)


def _check_positive(**params: float) -> None:
    for name, value in params.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(
                f"procedural map parameter {name} must be a positive number, got {value!r}"
            )


def four_way_intersection(
    *,
    lane_width: float = LANE_WIDTH,
    arm_length: float = 60.0,
    corner_radius: float = 6.0,
    spacing: float = 2.0,
) -> LaneletMap:
    """A signal-free four-way intersection, two lanes each way on every arm.

    The junction is centred at the origin with arms towards east, north, west and south.
    Each arm has two incoming and two outgoing lanes (dashed between lanes of one direction,
    a double solid centre line). Through the junction: both incoming lanes go straight on,
    the inner (left) lane also turns left and the outer (right) lane also turns right, each
    into the lane of the same position, i.e. 16 junction lanelets with ``virtual`` bounds.

    Args:
        lane_width: metres.
        arm_length: length of each arm outside the junction, metres.
        corner_radius: radius of the right-turn kerb, metres; the junction spans
            ``±(2 * lane_width + corner_radius)`` metres.
        spacing: largest distance between consecutive points of straight bounds, metres.
    """
    _check_positive(
        lane_width=lane_width, arm_length=arm_length, corner_radius=corner_radius, spacing=spacing
    )
    b = _Builder("road", "urban")
    w, h = lane_width, 2 * lane_width + corner_radius
    offsets = (2, 1, 0, -1, -2)  # lateral offsets (in lane widths) of an arm's lines
    kinds = {2: _BORDER, 1: _DASHED, 0: _CENTRE, -1: _DASHED, -2: _BORDER}
    arms = []  # per arm: incoming lanelets (inner, outer), outgoing lanelets (inner, outer)
    for arm in range(4):
        rot = _rot(arm * math.pi / 2)
        lines = {}
        for k in offsets:
            local = _segment(np.array([h, k * w]), np.array([h + arm_length, k * w]), spacing)
            lines[k] = b.line(b.points(local @ rot.T), kinds[k])
        # Outgoing lanes run outwards, right of the centre line; incoming lanes inwards.
        outgoing = [b.lanelet(lines[-k], lines[-k - 1]) for k in (0, 1)]
        incoming = [b.lanelet(lines[k].invert(), lines[k + 1].invert()) for k in (0, 1)]
        arms.append((incoming, outgoing))

    def connect(src: Lanelet, dst: Lanelet) -> None:
        heading0 = _end_heading(src)
        heading1 = _start_heading(dst)
        bounds = []
        for a, c in ((src.leftBound, dst.leftBound), (src.rightBound, dst.rightBound)):
            p0, p1 = a[len(a) - 1], c[0]
            xy = _turn(np.array([p0.x, p0.y]), heading0, np.array([p1.x, p1.y]), heading1, spacing)
            bounds.append(b.line([p0, *b.points(xy[1:-1]), p1], _VIRTUAL))
        b.lanelet(*bounds)

    for arm in range(4):
        incoming = arms[arm][0]
        straight, left, right = (arm + 2) % 4, (arm + 3) % 4, (arm + 1) % 4
        for k in (0, 1):
            connect(incoming[k], arms[straight][1][k])
        connect(incoming[0], arms[left][1][0])
        connect(incoming[1], arms[right][1][1])
    return b.map


def _start_heading(lanelet: Lanelet) -> float:
    c = lanelet.centerline
    return math.atan2(c[1].y - c[0].y, c[1].x - c[0].x)


def _end_heading(lanelet: Lanelet) -> float:
    c = lanelet.centerline
    n = len(c)
    return math.atan2(c[n - 1].y - c[n - 2].y, c[n - 1].x - c[n - 2].x)


def _turn(p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, spacing: float) -> np.ndarray:
    """``[P, 2]`` points from ``p0`` to ``p1``: straight when ``h0 == h1``, else a circular
    arc about the crossing of the two points' normals (the radius blends linearly between
    the two points' distances from it)."""
    turn = math.remainder(h1 - h0, 2 * math.pi)
    if abs(turn) < 1e-9:
        return _segment(p0, p1, spacing)
    n0 = np.array([-math.sin(h0), math.cos(h0)])
    n1 = np.array([-math.sin(h1), math.cos(h1)])
    # p0 + s * n0 == p1 + t * n1
    s, _ = np.linalg.solve(np.stack([n0, -n1], axis=1), p1 - p0)
    centre = p0 + s * n0
    r0, r1 = float(np.hypot(*(p0 - centre))), float(np.hypot(*(p1 - centre)))
    a0 = math.atan2(*(p0 - centre)[::-1])
    n = max(3, math.ceil(abs(turn) * max(r0, r1) / spacing) + 1)
    u = np.linspace(0.0, 1.0, n)
    angle = a0 + u * turn
    radius = r0 + u * (r1 - r0)
    return centre + radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def roundabout(
    *,
    lane_width: float = LANE_WIDTH,
    radius: float = 20.0,
    arm_length: float = 50.0,
    flare: float = 12.0,
    junction_angle: float = 25.0,
    spacing: float = 2.0,
) -> LaneletMap:
    """A single-lane roundabout with four two-way arms (east, north, west, south).

    Traffic circulates anticlockwise. The ring is cut into 8 lanelets at the points where
    each arm's exit leaves it (``junction_angle`` degrees before the arm) and its entry
    joins it (``junction_angle`` degrees after); curved entry and exit lanelets link the
    ring to the straight arm lanes, which start ``flare`` metres outside the ring.

    Args:
        lane_width: metres (ring and arms).
        radius: outer radius of the ring, metres (the inner one is ``radius - lane_width``).
        arm_length: length of the straight arm lanes, metres.
        flare: distance from the ring's outer edge to the start of the straight arms, metres.
        junction_angle: angle between an arm's axis and its entry / exit points, degrees.
        spacing: largest distance between consecutive points, metres.
    """
    _check_positive(
        lane_width=lane_width,
        radius=radius,
        arm_length=arm_length,
        flare=flare,
        junction_angle=junction_angle,
        spacing=spacing,
    )
    if radius <= lane_width or junction_angle >= 45.0:
        raise ValueError("roundabout: need radius > lane_width and junction_angle < 45 degrees")
    b = _Builder("road", "urban")
    w, beta = lane_width, math.radians(junction_angle)
    inner, outer = radius - w, radius
    origin = np.zeros(2)
    # Ring cross-sections, anticlockwise: exit of arm 0, entry of arm 0, exit of arm 1, ...
    cuts = [arm * math.pi / 2 + sign * beta for arm in range(4) for sign in (-1, 1)]
    # (inner, outer) ring points of each cross-section, shared by the lanelets meeting there.
    sections = [
        tuple(b.points(np.array([[r * math.cos(a), r * math.sin(a)]]))[0] for r in (inner, outer))
        for a in cuts
    ]
    for i, a0 in enumerate(cuts):
        a1 = cuts[(i + 1) % 8] + (2 * math.pi if i == 7 else 0.0)
        (l0, r0), (l1, r1) = sections[i], sections[(i + 1) % 8]
        left = _arc(origin, inner, a0, a1, spacing)
        right = _arc(origin, outer, a0, a1, spacing)
        b.lanelet(
            b.line([l0, *b.points(left[1:-1]), l1], _VIRTUAL),
            b.line([r0, *b.points(right[1:-1]), r1], _SOLID),
        )
    start = outer + flare
    for arm in range(4):
        rot = _rot(arm * math.pi / 2)
        axis = arm * math.pi / 2
        lines = {
            k: b.line(
                b.points(
                    _segment(
                        np.array([start, k * w]), np.array([start + arm_length, k * w]), spacing
                    )
                    @ rot.T
                ),
                _CENTRE if k == 0 else _BORDER,
            )
            for k in (-1, 0, 1)
        }
        outgoing = b.lanelet(lines[0], lines[-1])
        incoming = b.lanelet(lines[0].invert(), lines[1].invert())
        # Exit: from the ring cross-section at axis - beta onto the outgoing lane.
        exit_heading = axis - beta + math.pi / 2
        _link(
            b,
            sections[2 * arm],
            exit_heading,
            (outgoing.leftBound[0], outgoing.rightBound[0]),
            axis,
        )
        # Entry: from the incoming lane onto the ring cross-section at axis + beta.
        entry_heading = axis + beta + math.pi / 2
        n = len(incoming.leftBound)
        _link(
            b,
            (incoming.leftBound[n - 1], incoming.rightBound[n - 1]),
            axis + math.pi,
            sections[2 * arm + 1],
            entry_heading,
        )
    return b.map


def _link(
    b: _Builder,
    start: tuple[Point3d, Point3d],
    h0: float,
    end: tuple[Point3d, Point3d],
    h1: float,
    n: int = 10,
) -> None:
    """A lanelet from the cross-section ``start`` (left, right points, heading ``h0``) to
    ``end`` (heading ``h1``) with Hermite-curve bounds; its bounds are ``virtual`` on the
    left and road borders on the right."""
    lines = []
    for p0, p1, kind in ((start[0], end[0], _VIRTUAL), (start[1], end[1], _BORDER)):
        xy = _hermite(np.array([p0.x, p0.y]), h0, np.array([p1.x, p1.y]), h1, n)
        lines.append(b.line([p0, *b.points(xy[1:-1]), p1], kind))
    b.lanelet(*lines)


def highway_merge(
    *,
    lane_width: float = LANE_WIDTH,
    upstream_length: float = 150.0,
    merge_length: float = 120.0,
    taper_length: float = 60.0,
    downstream_length: float = 150.0,
    ramp_length: float = 100.0,
    ramp_angle: float = 12.0,
    spacing: float = 5.0,
) -> LaneletMap:
    """A two-lane one-way highway (towards +x) with an on-ramp merging from the right.

    Along x the highway is cut into four sections: upstream, the acceleration lane beside
    it (entered from the ramp, dashed line to the right highway lane), the taper where the
    acceleration lane's lanelet swerves into the right lane and merges with it (both end on
    the same cross-section, so both are predecessors of the downstream right lane), and
    downstream. The ramp curves in from below at ``ramp_angle`` degrees. Lanelets have
    subtype ``highway``.

    Args:
        lane_width: metres.
        upstream_length, merge_length, taper_length, downstream_length: section lengths,
            metres.
        ramp_length: straight-line distance covered by the ramp along x, metres.
        ramp_angle: angle at which the ramp starts, degrees (0 to 45).
        spacing: largest distance between consecutive points of straight bounds, metres.
    """
    _check_positive(
        lane_width=lane_width,
        upstream_length=upstream_length,
        merge_length=merge_length,
        taper_length=taper_length,
        downstream_length=downstream_length,
        ramp_length=ramp_length,
        ramp_angle=ramp_angle,
        spacing=spacing,
    )
    if ramp_angle >= 45.0:
        raise ValueError(f"highway_merge: ramp_angle must be below 45 degrees, got {ramp_angle}")
    b = _Builder("highway", "nonurban")
    w = lane_width
    xs = np.cumsum([0.0, upstream_length, merge_length, taper_length, downstream_length])
    # Highway lines at y = 2w (left border), w (lane divider), 0 (right edge), per section;
    # consecutive sections share their end points.
    ends = {y: b.points(np.array([[x, y] for x in xs])) for y in (2 * w, w, 0.0)}
    kinds = {2 * w: _BORDER, w: _DASHED, 0.0: _BORDER}
    sections = []
    for i in range(4):
        lines = {}
        for y, pts in ends.items():
            kind = _DASHED if (y == 0.0 and i == 1) else kinds[y]
            mid = _segment(np.array([xs[i], y]), np.array([xs[i + 1], y]), spacing)[1:-1]
            lines[y] = b.line([pts[i], *b.points(mid), pts[i + 1]], kind)
        sections.append((b.lanelet(lines[2 * w], lines[w]), b.lanelet(lines[w], lines[0.0])))
    lane1_merge_right = sections[1][1].rightBound
    # Acceleration lane beside section 1, sharing the right lane's (dashed) right bound.
    accel_right = b.line(
        b.points(_segment(np.array([xs[1], -w]), np.array([xs[2], -w]), spacing)), _BORDER
    )
    b.lanelet(lane1_merge_right, accel_right)
    # Taper: from the acceleration lane's end onto the downstream right lane's start.
    n = len(accel_right)
    taper_left = _segment(np.array([xs[2], 0.0]), np.array([xs[3], w]), spacing)[1:-1]
    taper_right = _segment(np.array([xs[2], -w]), np.array([xs[3], 0.0]), spacing)[1:-1]
    b.lanelet(
        b.line(
            [lane1_merge_right[len(lane1_merge_right) - 1], *b.points(taper_left), ends[w][3]],
            _VIRTUAL,
        ),
        b.line([accel_right[n - 1], *b.points(taper_right), ends[0.0][3]], _BORDER),
    )
    # Ramp: curves from below into the acceleration lane's start.
    alpha = math.radians(ramp_angle)
    rise = ramp_length * math.tan(alpha) / 2
    left_start = np.array([xs[1] - ramp_length, -rise])
    # The right bound starts one lane width off the left one, square to the ramp's heading.
    right_start = left_start + w * np.array([math.sin(alpha), -math.cos(alpha)])
    ramp = []
    for end, start in ((lane1_merge_right[0], left_start), (accel_right[0], right_start)):
        xy = _hermite(
            start,
            alpha,
            np.array([end.x, end.y]),
            0.0,
            max(3, math.ceil(ramp_length / spacing) + 1),
        )
        ramp.append(b.line([*b.points(xy[:-1]), end], _BORDER))
    b.lanelet(*ramp)
    return b.map


BUILDERS: dict[str, Callable[..., LaneletMap]] = {
    "intersection": four_way_intersection,
    "roundabout": roundabout,
    "merge": highway_merge,
}
"""Procedural map kinds and their builders."""


def procedural_lane_graph(kind: str, **params: float) -> LaneGraph:
    """The :class:`LaneGraph` of a procedural map, named ``kind``.

    Args:
        kind: ``"intersection"``, ``"roundabout"`` or ``"merge"``.
        params: keyword parameters of the builder (see :data:`BUILDERS`).
    """
    if kind not in BUILDERS:
        raise ValueError(
            f"unknown procedural map kind {kind!r}; expected one of {sorted(BUILDERS)}"
        )
    return lane_graph_from_lanelet_map(BUILDERS[kind](**params), kind)


def write_osm(lanelet_map: LaneletMap, path: str | Path) -> None:
    """Write a map in local metres as a lanelet2 ``.osm`` file (lat/lon, UTM at origin 0, 0).

    lanelet2 writes degrees with 11 decimals (about 1.1 µm), so coordinates read back with
    :func:`envs.maps.load_lane_graph` agree to within 1e-6 m.

    Raises:
        ValueError: the path does not end in ``.osm`` or lanelet2 reports writer errors.
    """
    path = Path(path)
    if path.suffix != ".osm":
        raise ValueError(f"write_osm: {path} must end in .osm")
    errors = lanelet2.io.writeRobust(str(path), lanelet_map, projector())
    if errors:
        raise ValueError(f"write_osm: lanelet2 could not write {path}: {errors[0]}")
