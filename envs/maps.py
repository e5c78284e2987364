"""Load lanelet2 maps (INTERACTION ``.osm`` / ``.osm_xy``, or procedural) into a LaneGraph.

``.osm`` files give lat/lon; they are projected with lanelet2's ``UtmProjector`` at origin
(0, 0), which yields the local metres the INTERACTION tracks use. ``.osm_xy`` files give local
x/y metres directly; lanelet2 cannot read them, so their nodes are turned into lat/lon with the
inverse of the same projection and the result is read by lanelet2 like an ``.osm`` file (the
round trip through lat/lon costs well under a micrometre).

Before lanelet2 sees a file, its XML is checked here (well-formed, numeric and finite
coordinates, every referenced node and way present, lanelets with one left and one right
bound), so that bad input raises :class:`~envs.errors.InteractionDataError` naming the file,
the element and what was expected, rather than a half-loaded map.
"""

from __future__ import annotations

import math
import re
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import lanelet2
import numpy as np
from lanelet2.core import BasicPoint3d, LaneletMap
from lanelet2.io import Origin
from lanelet2.projection import UtmProjector
from lanelet2.routing import RoutingGraph
from lanelet2.traffic_rules import Locations, Participants

from envs.errors import InteractionDataError
from envs.lanegraph import LaneGraph, Lanelet

MAP_SUFFIXES = (".osm", ".osm_xy")

COORDINATE_LIMIT = 1e5
"""Metres: map coordinates (``.osm_xy`` x/y, or ``.osm`` lat/lon once projected) must lie within
this distance of the origin on each axis, the range of the track files' x/y
(:data:`envs.tracks.VALUE_RANGES`); it keeps them finite and precise in float32."""

MAX_XML_DEPTH = 3
"""An OSM file nests at most ``<osm>`` > ``<node>``/``<way>``/``<relation>`` > ``<tag>``/``<nd>``/
``<member>``; deeper nesting is refused (it has no meaning and costs recursion)."""

CENTERLINE_MERGE = 1e-3
"""Metres (of arc length) below which vertices of a lanelet's two bounds share one centerline
point: far above coordinate rounding (1e-5 m in ``.osm_xy``, 1e-6 m in ``.osm``), far below
the spacing of real vertices."""


def projector() -> UtmProjector:
    """The projection between lat/lon and the dataset's local metres (UTM at origin (0, 0))."""
    return UtmProjector(Origin(0.0, 0.0))


def vehicle_traffic_rules() -> lanelet2.traffic_rules.TrafficRules:
    """lanelet2's German traffic rules for vehicles, used for the routing graph."""
    return lanelet2.traffic_rules.create(Locations.Germany, Participants.Vehicle)


def load_lane_graph(path: str | Path) -> LaneGraph:
    """Read a lanelet2 map file into a :class:`LaneGraph` named after the file's stem.

    Args:
        path: a ``.osm`` (lat/lon) or ``.osm_xy`` (local x/y metres) file.

    Raises:
        InteractionDataError: the file is missing, not XML, malformed as a lanelet2 map, or
            lanelet2 reports an error while loading it.
    """
    path = Path(path)
    if path.suffix not in MAP_SUFFIXES:
        raise InteractionDataError(path, f"expected a map file ending in {MAP_SUFFIXES}")
    doc = _read_osm_xml(path, xy=path.suffix == ".osm_xy")
    if path.suffix == ".osm_xy":
        _nodes_xy_to_latlon(doc.root)
        with tempfile.TemporaryDirectory() as tmp:
            osm = Path(tmp) / f"{path.stem}.osm"
            ET.ElementTree(doc.root).write(osm, encoding="utf-8", xml_declaration=True)
            lanelet_map = _load_with_lanelet2(osm, path)
    else:
        lanelet_map = _load_with_lanelet2(path, path)
    return lane_graph_from_lanelet_map(lanelet_map, path.stem, order=doc.lanelet_ids)


