"""Lane map loading (envs.maps) and LaneGraph queries (envs.lanegraph)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from lanelet2.core import BasicPoint3d
from matplotlib.path import Path as MplPath

from envs.errors import InteractionDataError
from envs.lanegraph import LaneGraph, Lanelet
from envs.maps import centerline_between, load_lane_graph, projector


def _lanelet(
    lid: int,
    centerline: list[list[float]],
    half_width: float = 1.0,
    successors: tuple[int, ...] = (),
    predecessors: tuple[int, ...] = (),
) -> Lanelet:
    """A hand-made lanelet around a polyline (bounds offset by ±half_width per segment)."""
    c = np.asarray(centerline, dtype=np.float64)
    d = np.diff(c, axis=0)
    normal = np.stack([-d[:, 1], d[:, 0]], axis=-1) / np.hypot(d[:, 0], d[:, 1])[:, None]
    # Vertex normals: the segment normal at the ends, mitred in between.
    vn = np.concatenate([normal[:1], normal[:-1] + normal[1:], normal[-1:]])
    vn[1:-1] /= (vn[1:-1] * normal[:-1]).sum(-1, keepdims=True)
    return Lanelet(
        id=lid,
        centerline=c,
        left_bound=c + half_width * vn,
        right_bound=c - half_width * vn,
        length=float(np.hypot(d[:, 0], d[:, 1]).sum()),
        type="lanelet",
        subtype="road",
        successors=successors,
        predecessors=predecessors,
        left=None,
        right=None,
    )


def _graph(*lanelets: Lanelet, vehicle_ids: tuple[int, ...] | None = None) -> LaneGraph:
    return LaneGraph(name="hand", lanelets={ll.id: ll for ll in lanelets}, vehicle_ids=vehicle_ids)


# ---------------------------------------------------------------------- contains


def test_contains_straight_lanelet_inside_and_across_the_boundary() -> None:
    graph = _graph(_lanelet(1, [[0, 0], [10, 0]], half_width=1.75))
    points = np.array(
        [
            [5.0, 0.0],
            [5.0, 1.7],
            [5.0, -1.7],
            [5.0, 1.8],
            [5.0, -1.8],
            [-0.1, 0.0],
            [10.1, 0.0],
            [0.1, 0.0],
        ]
    )
    assert graph.contains(points).tolist() == [True, True, True, False, False, False, False, True]


def test_contains_keeps_leading_shape_and_handles_concave_bends() -> None:
    # An L-shaped lanelet: east along y=0 then north along x=10, 2 m wide.
    graph = _graph(_lanelet(1, [[0, 0], [10, 0], [10, 10]]))
    points = np.array(
        [[[5.0, 0.0], [10.0, 5.0], [5.0, 5.0]], [[10.9, -0.9], [11.1, -1.1], [9.1, 0.9]]]
    )
    inside = graph.contains(points)
    assert inside.shape == (2, 3)
    assert inside.tolist() == [[True, True, False], [True, False, True]]


def test_contains_is_the_union_of_vehicle_lanelets_only() -> None:
    a = _lanelet(1, [[0, 0], [10, 0]])
    b = _lanelet(2, [[0, 5], [10, 5]])
    points = np.array([[5.0, 0.0], [5.0, 5.0], [5.0, 2.5]])
    assert _graph(a, b).contains(points).tolist() == [True, True, False]
    assert _graph(a, b, vehicle_ids=(1,)).contains(points).tolist() == [True, False, False]


def test_contains_many_points_matches_per_point_answers() -> None:
    graph = _graph(_lanelet(1, [[0, 0], [10, 0], [10, 10]]), _lanelet(2, [[0, 5], [10, 5]]))
    rng = np.random.default_rng(3)
    points = rng.uniform(-2, 12, size=(9000, 2))  # more than one internal chunk
    expected = [bool(graph.contains(p[None])[0]) for p in points[::97]]
    assert graph.contains(points)[::97].tolist() == expected
    # Hand rule for this layout: inside the horizontal strips or the vertical strip.
    x, y = points[:, 0], points[:, 1]
    strip = ((x > 0) & (x < 11) & (np.abs(y) < 1)) | ((x > 0) & (x < 10) & (np.abs(y - 5) < 1))
    strip |= (x > 9) & (x < 11) & (y > -1) & (y < 10)
    inside = graph.contains(points)
    assert np.array_equal(inside, strip)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_contains_agrees_with_matplotlib_on_random_lanelets(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lanes = []
    for lid in range(1, rng.integers(1, 5) + 1):
        # A wiggly lanelet along x: bounds through random heights, never crossing.
        x = np.sort(rng.uniform(-20, 20, size=rng.integers(2, 8)))
        mid = rng.uniform(-10, 10, size=len(x))
        half = rng.uniform(0.5, 3.0, size=len(x))
        xr = np.sort(rng.uniform(-20, 20, size=len(x)))  # right bound has its own vertices
        xr[0], xr[-1] = x[0], x[-1]
        left = np.stack([x, mid + half], axis=-1)
        right = np.stack([xr, np.interp(xr, x, mid - half)], axis=-1)
        lanes.append(
            Lanelet(
                id=lid,
                centerline=0.5 * (left + right),
                left_bound=left,
                right_bound=right,
                length=1.0,
                type="lanelet",
                subtype="road",
                successors=(),
                predecessors=(),
                left=None,
                right=None,
            )
        )
    graph = _graph(*lanes)
    points = rng.uniform(-22, 22, size=(400, 2))
    expected = np.zeros(len(points), dtype=bool)
    for lane in lanes:
        ring = np.concatenate([lane.left_bound, lane.right_bound[::-1]])
        expected |= MplPath(ring).contains_points(points)
    assert np.array_equal(graph.contains(points), expected)


def test_contains_rejects_wrong_shapes() -> None:
    with pytest.raises(ValueError, match=r"\[\.\.\., 2\]"):
        _graph(_lanelet(1, [[0, 0], [10, 0]])).contains(np.zeros((4, 3)))


# ---------------------------------------------------------------------- nearest, project


def test_nearest_lanelet_uses_heading_where_lanelets_cross() -> None:
    east = _lanelet(1, [[-10, 0], [10, 0]])
    north = _lanelet(2, [[0, -10], [0, 10]])
    graph = _graph(east, north)
    point = np.array([0.5, 0.3])  # 0.3 m from east's centerline, 0.5 m from north's
    assert graph.nearest_lanelet(point) == 1
    assert graph.nearest_lanelet(point, heading=np.pi / 2) == 2
    assert graph.nearest_lanelet(point, heading=0.05) == 1
    # Driving south: pi/2 across east's lanelet but pi against north's, so east wins.
    assert graph.nearest_lanelet(point, heading=-np.pi / 2) == 1


def test_nearest_lanelets_batches_poses() -> None:
    graph = _graph(
        _lanelet(1, [[-10, 0], [10, 0]]),
        _lanelet(2, [[0, -10], [0, 10]]),
        _lanelet(3, [[-10, 6], [10, 6]]),
    )
    rng = np.random.default_rng(5)
    positions = rng.uniform(-8, 8, size=(3000, 2))  # 3000 x 3 segments: two blocks
    headings = rng.uniform(-3 * np.pi, 3 * np.pi, size=3000)
    batch = graph.nearest_lanelets(positions, headings)
    assert batch.dtype == np.int64 and batch.shape == (3000,)
    single = [
        graph.nearest_lanelet(p, h) for p, h in zip(positions[::7], headings[::7], strict=True)
    ]
    assert batch[::7].tolist() == single
    # Headings wrap: adding full turns changes nothing.
    assert graph.nearest_lanelets(positions, headings + 2 * np.pi).tolist() == batch.tolist()
    # Without headings: the nearest centerline, computable by hand for this layout.
    dist = np.stack(
        [np.abs(positions[:, 1]), np.abs(positions[:, 0]), np.abs(positions[:, 1] - 6)], axis=1
    )
    assert graph.nearest_lanelets(positions).tolist() == (np.argmin(dist, 1) + 1).tolist()
    with pytest.raises(ValueError, match="headings must be"):
        graph.nearest_lanelets(positions, headings[:3])
    with pytest.raises(ValueError, match="positions must be"):
        graph.nearest_lanelets(positions[0])


def test_nearest_lanelet_skips_non_vehicle_lanelets() -> None:
    graph = _graph(_lanelet(1, [[0, 0], [10, 0]]), _lanelet(2, [[0, 4], [10, 4]]), vehicle_ids=(1,))
    assert graph.nearest_lanelet(np.array([5.0, 4.0])) == 1


def test_project_on_a_straight_lanelet() -> None:
    graph = _graph(_lanelet(7, [[0, 0], [3, 4]]))  # length 5, direction (0.6, 0.8)
    assert graph.project(np.array([0.0, 5.0]), 7) == pytest.approx((4.0, 3.0))
    assert graph.project(np.array([3.0, 0.0]), 7) == pytest.approx((1.8, -2.4))
    # Before the start and past the end the line is extended.
    assert graph.project(np.array([-0.6, -0.8]), 7) == pytest.approx((-1.0, 0.0))
    assert graph.project(np.array([6.0, 8.0]), 7) == pytest.approx((10.0, 0.0))


def test_project_on_a_bend_picks_the_nearest_segment() -> None:
    graph = _graph(_lanelet(1, [[0, 0], [10, 0], [10, 10]]))
    assert graph.project(np.array([11.0, 5.0]), 1) == pytest.approx((15.0, -1.0))
    assert graph.project(np.array([4.0, 0.5]), 1) == pytest.approx((4.0, 0.5))
    with pytest.raises(ValueError, match="no lanelet with id 9"):
        graph.project(np.array([0.0, 0.0]), 9)


# ---------------------------------------------------------------------- routes


def _diamond() -> LaneGraph:
    """1 -> {2 (long), 3 (short)} -> 4, and 5 unconnected."""
    return _graph(
        _lanelet(1, [[0, 0], [10, 0]], successors=(2, 3)),
        _lanelet(2, [[10, 0], [20, 20], [30, 0]], successors=(4,), predecessors=(1,)),
        _lanelet(3, [[10, 0], [30, 0]], successors=(4,), predecessors=(1,)),
        _lanelet(4, [[30, 0], [40, 0]], predecessors=(2, 3)),
        _lanelet(5, [[0, 50], [10, 50]]),
    )


def test_route_takes_the_shortest_path_along_successors() -> None:
    graph = _diamond()
    assert graph.route(1, 4) == [1, 3, 4]
    assert graph.route(2, 4) == [2, 4]
    assert graph.route(1, 1) == [1]
    assert graph.route(4, 1) is None
    assert graph.route(1, 5) is None
    with pytest.raises(ValueError, match="no lanelet with id 42"):
        graph.route(1, 42)


def test_entry_and_exit_lanelets() -> None:
    graph = _diamond()
    assert graph.entry_lanelets() == [1, 5]
    assert graph.exit_lanelets() == [4, 5]


# ---------------------------------------------------------------------- loading


def test_centerline_between_matches_vertices_by_arc_fraction() -> None:
    left = np.array([[0.0, 1.0], [10.0, 1.0]])
    right = np.array([[0.0, -1.0], [5.0, -1.0], [10.0, -1.0]])
    assert np.allclose(centerline_between(left, right), [[0, 0], [5, 0], [10, 0]])
    left_bent = np.array([[0.0, 1.0], [2.0, 1.0], [10.0, 1.0]])
    expected = [[0, 0], [2, 0], [5, 0], [10, 0]]
    assert np.allclose(centerline_between(left_bent, right), expected)
    # Vertices closer than CENTERLINE_MERGE (in arc length) give one centerline point.
    left_near = np.array([[0.0, 1.0], [5.0 + 1e-6, 1.0], [10.0, 1.0]])
    assert np.allclose(centerline_between(left_near, right), [[0, 0], [5, 0], [10, 0]])


_NODES = {
    1: (0.0, -1.75),
    2: (20.0, -1.75),
    3: (0.0, 1.75),
    4: (20.0, 1.75),
    5: (40.0, -1.75),
    6: (40.0, 1.75),
}


def _osm_text(
    *,
    xy: bool,
    node_attrs: dict[int, str] | None = None,
    extra: str = "",
    relation_members: str | None = None,
) -> str:
    """A small two-lanelet map (1 -> 2 along x) as .osm (lat/lon) or .osm_xy text."""
    proj = projector()
    lines = ['<?xml version="1.0"?>', "<osm_xy>" if xy else '<osm version="0.6">']
    for nid, (x, y) in _NODES.items():
        if node_attrs and nid in node_attrs:
            coords = node_attrs[nid]
        elif xy:
            coords = f'x="{x!r}" y="{y!r}"'
        else:
            gps = proj.reverse(BasicPoint3d(x, y, 0.0))
            coords = f'lat="{gps.lat!r}" lon="{gps.lon!r}"'
        lines.append(f'  <node id="{nid}" {coords} />')
    ways = {10: (1, 2), 11: (3, 4), 12: (2, 5), 13: (4, 6)}
    for wid, (a, b) in ways.items():
        lines.append(
            f'  <way id="{wid}"><nd ref="{a}" /><nd ref="{b}" />'
            '<tag k="type" v="line_thin" /><tag k="subtype" v="solid" /></way>'
        )
    members = relation_members or (
        '<member type="way" ref="11" role="left" /><member type="way" ref="10" role="right" />'
    )
    lines.append(
        f'  <relation id="20">{members}'
        '<tag k="type" v="lanelet" /><tag k="subtype" v="road" /></relation>'
    )
    lines.append(
        '  <relation id="21"><member type="way" ref="13" role="left" />'
        '<member type="way" ref="12" role="right" />'
        '<tag k="type" v="lanelet" /><tag k="subtype" v="road" /></relation>'
    )
    lines.append(extra)
    lines.append("</osm_xy>" if xy else "</osm>")
    return "\n".join(lines)


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_load_small_osm_map(tmp_path: Path) -> None:
    graph = load_lane_graph(_write(tmp_path, "tiny.osm", _osm_text(xy=False)))
    assert graph.name == "tiny"
    assert list(graph.lanelets) == [20, 21]
    first, second = graph.lanelets[20], graph.lanelets[21]
    assert first.successors == (21,) and second.predecessors == (20,)
    assert first.predecessors == () and second.successors == ()
    assert (first.left, first.right) == (None, None)
    assert (first.type, first.subtype) == ("lanelet", "road")
    assert np.allclose(first.left_bound, [[0, 1.75], [20, 1.75]], atol=1e-6)
    assert np.allclose(first.right_bound, [[0, -1.75], [20, -1.75]], atol=1e-6)
    assert np.allclose(first.centerline, [[0, 0], [20, 0]], atol=1e-6)
    assert first.length == pytest.approx(20.0, abs=1e-6)
    assert graph.vehicle_ids == (20, 21)
    assert graph.route(20, 21) == [20, 21]


def test_osm_xy_and_osm_give_the_same_graph(tmp_path: Path) -> None:
    osm = load_lane_graph(_write(tmp_path, "tiny.osm", _osm_text(xy=False)))
    osm_xy = load_lane_graph(_write(tmp_path, "tiny.osm_xy", _osm_text(xy=True)))
    assert osm_xy.differences(osm, atol=1e-8) == []
    assert np.allclose(osm_xy.lanelets[21].left_bound, [[20, 1.75], [40, 1.75]], atol=1e-9)


@pytest.mark.parametrize(
    ("name", "text", "where", "what"),
    [
        ("bad.osm", "<osm><node id='1' lat='0' lon='0'></osm>", "line 1", "XML"),
        (
            "bad.osm",
            _osm_text(xy=False, node_attrs={3: 'lat="abc" lon="0"'}),
            "node 3, field 'lat'",
            "expected a number",
        ),
        (
            "bad.osm",
            _osm_text(xy=False, node_attrs={2: 'lat="95" lon="0"'}),
            "node 2, field 'lat'",
            "90",
        ),
        (
            "bad.osm",
            _osm_text(xy=False, node_attrs={4: 'lat="0" lon="nan"'}),
            "node 4, field 'lon'",
            "finite",
        ),
        ("bad.osm", _osm_text(xy=False, node_attrs={4: 'lat="0"'}), "node 4, field 'lon'", "None"),
        (
            "bad.osm_xy",
            _osm_text(xy=True, node_attrs={5: 'x="1,5" y="0"'}),
            "node 5, field 'x'",
            "expected a number",
        ),
        (
            "bad.osm",
            _osm_text(xy=False, extra='<way id="14"><nd ref="99" /></way>'),
            "way 14",
            "node 99",
        ),
        (
            "bad.osm",
            _osm_text(xy=False, extra='<node id="1" lat="0" lon="0" />'),
            "node 1",
            "duplicate",
        ),
        (
            "bad.osm",
            _osm_text(xy=False, relation_members=('<member type="way" ref="11" role="left" />')),
            "relation 20",
            "'right'",
        ),
        (
            "bad.osm",
            _osm_text(
                xy=False,
                relation_members=(
                    '<member type="way" ref="11" role="left" />'
                    '<member type="way" ref="77" role="right" />'
                ),
            ),
            "relation 20",
            "way 77",
        ),
        (
            "bad.osm",
            _osm_text(
                xy=False,
                relation_members=(
                    '<member type="node" ref="3" role="left" />'
                    '<member type="way" ref="10" role="right" />'
                ),
            ),
            "element 20",
            "lanelet2 reports",
        ),
    ],
)
def test_malformed_osm_raises_naming_file_and_element(
    tmp_path: Path, name: str, text: str, where: str, what: str
) -> None:
    path = _write(tmp_path, name, text)
    with pytest.raises(InteractionDataError) as info:
        load_lane_graph(path)
    message = str(info.value)
    assert message.startswith(str(path))
    assert where in message
    assert what in message


def test_missing_file_and_wrong_suffix(tmp_path: Path) -> None:
    with pytest.raises(InteractionDataError, match="file not found"):
        load_lane_graph(tmp_path / "absent.osm")
    with pytest.raises(InteractionDataError, match="expected a map file"):
        load_lane_graph(_write(tmp_path, "map.xml", _osm_text(xy=False)))


# ---------------------------------------------------------------------- real maps


@pytest.fixture(scope="module")
def real_graphs(interaction_root: Path) -> dict[Path, LaneGraph]:
    """Every map file under ``maps/`` of the real data, loaded once for this module."""
    folder = interaction_root / "maps"
    paths = sorted(folder.glob("*.osm")) + sorted(folder.glob("*.osm_xy"))
    if not paths:
        pytest.skip(f"no maps under {folder}")
    return {path: load_lane_graph(path) for path in paths}  # raises on any lanelet2 error


@pytest.mark.real_data
def test_every_real_map_loads_into_a_consistent_graph(
    real_graphs: dict[Path, LaneGraph],
) -> None:
    assert len(real_graphs) >= 38  # 18 locations in both formats, ZS and the devkit's map
    for path, graph in real_graphs.items():
        assert graph.lanelets, path
        for lane in graph.lanelets.values():
            related = [*lane.successors, *lane.predecessors, lane.left, lane.right]
            assert all(r in graph.lanelets for r in related if r is not None), (path, lane.id)
            for s in lane.successors:
                assert lane.id in graph.lanelets[s].predecessors, (path, lane.id, s)
            if lane.left is not None:
                assert graph.lanelets[lane.left].right == lane.id, (path, lane.id)
            assert lane.length > 0, (path, lane.id)
        assert graph.entry_lanelets() and graph.exit_lanelets(), path
        mids = np.array([lane.centerline[:2].mean(axis=0) for lane in graph.lanelets.values()])
        assert graph.contains(mids).mean() > 0.95, path


@pytest.mark.real_data
def test_real_osm_and_osm_xy_versions_agree(real_graphs: dict[Path, LaneGraph]) -> None:
    pairs = [
        (p, p.with_suffix(".osm_xy"))
        for p in real_graphs
        if p.suffix == ".osm" and p.with_suffix(".osm_xy") in real_graphs
    ]
    assert len(pairs) >= 18
    for osm, osm_xy in pairs:
        # .osm_xy stores metres with 5 decimals (<= 5e-6 m rounding); interpolating the
        # centerline at nearby vertices can double that, so compare to 1e-4 m.
        assert real_graphs[osm_xy].differences(real_graphs[osm], atol=1e-4) == [], osm


_MANGLE_CHARS = '<>/"= -.0123456789abcdeflnotwxy\n'


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_mangled_osm_raises_only_interaction_data_error(
    tmp_path: Path, data: st.DataObject
) -> None:
    xy = data.draw(st.booleans())
    text = list(_osm_text(xy=xy))
    for _ in range(data.draw(st.integers(1, 4))):
        at = data.draw(st.integers(0, len(text) - 1))
        action = data.draw(st.sampled_from(["delete", "replace", "insert"]))
        if action == "delete":
            del text[at : at + data.draw(st.integers(1, 30))]
        elif action == "replace":
            text[at] = data.draw(st.sampled_from(_MANGLE_CHARS))
        else:
            text.insert(at, data.draw(st.sampled_from(_MANGLE_CHARS)))
    path = _write(tmp_path, "mangled.osm_xy" if xy else "mangled.osm", "".join(text))
    try:
        graph = load_lane_graph(path)
    except InteractionDataError as err:
        assert str(err).startswith(str(path))
    else:  # what loads is a usable graph
        assert all(lane.centerline.ndim == 2 for lane in graph.lanelets.values())
