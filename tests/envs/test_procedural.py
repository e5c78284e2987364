"""Procedural maps (envs.procedural): structure, routes, geometry and the .osm round trip."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from envs.lanegraph import LaneGraph
from envs.maps import load_lane_graph
from envs.procedural import (
    BUILDERS,
    four_way_intersection,
    procedural_lane_graph,
    roundabout,
    write_osm,
)

ROUND_TRIP_ATOL = 2e-6
"""lanelet2 writes degrees with 11 decimals: points move by up to 0.56 µm per axis, and the
centerline, interpolated at arc-length fractions that move with them, by up to about twice
that."""


@pytest.fixture(scope="module")
def graphs() -> dict[str, LaneGraph]:
    return {kind: procedural_lane_graph(kind) for kind in BUILDERS}


@pytest.mark.parametrize("kind", sorted(BUILDERS))
def test_write_osm_round_trip_gives_an_identical_graph(
    tmp_path: Path, graphs: dict[str, LaneGraph], kind: str
) -> None:
    path = tmp_path / f"{kind}.osm"
    write_osm(BUILDERS[kind](), path)
    loaded = load_lane_graph(path)
    assert loaded.name == kind
    assert loaded.differences(graphs[kind], atol=ROUND_TRIP_ATOL) == []
    assert loaded.vehicle_ids == graphs[kind].vehicle_ids


@pytest.mark.parametrize("kind", sorted(BUILDERS))
def test_every_entry_reaches_an_exit(graphs: dict[str, LaneGraph], kind: str) -> None:
    graph = graphs[kind]
    assert graph.entry_lanelets() and graph.exit_lanelets()
    for entry in graph.entry_lanelets():
        routes = [graph.route(entry, x) for x in graph.exit_lanelets()]
        found = [r for r in routes if r is not None]
        assert found, (kind, entry)
        for route in found:  # consecutive lanelets are successors and touch
            for a, b in itertools.pairwise(route):
                assert b in graph.lanelets[a].successors
                gap = graph.lanelets[a].centerline[-1] - graph.lanelets[b].centerline[0]
                assert np.hypot(*gap) < 1e-9


@pytest.mark.parametrize("kind", sorted(BUILDERS))
def test_centerlines_lie_in_the_drivable_area(graphs: dict[str, LaneGraph], kind: str) -> None:
    graph = graphs[kind]
    for lane in graph.lanelets.values():
        mids = 0.5 * (lane.centerline[1:] + lane.centerline[:-1])
        assert graph.contains(mids).all(), (kind, lane.id)
        # ... and each is its own nearest lanelet when the heading is given.
        k = len(mids) // 2
        d = lane.centerline[k + 1] - lane.centerline[k]
        assert graph.nearest_lanelet(mids[k], float(np.arctan2(d[1], d[0]))) == lane.id


def test_intersection_layout(graphs: dict[str, LaneGraph]) -> None:
    graph = graphs["intersection"]
    assert len(graph.lanelets) == 32
    assert len(graph.entry_lanelets()) == 8 and len(graph.exit_lanelets()) == 8
    # Each incoming lane goes straight and turns one way: two exits reachable per entry.
    for entry in graph.entry_lanelets():
        reachable = [x for x in graph.exit_lanelets() if graph.route(entry, x) is not None]
        assert len(reachable) == 2
        assert len(graph.lanelets[entry].successors) == 2
        assert graph.lanelets[entry].length == pytest.approx(60.0)
    # Lanes of one direction are neighbours; the two directions are not.
    for entry in graph.entry_lanelets():
        lane = graph.lanelets[entry]
        neighbour = lane.left if lane.left is not None else lane.right
        assert neighbour in graph.entry_lanelets()
    # East arm, inner incoming lane: between y = 0 and 3.5, from x = 73 to the junction at 13.
    east_in = next(
        i
        for i in graph.entry_lanelets()
        if np.allclose(graph.lanelets[i].centerline[0], [73.0, 1.75])
    )
    lane = graph.lanelets[east_in]
    assert np.allclose(lane.centerline[-1], [13.0, 1.75])
    assert np.allclose(lane.left_bound[:, 1], 0.0) and np.allclose(lane.right_bound[:, 1], 3.5)
    assert graph.contains(
        np.array([[0.0, 0.0], [40.0, -3.0], [40.0, 8.0], [30.0, 30.0]])
    ).tolist() == [True, True, False, False]


def test_intersection_left_turn_is_found_by_heading_where_lanelets_overlap(
    graphs: dict[str, LaneGraph],
) -> None:
    graph = graphs["intersection"]
    east_in_inner = next(
        i
        for i in graph.entry_lanelets()
        if np.allclose(graph.lanelets[i].centerline[0], [73.0, 1.75])
    )
    straight, left_turn = sorted(
        graph.lanelets[east_in_inner].successors, key=lambda i: graph.lanelets[i].centerline[-1][0]
    )
    # The straight lanelet runs west to x = -13; the left turn ends heading south at y = -13.
    assert np.allclose(graph.lanelets[straight].centerline[-1], [-13.0, 1.75])
    assert np.allclose(graph.lanelets[left_turn].centerline[-1], [-1.75, -13.0])
    # Shortly after the split both lanelets overlap; heading decides.
    point = np.array([11.0, 1.6])
    assert graph.contains(point[None])[0]
    assert graph.nearest_lanelet(point, heading=np.pi) == straight
    assert graph.nearest_lanelet(point, heading=np.pi + 0.35) == left_turn
    # Progress along the straight lanelet: 2 m into it, 0.15 m right of its centerline.
    s, d = graph.project(point, straight)
    assert (s, d) == pytest.approx((2.0, 0.15))


def test_roundabout_layout(graphs: dict[str, LaneGraph]) -> None:
    graph = graphs["roundabout"]
    assert len(graph.lanelets) == 24
    entries, exits = graph.entry_lanelets(), graph.exit_lanelets()
    assert len(entries) == 4 and len(exits) == 4
    for entry in entries:  # from any arm, every exit is reachable, U-turn included
        assert all(graph.route(entry, x) is not None for x in exits)
    ring = [
        lane
        for lane in graph.lanelets.values()
        if np.allclose(np.hypot(*lane.centerline.T), 20.0 - 1.75, atol=0.05)
    ]
    assert len(ring) == 8
    assert sum(lane.length for lane in ring) == pytest.approx(2 * np.pi * 18.25, rel=2e-3)
    # Anticlockwise: at the east point of the ring the heading is north.
    east = graph.nearest_lanelet(np.array([18.25, 0.0]))
    _, d = graph.project(np.array([18.25, 0.0]), east)
    assert abs(d) < 0.05
    c = graph.lanelets[east].centerline
    k = int(np.argmin(np.hypot(*(c - [18.25, 0.0]).T)))
    assert c[min(k + 1, len(c) - 1), 1] > c[max(k - 1, 0), 1]
    assert not graph.contains(np.array([[0.0, 0.0]]))[0]  # the central island


def test_merge_layout(graphs: dict[str, LaneGraph]) -> None:
    graph = graphs["merge"]
    assert len(graph.lanelets) == 11
    assert len(graph.entry_lanelets()) == 3 and len(graph.exit_lanelets()) == 2
    assert {lane.subtype for lane in graph.lanelets.values()} == {"highway"}
    ramp = next(i for i in graph.entry_lanelets() if graph.lanelets[i].centerline[0][1] < 0)
    exits = [x for x in graph.exit_lanelets() if graph.route(ramp, x) is not None]
    assert len(exits) == 1
    route = graph.route(ramp, exits[0])
    assert route is not None and len(route) == 4  # ramp, acceleration lane, taper, right lane
    ramp_lane = graph.lanelets[ramp]
    assert np.hypot(*(ramp_lane.left_bound[0] - ramp_lane.right_bound[0])) == pytest.approx(3.5)
    accel = graph.lanelets[route[1]]
    assert accel.left is not None and graph.lanelets[accel.left].right == accel.id
    assert np.allclose(accel.centerline[:, 1], -1.75)
    right_lane = graph.lanelets[route[3]]
    assert len(right_lane.predecessors) == 2  # the merge
    assert np.allclose(right_lane.centerline[:, 1], 1.75)


def test_parameters_change_the_geometry() -> None:
    wide = procedural_lane_graph("intersection", lane_width=4.0, arm_length=30.0)
    for entry in wide.entry_lanelets():
        lane = wide.lanelets[entry]
        width = np.hypot(*(lane.left_bound[0] - lane.right_bound[0]))
        assert width == pytest.approx(4.0)
        assert lane.length == pytest.approx(30.0)
    big = procedural_lane_graph("roundabout", radius=30.0)
    assert big.contains(np.array([[28.0, 0.0]]))[0]
    assert not procedural_lane_graph("roundabout").contains(np.array([[28.0, 0.0]]))[0]


def test_builders_are_deterministic() -> None:
    a = procedural_lane_graph("roundabout")
    b = procedural_lane_graph("roundabout")
    assert a.differences(b, atol=0.0) == []


def test_bad_parameters_and_kinds() -> None:
    with pytest.raises(ValueError, match="lane_width"):
        four_way_intersection(lane_width=-1.0)
    with pytest.raises(ValueError, match="radius"):
        roundabout(radius=2.0)
    with pytest.raises(ValueError, match="unknown procedural map kind 'maze'"):
        procedural_lane_graph("maze")
    with pytest.raises(ValueError, match=r"must end in \.osm"):
        write_osm(roundabout(), Path("map.txt"))