def lane_graph_from_lanelet_map(
    lanelet_map: LaneletMap, name: str, order: list[int] | None = None
) -> LaneGraph:
    """Convert a lanelet2 map into a :class:`LaneGraph`.

    Relations come from lanelet2's routing graph for vehicles
    (:func:`vehicle_traffic_rules`): successors and predecessors are the following / previous
    lanelets; ``left`` / ``right`` the neighbour one may change to, else the adjacent one.

    Args:
        lanelet_map: the lanelet2 map, in local metres.
        name: the graph's name.
        order: lanelet ids in the order the graph should list them (the file's order); by
            default ascending ids.
    """
    rules = vehicle_traffic_rules()
    graph = RoutingGraph(lanelet_map, rules)
    by_id = {ll.id: ll for ll in lanelet_map.laneletLayer}
    ids = sorted(by_id) if order is None else list(order)
    lanelets: dict[int, Lanelet] = {}
    vehicle_ids: list[int] = []
    for lid in ids:
        ll = by_id[lid]
        left_bound, right_bound = _xy(ll.leftBound), _xy(ll.rightBound)
        centerline = centerline_between(left_bound, right_bound)
        left = graph.left(ll) or graph.adjacentLeft(ll)
        right = graph.right(ll) or graph.adjacentRight(ll)
        attrs = ll.attributes
        lanelets[lid] = Lanelet(
            id=lid,
            centerline=centerline,
            left_bound=left_bound,
            right_bound=right_bound,
            length=_length(centerline),
            type=_attribute(attrs, "type"),
            subtype=_attribute(attrs, "subtype"),
            successors=tuple(sorted(x.id for x in graph.following(ll))),
            predecessors=tuple(sorted(x.id for x in graph.previous(ll))),
            left=None if left is None else left.id,
            right=None if right is None else right.id,
        )
        if rules.canPass(ll):
            vehicle_ids.append(lid)
    return LaneGraph(name=name, lanelets=lanelets, vehicle_ids=tuple(vehicle_ids))


def centerline_between(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The midline of two bounds, matched by fraction of arc length.

    Both bounds are parametrised by their normalised arc length ``u`` in [0, 1]; the
    centerline has a point at every vertex of either bound (every distinct ``u``), halfway
    between the two bounds' points at that ``u``; vertices of the two bounds less than
    :data:`CENTERLINE_MERGE` apart (in mean arc length) give one point. Unlike lanelet2's own
    centerline, this one moves continuously with the bounds' coordinates, so ``.osm`` and
    ``.osm_xy`` versions of a map (which differ by rounding) give centerlines with the same
    points.

    Args:
        left, right: ``[L, 2]`` and ``[R, 2]`` bounds in driving direction, metres.

    Returns:
        ``[P, 2]`` float64 metres, ``P <= L + R - 2`` (at least 2 points when both bounds
        have at least 2).
    """
    u_left, u_right = _arc_fraction(left), _arc_fraction(right)
    u = np.sort(np.concatenate([u_left, u_right]))
    scale = 0.5 * (_length(left) + _length(right))
    u = u[np.concatenate([[True], np.diff(u) * scale > CENTERLINE_MERGE])]
    u[-1] = 1.0
    return 0.5 * (_at_fraction(left, u_left, u) + _at_fraction(right, u_right, u))


def _length(line: np.ndarray) -> float:
    """Length of a polyline ``[P, 2]``, metres."""
    return float(np.hypot(*np.diff(line, axis=0).T).sum())


def _arc_fraction(line: np.ndarray) -> np.ndarray:
    """``[P]`` normalised arc length of each vertex of ``line`` ``[P, 2]`` (0 to 1)."""
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))])
    if cum[-1] <= 0:
        return np.linspace(0.0, 1.0, len(line))
    return cum / cum[-1]


def _at_fraction(line: np.ndarray, u_line: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Points ``[U, 2]`` of ``line`` at normalised arc lengths ``u`` ``[U]``."""
    return np.stack([np.interp(u, u_line, line[:, 0]), np.interp(u, u_line, line[:, 1])], -1)


def _attribute(attrs: lanelet2.core.AttributeMap, key: str) -> str:
    """A lanelet2 attribute's value, or "" when absent (AttributeMap has no ``get``)."""
    return str(attrs[key]) if key in attrs else ""


def _xy(line: lanelet2.core.ConstLineString3d) -> np.ndarray:
    """``[P, 2]`` float64 x/y metres of a lanelet2 line string."""
    return np.array([(p.x, p.y) for p in line], dtype=np.float64).reshape(-1, 2)


@dataclass
class _OsmDocument:
    """A checked OSM XML tree and its lanelet relation ids in file order."""

    root: ET.Element
    lanelet_ids: list[int]


def _read_osm_xml(path: Path, *, xy: bool) -> _OsmDocument:
    """Parse and check an OSM file; ``xy`` selects ``x``/``y`` node coordinates over lat/lon."""
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise InteractionDataError(path, "file not found") from None
    except ET.ParseError as err:
        raise InteractionDataError(
            path, f"not well-formed XML ({err})", line=err.position[0]
        ) from None
    except OSError as err:
        raise InteractionDataError(path, f"cannot read the file ({err})") from None
    if root.tag not in ("osm", "osm_xy"):
        raise InteractionDataError(path, f"expected an <osm> root element, got <{root.tag}>")
    _check_depth(path, root)
    ids: dict[str, set[int]] = {"node": set(), "way": set(), "relation": set()}
    for kind in ids:
        for elem in root.iter(kind):
            eid = _element_id(path, elem, kind)
            if eid in ids[kind]:
                raise InteractionDataError(path, "duplicate id", element=f"{kind} {eid}")
            ids[kind].add(eid)
    for node in root.iter("node"):
        _check_coordinates(path, node, xy=xy)
    for way in root.iter("way"):
        where = f"way {way.get('id')}"
        for nd in way.iter("nd"):
            ref = _int_attr(path, nd, "ref", where)
            if ref not in ids["node"]:
                raise InteractionDataError(
                    path,
                    f"references node {ref}, which does not exist",
                    element=where,
                    field="nd ref",
                )
        if len(way.findall("nd")) == 0:
            raise InteractionDataError(
                path, "expected at least one <nd> node reference", element=where
            )
    lanelet_ids = []
    for rel in root.iter("relation"):
        where = f"relation {rel.get('id')}"
        for tag in rel.iter("tag"):
            if tag.get("k") is None or tag.get("v") is None:
                raise InteractionDataError(path, "expected a <tag> with k and v", element=where)
        roles: list[str] = []
        for member in rel.iter("member"):
            kind = member.get("type")
            if kind not in ids:
                raise InteractionDataError(
                    path,
                    f"member type {kind!r}, expected node, way or relation",
                    element=where,
                    field="member type",
                )
            ref = _int_attr(path, member, "ref", where)
            if ref not in ids[kind]:
                raise InteractionDataError(
                    path,
                    f"references {kind} {ref}, which does not exist",
                    element=where,
                    field="member ref",
                )
            roles.append(member.get("role", ""))
        tags = {t.get("k"): t.get("v") for t in rel.iter("tag")}
        if tags.get("type") == "lanelet":
            for role in ("left", "right"):
                if roles.count(role) != 1:
                    raise InteractionDataError(
                        path,
                        f"a lanelet needs exactly one '{role}' way, found {roles.count(role)}",
                        element=where,
                        field="member role",
                    )
            lanelet_ids.append(int(rel.get("id")))
    if not lanelet_ids:
        raise InteractionDataError(
            path, "the map has no lanelet: expected at least one <relation> tagged type=lanelet"
        )
    return _OsmDocument(root=root, lanelet_ids=lanelet_ids)


def _check_depth(path: Path, root: ET.Element) -> None:
    """Refuse elements nested deeper than :data:`MAX_XML_DEPTH` (checked without recursion)."""
    stack = [(child, 1) for child in root]
    while stack:
        elem, depth = stack.pop()
        if depth >= MAX_XML_DEPTH:
            if len(elem):
                raise InteractionDataError(
                    path,
                    f"expected OSM elements nested at most {MAX_XML_DEPTH} deep "
                    f"(<osm> > <way> > <nd>), got <{elem[0].tag}> inside <{elem.tag}>",
                    element=f"{elem.tag} {elem.get('id')}" if elem.get("id") else None,
                )
            continue
        stack.extend((child, depth + 1) for child in elem)


_ID_LIMIT = 2**63
"""lanelet2 ids are int64: an id or reference outside ``(-2**63, 2**63)`` is refused."""


def _element_id(path: Path, elem: ET.Element, kind: str) -> int:
    text = elem.get("id")
    try:
        value = int(text)
    except (TypeError, ValueError):
        value = None
    if value is None or not -_ID_LIMIT < value < _ID_LIMIT:
        raise InteractionDataError(
            path,
            f"expected an integer id (int64), got {text!r}",
            element=f"{kind} {text}",
            field="id",
        )
    return value


def _int_attr(path: Path, elem: ET.Element, name: str, where: str) -> int:
    text = elem.get(name)
    try:
        value = int(text)
    except (TypeError, ValueError):
        value = None
    if value is None or not -_ID_LIMIT < value < _ID_LIMIT:
        raise InteractionDataError(
            path, f"expected an integer (int64), got {text!r}", element=where, field=name
        )
    return value


def _check_coordinates(path: Path, node: ET.Element, *, xy: bool) -> None:
    where = f"node {node.get('id')}"
    names = ("x", "y") if xy else ("lat", "lon")
    for name in names:
        text = node.get(name)
        try:
            value = float(text)
        except (TypeError, ValueError):
            raise InteractionDataError(
                path, f"expected a number, got {text!r}", element=where, field=name
            ) from None
        if not math.isfinite(value):
            raise InteractionDataError(
                path, f"expected a finite number, got {text!r}", element=where, field=name
            )
        limit = {"lat": 90.0, "lon": 180.0}.get(name, COORDINATE_LIMIT)
        if abs(value) > limit:
            unit = "metres" if xy else "degrees"
            raise InteractionDataError(
                path, f"expected {unit} within ±{limit:g}, got {text}", element=where, field=name
            )
    if not xy:
        _check_projected(path, node, where)


def _check_projected(path: Path, node: ET.Element, where: str) -> None:
    """Refuse a lat/lon node whose local x/y (UTM at origin (0, 0)) is outside
    :data:`COORDINATE_LIMIT` or that the projection cannot map."""
    lat, lon = float(node.get("lat")), float(node.get("lon"))
    try:
        point = projector().forward(lanelet2.core.GPSPoint(lat, lon, 0.0))
        x, y = point.x, point.y
    except RuntimeError as err:
        raise InteractionDataError(
            path,
            f"the projection cannot map lat {lat}, lon {lon} ({err})",
            element=where,
            field="lat",
        ) from None
    if not (abs(x) <= COORDINATE_LIMIT and abs(y) <= COORDINATE_LIMIT):
        raise InteractionDataError(
            path,
            f"expected a position within ±{COORDINATE_LIMIT:g} m of the map origin once "
            f"projected, got x {x:.6g} m, y {y:.6g} m",
            element=where,
            field="lat",
        )


def _nodes_xy_to_latlon(root: ET.Element) -> None:
    """Rewrite ``x``/``y`` node coordinates (local metres) as lat/lon, in place."""
    proj = projector()
    root.tag = "osm"
    root.set("version", "0.6")
    for node in root.iter("node"):
        gps = proj.reverse(
            BasicPoint3d(float(node.attrib.pop("x")), float(node.attrib.pop("y")), 0.0)
        )
        node.set("lat", repr(gps.lat))
        node.set("lon", repr(gps.lon))


_ID_IN_MESSAGE = re.compile(r"(?:primitive|id|ID) (-?\d+)")


def _load_with_lanelet2(osm: Path, reported: Path) -> LaneletMap:
    """Load ``osm`` with lanelet2; errors are reported against the file ``reported``."""
    try:
        lanelet_map, errors = lanelet2.io.loadRobust(str(osm), projector())
    except RuntimeError as err:
        raise InteractionDataError(reported, f"lanelet2 cannot load the map: {err}") from None
    # lanelet2 lists a header line, then one "\t- ..." line per problem.
    problems = [e.strip(" \t-") for e in errors if not e.startswith("Errors ocurred")]
    if errors:
        problems = problems or [errors[0]]
        found = _ID_IN_MESSAGE.search(problems[0])
        element = f"element {found.group(1)}" if found else None
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise InteractionDataError(
            reported,
            f"lanelet2 reports: {problems[0]}{more}; expected a valid lanelet2 map",
            element=element,
        )
    return lanelet_map
