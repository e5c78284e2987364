"""Paths, conflicts, boxes, IDM and the world step on hand-made geometry."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from envs.lanegraph import LaneGraph, Lanelet
from envs.sim.collision import box_corners
from envs.sim.conflicts import conflict_table, yield_gaps
from envs.sim.drivable import DrivableArea
from envs.sim.idm import idm_acceleration
from envs.sim.paths import PathSet, lane_routes, resample_polyline, route_polyline
from envs.sim.reference import box_overlaps
from envs.sim.world import IDMParams, Kind, World, WorldConfig


def straight(a: tuple[float, float], b: tuple[float, float]) -> np.ndarray:
    return np.array([a, b], dtype=np.float64)


def lanelet(
    lid: int,
    start: tuple[float, float],
    end: tuple[float, float],
    succ: tuple[int, ...] = (),
    pred: tuple[int, ...] = (),
) -> Lanelet:
    c = np.array([start, end], dtype=np.float64)
    d = (c[1] - c[0]) / np.linalg.norm(c[1] - c[0])
    n = np.array([-d[1], d[0]]) * 1.75
    return Lanelet(
        lid,
        c,
        c + n,
        c - n,
        float(np.linalg.norm(c[1] - c[0])),
        "lanelet",
        "road",
        succ,
        pred,
        None,
        None,
    )


def test_resample_spacing_and_ends() -> None:
    out = resample_polyline(np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]]), 0.5)
    steps = np.linalg.norm(np.diff(out, axis=0), axis=1)
    assert len(out) == 15  # 7 m of polyline, 0.5 m apart, both ends
    np.testing.assert_allclose(out[-1], [3.0, 4.0])
    assert steps.max() <= 0.5 + 1e-12


def test_project_and_interpolate_on_a_line() -> None:
    ps = PathSet.from_polylines([straight((0, 0), (100, 0))])
    s, lat = ps.project(
        np.array([0, 0]), np.array([[20.3, 1.5], [40.0, -2.0]]), np.array([18.0, 35.0])
    )
    np.testing.assert_allclose(s, [20.3, 40.0], atol=1e-9)
    np.testing.assert_allclose(lat, [1.5, -2.0], atol=1e-9)
    pos, hdg = ps.interpolate(np.array([0]), np.array([12.25]))
    np.testing.assert_allclose(pos[0], [12.25, 0.0])
    assert hdg[0] == 0.0
    assert ps.length[0] == pytest.approx(100.0)


def test_curve_speed_limit_slows_for_a_turn() -> None:
    arc = np.stack(
        [10 * np.cos(np.linspace(0, np.pi / 2, 50)), 10 * np.sin(np.linspace(0, np.pi / 2, 50))], -1
    )
    ps = PathSet.from_polylines([arc, straight((0, 0), (50, 0))], lateral_accel=2.5)
    # radius 10 m -> sqrt(2.5 * 10) = 5 m/s
    assert ps.curvature_speed[0, 0] == pytest.approx(5.0, rel=0.05)
    assert ps.curvature_speed[1, 0] > 100.0


def test_curve_speed_of_a_circle_drawn_with_vertices_2_m_apart() -> None:
    # the procedural roundabout's ring: radius 18.25 m, a vertex every 2 m; the heading turns
    # only at the vertices, 0.11 rad each, which read per 0.5 m step looked like a 4.5 m radius
    radius = 18.25
    angle = np.arange(0.0, 2 * np.pi, 2.0 / radius)
    ring = radius * np.stack([np.cos(angle), np.sin(angle)], -1)
    ps = PathSet.from_polylines([ring], lateral_accel=2.5)
    inner = ps.curvature_speed[0, 10 : ps.num_points[0] - 50]  # away from the path's ends
    want = np.sqrt(2.5 * radius)  # 6.75 m/s
    assert inner.min() > 0.9 * want and inner.max() < 1.1 * want
    with pytest.raises(ValueError, match="length must be > 0 metres"):
        PathSet.from_polylines([ring], curvature_length=0.0)


def test_conflicts_crossing_merge_and_diverge() -> None:
    ps = PathSet.from_polylines(
        [
            straight((0, 0), (100, 0)),  # 0: east
            straight((50, -40), (50, 40)),  # 1: north, crosses 0 at x=50 (s=50 on 0, 40 on 1)
            np.array([[0.0, 0], [30, 0], [60, 20]]),  # 2: shares 0's start, then diverges
            np.array([[20.0, -30], [70, 0], [100, 0]]),  # 3: joins 0 at x=70, 31 deg
        ]
    )
    table = conflict_table(ps, threshold=2.5)
    # the crossing zone begins 2.5 m before the crossing point on each path, ends after it
    assert table[0, 1, 0] == pytest.approx(47.5, abs=1.5)
    assert table[1, 0, 0] == pytest.approx(37.5, abs=1.5)
    assert 50.0 < table[0, 1, 1] <= 54.0
    assert table[0, 1, 2] == 0.0 and table[1, 0, 2] == 0.0  # a crossing
    # diverging after a shared start: no conflict
    assert np.isnan(table[0, 2]).all() and np.isnan(table[2, 0]).all()
    # path 3 comes within 2.5 m of path 0 at y = -2.5: u = 27.5 / 30 along its first leg
    u = 27.5 / 30
    assert table[3, 0, 0] == pytest.approx(u * np.hypot(50, 30), abs=1.5)
    assert table[0, 3, 0] == pytest.approx(20 + 50 * u, abs=2.5)
    assert table[3, 0, 2] == 1.0  # a merge (31 deg < 45 deg)
    assert table[3, 0, 1] - table[3, 0, 0] <= 12.0 + 1e-9  # zones are capped at 12 m
    assert np.isnan(table[np.arange(4), np.arange(4)]).all()


def _fifty_degree_table() -> np.ndarray:
    """Conflict table of a straight road along y = 0 (path 0), a path that comes in at 50
    degrees and joins it at x = 60 (path 1), and one that crosses it there at 50 degrees
    (path 2)."""
    rise = 40.0 * np.tan(np.radians(50))  # 40 m before x = 60 at 50 degrees
    main = straight((0, 0), (100, 0))
    joins = np.array([[20.0, -rise], [60.0, 0.0], [100.0, 0.0]])
    crosses = straight((20.0, -rise), (100.0, rise))
    return conflict_table(PathSet.from_polylines([main, joins, crosses]), threshold=2.5)


def test_a_path_that_joins_at_50_degrees_merges_and_one_that_crosses_does_not() -> None:
    # a roundabout's entries meet the ring at 47 degrees where they come within 2.5 m: a merge
    # is told by the directions where the zone ends (one lane), not where it begins
    table = _fifty_degree_table()
    assert table[0, 1, 2] == table[1, 0, 2] == 1.0  # a merge
    assert table[0, 2, 2] == table[2, 0, 2] == 0.0  # a crossing


def test_the_joining_path_of_a_merge_is_the_one_that_bends_into_the_lane() -> None:
    table = _fifty_degree_table()
    assert table[1, 0, 3] == 1.0 and table[0, 1, 3] == 0.0  # path 1 joins path 0's lane


def test_a_joining_vehicle_gives_way_to_the_main_road() -> None:
    table = _fifty_degree_table()
    zone_main, zone_join = table[0, 1, 0], table[1, 0, 0]
    length = np.array([4.5, 4.5])
    ones = np.ones(2, dtype=bool)

    def gaps(s_main: float, v_main: float, s_join: float) -> tuple[np.ndarray, ...]:
        # vehicle 0 on the main road, vehicle 1 joining it, the joiner nearer the zone
        return yield_gaps(
            table,
            np.array([0, 1]),
            np.array([s_main, s_join]),
            np.array([v_main, 8.0]),
            length,
            ones,
            ones,
            max_accel=1.5,
        )

    # the main road's car is due at the zone in 1.8 s (20 m from 10 m/s at 1.5 m/s^2): the
    # joiner stops before the zone, and the main road's car does not follow it
    stop, follow, _, gives = gaps(zone_main - 20.0, 10.0, zone_join - 8.0)
    assert stop[1] == pytest.approx(8.0 - 2.25 - 1.0) and gives[1, 0]
    assert np.isinf(stop[0]) and np.isinf(follow[0]) and not gives[0, 1]
    # due in 4.5 s (60 m), more than merge_gap's 3 s: the joiner goes, and the main road's
    # car does not follow it before it reaches the zone
    stop, follow, _, gives = gaps(zone_main - 60.0, 10.0, zone_join - 8.0)
    assert np.isinf(stop).all() and np.isinf(follow).all() and not gives.any()
    # once the joiner has reached the zone the main road's car follows it
    stop, follow, _, gives = gaps(zone_main - 30.0, 10.0, zone_join + 1.0)
    assert np.isfinite(follow[0]) and gives[0, 1] and np.isinf(stop).all()
    # the joiner past the main road's car: it follows that car, as at any merge
    stop, follow, _, gives = gaps(zone_main - 3.0, 10.0, zone_join - 10.0)
    assert np.isfinite(follow[1]) and gives[1, 0] and np.isinf(stop[1])


def test_lane_routes_follow_successors() -> None:
    graph = LaneGraph(
        "t",
        {
            1: lanelet(1, (0, 0), (10, 0), succ=(2, 3)),
            2: lanelet(2, (10, 0), (20, 0), pred=(1,)),
            3: lanelet(3, (10, 0), (20, 10), pred=(1,)),
        },
    )
    assert lane_routes(graph) == [(1, 2), (1, 3)]
    np.testing.assert_allclose(route_polyline(graph, (1, 3)), [[0, 0], [10, 0], [20, 10]])


def test_drivable_raster() -> None:
    graph = LaneGraph("t", {1: lanelet(1, (0, 0), (20, 0))})
    area = DrivableArea.from_lane_graph(graph, resolution=0.25)
    inside = area.contains(np.array([[5.0, 0.0], [5.0, 1.6], [5.0, 2.0], [-1.0, 0.0], [1e4, 0]]))
    assert inside.tolist() == [True, True, False, False, False]


def test_box_overlaps_hand_cases() -> None:
    # boxes 4.5 x 1.8; box 3 axis-aligned at (20, 0) spans x 17.75..22.25, y -0.9..0.9.
    # Boxes 4 and 5 are turned 45 deg; their rear corners lie at centre + (-0.955, -2.227)
    # and centre + (-2.227, -0.955): for box 4 at (23.1, 3.1) the first is (22.145, 0.873),
    # inside box 3; for box 5 at (23.2, 3.2) the rear edge lies on x + y = 23.218, beyond box
    # 3's corner (22.25, 0.9) with x + y = 23.15: 0.05 m apart.
    pos = np.array([[0.0, 0.0], [4.4, 0.0], [0.0, 2.5], [20.0, 0.0], [23.1, 3.1], [23.2, 3.2]])
    hdg = np.array([0.0, 0.0, 0.0, 0.0, np.pi / 4, np.pi / 4])
    length, width = np.full(6, 4.5), np.full(6, 1.8)
    only = np.array([True, True, True, True, True, False])
    out = box_overlaps(pos, hdg, length, width, only)
    assert out[0, 1] and out[1, 0]  # 0.1 m overlap nose to tail
    assert not out[0, 2]  # side by side, 0.7 m apart
    assert out[3, 4]
    assert not out.diagonal().any()
    without_4 = np.array([True, True, True, True, False, True])
    assert not box_overlaps(pos, hdg, length, width, without_4)[3, 5]
    inactive = np.array([True, False, True, True, True, True])
    assert not box_overlaps(pos, hdg, length, width, inactive)[0, 1]


def test_idm_free_road_and_standstill() -> None:
    a = idm_acceleration(
        np.array([5.0, 10.0]),
        np.array([10.0, 10.0]),
        np.array([np.inf] * 2),
        np.zeros(2),
        IDMParams(max_accel=2.0, comfort_decel=3.0, time_headway=1.5, min_gap=2.0),
    )
    np.testing.assert_allclose(a, [2.0 * (1 - 0.5**4), 0.0])
    # at standstill exactly at the minimum gap: a * (1 - 0 - 1) = 0
    b = idm_acceleration(
        np.array([0.0]),
        np.array([10.0]),
        np.array([2.0]),
        np.array([0.0]),
        IDMParams(max_accel=2.0, comfort_decel=3.0, time_headway=1.5, min_gap=2.0),
    )
    assert b[0] == pytest.approx(0.0)


def test_idm_follower_behind_braking_leader_keeps_a_safe_gap() -> None:
    ps = PathSet.from_polylines([straight((0, 0), (400, 0))])
    world = World(ps, 3)
    leader = world.add(
        Kind.CONTROLLED,
        np.array([0]),
        np.array([45.0]),
        np.array([15.0]),
        np.array([4.5]),
        np.array([1.8]),
    )
    follower = world.add(
        Kind.IDM,
        np.array([0]),
        np.array([20.0]),
        np.array([15.0]),
        np.array([4.5]),
        np.array([1.8]),
        idm=IDMParams(desired_speed=15.0, time_headway=1.5, min_gap=2.0),
    )
    gaps = []
    for t in range(200):
        accel = -4.0 if 10 <= t < 60 else (2.0 if t >= 120 else 0.0)
        ev = world.step(leader, np.array([[accel, 0.0]]))
        assert not ev.collided.any()
        gaps.append(world.position[leader[0], 0] - world.position[follower[0], 0] - 4.5)
    gaps = np.array(gaps)
    assert gaps.min() >= 1.5  # never closer than most of the standstill gap
    assert world.speed[leader[0]] > 0 and world.speed[follower[0]] > 0  # both drive on
    stopped = np.argmin(gaps)
    assert gaps[stopped] < 4.0  # the follower did close up behind the stopped leader


def test_scripted_head_on_collision() -> None:
    ps = PathSet.from_polylines([straight((0, 0), (100, 0)), straight((100, 0), (0, 0))])
    world = World(ps, 2)
    slots = world.add(
        Kind.CONTROLLED,
        np.array([0, 1]),
        np.array([40.0, 40.0]),
        np.array([10.0, 10.0]),
        np.full(2, 4.5),
        np.full(2, 1.8),
    )
    hit_at = None
    for t in range(30):
        ev = world.step(slots, np.zeros((2, 2)))
        if ev.collided[slots].all():
            hit_at = t
            break
        assert not ev.collided.any()
    # centres 20 m apart closing at 20 m/s; boxes touch when 4.5 m apart: after 0.775 s
    assert hit_at == 7


def test_two_idm_vehicles_at_a_crossing_one_gives_way() -> None:
    ps = PathSet.from_polylines([straight((0, 50), (100, 50)), straight((50, 0), (50, 100))])
    world = World(ps, 2)
    world.add(
        Kind.IDM,
        np.array([0, 1]),
        np.array([27.0, 25.0]),
        np.array([8.0, 8.0]),
        np.full(2, 4.5),
        np.full(2, 1.8),
        idm=IDMParams(desired_speed=8.0),
    )
    min_speed = np.full(2, np.inf)
    for _ in range(150):
        ev = world.step(np.zeros(0, dtype=np.int64), np.zeros((0, 2)))
        assert not ev.collided.any()
        min_speed = np.minimum(min_speed, np.where(world.active, world.speed, np.inf))
    # vehicle 1 arrives later and waits; vehicle 0 never slows much; both leave the map
    assert min_speed[0] > 6.0
    assert min_speed[1] < 3.0
    assert not world.active.any()


def _agent_and_idm_car_at_a_crossing(
    config: WorldConfig, agent: tuple[int, float, float], idm: tuple[int, float]
) -> tuple[World, np.ndarray, np.ndarray]:
    """A world of two roads crossing at (50, 50), path 0 west to east, path 1 south to north,
    with a controlled car (``agent``: its path, metres along it, m/s) and an IDM car (``idm``:
    its path, metres along it; 8 m/s, wanting 8 m/s), both 4.5 m by 1.8 m; and their slots."""
    ps = PathSet.from_polylines([straight((0, 50), (100, 50)), straight((50, 0), (50, 100))])
    world = World(ps, 2, config=config)
    path, s, speed = agent
    controlled = world.add(
        Kind.CONTROLLED, np.array([path]), np.array([s]), np.array([speed]), [4.5], [1.8]
    )
    background = world.add(
        Kind.IDM,
        np.array([idm[0]]),
        np.array([idm[1]]),
        np.array([8.0]),
        [4.5],
        [1.8],
        idm=IDMParams(desired_speed=8.0),
    )
    return world, controlled, background


@pytest.mark.parametrize("yield_to_agents", [True, False])
def test_idm_vehicle_gives_way_to_a_controlled_one_only_if_configured(
    yield_to_agents: bool,
) -> None:
    # a controlled vehicle arrives at the crossing first, at constant speed: traffic that gives
    # way to agents stops before the crossing; traffic that does not drives on and hits it
    world, agent, idm = _agent_and_idm_car_at_a_crossing(
        WorldConfig(yield_to_agents=yield_to_agents), agent=(0, 27.0, 8.0), idm=(1, 25.0)
    )
    min_speed, collided = np.inf, False
    for _ in range(80):
        ev = world.step(agent, np.zeros((1, 2)))
        collided |= bool(ev.collided.any())
        if world.active[idm[0]]:
            min_speed = min(min_speed, float(world.speed[idm[0]]))
    assert collided != yield_to_agents
    if yield_to_agents:
        assert min_speed < 3.0


@pytest.mark.parametrize("footprint_in_path", [False, True])
def test_idm_vehicle_sees_a_car_standing_across_its_lane_only_by_its_footprint(
    footprint_in_path: bool,
) -> None:
    # a controlled car stands across the IDM car's lane, its centre 2.5 m off the lane's line
    # (beyond half the two widths + 0.3 m) and its front 0.65 m into the IDM car's width
    config = WorldConfig(yield_to_agents=False, footprint_in_path=footprint_in_path)
    world, agent, idm = _agent_and_idm_car_at_a_crossing(
        config, agent=(1, 47.5, 0.0), idm=(0, 20.0)
    )
    collided = False
    for _ in range(80):
        collided |= bool(world.step(agent, np.zeros((1, 2))).collided.any())
    assert collided != footprint_in_path
    if footprint_in_path:
        assert world.active[idm[0]] and world.speed[idm[0]] < 0.5  # it stopped before the car


def test_collision_events_say_whom_each_vehicle_hit() -> None:
    # the footprint case with the option off: the IDM car drives into the standing agent
    config = WorldConfig(yield_to_agents=False, footprint_in_path=False)
    world, agent, idm = _agent_and_idm_car_at_a_crossing(
        config, agent=(1, 47.5, 0.0), idm=(0, 20.0)
    )
    for _ in range(80):
        ev = world.step(agent, np.zeros((1, 2)))
        if ev.collided.any():
            break
    assert ev.collided[agent[0]] and ev.collided[idm[0]]
    assert ev.hit_traffic[agent[0]] and not ev.hit_controlled[agent[0]]
    assert ev.hit_controlled[idm[0]] and not ev.hit_traffic[idm[0]]
    np.testing.assert_array_equal(ev.collided, ev.hit_controlled | ev.hit_traffic)


def test_two_controlled_cars_that_meet_hit_a_controlled_vehicle() -> None:
    ps = PathSet.from_polylines([straight((0, 50), (100, 50)), straight((50, 0), (50, 100))])
    world = World(ps, 2)
    slots = world.add(
        Kind.CONTROLLED,
        np.array([0, 1]),
        np.array([40.0, 40.0]),
        np.array([8.0, 8.0]),
        [4.5, 4.5],
        [1.8, 1.8],
    )
    for _ in range(30):
        ev = world.step(slots, np.zeros((2, 2)))
        if ev.collided.any():
            break
    assert ev.hit_controlled[slots].all() and not ev.hit_traffic[slots].any()


def test_idm_vehicles_zip_at_a_merge_without_colliding() -> None:
    main = straight((0, 0), (200, 0))
    bend = np.linspace(0.0, 1.0, 30)
    ramp = np.concatenate(
        [np.stack([60.0 * bend, -20.0 * (1 - bend) ** 2], -1), [[200.0, 0.0]]]
    )  # a smooth ramp, tangent to the main road at x=60
    ps = PathSet.from_polylines([main, ramp])
    world = World(ps, 2)
    # both 50 m before the merge area, the ramp car slightly ahead
    world.add(
        Kind.IDM,
        np.array([0, 1]),
        np.array([10.0, 15.0]),
        np.array([10.0, 10.0]),
        np.full(2, 4.5),
        np.full(2, 1.8),
        idm=IDMParams(desired_speed=10.0),
    )
    gaps = []
    for _ in range(200):
        ev = world.step(np.zeros(0, dtype=np.int64), np.zeros((0, 2)))
        assert not ev.collided.any()
        if world.active.all() and (world.position[:, 0] > 70).all():
            gaps.append(abs(world.position[0, 0] - world.position[1, 0]) - 4.5)
    # once both are on the shared lane they keep at least the standstill gap
    assert gaps and min(gaps) > 1.5
    # the main-road car fell in behind the ramp car, which was nearer the merge
    assert world.s[0] < world.s[1] or not world.active.all()


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-6, 6),
            st.floats(-6, 6),
            st.floats(-np.pi, np.pi),
            st.floats(1, 8),
            st.floats(0.5, 3),
        ),
        min_size=2,
        max_size=6,
    )
)
def test_box_overlaps_match_corner_projections(boxes: list) -> None:
    # the closed-form separating axis test against projecting all corners on the 4 edge
    # normals (boxes apart when one's corners all lie beyond the other's on some axis)
    b = np.array(boxes)
    pos, hdg, length, width = b[:, :2], b[:, 2], b[:, 3], b[:, 4]
    out = box_overlaps(pos, hdg, length, width, np.ones(len(b), dtype=bool))
    corners = box_corners(pos, hdg, length, width)
    for i in range(len(b)):
        for j in range(len(b)):
            if i == j:
                continue
            axes = [(np.cos(h), np.sin(h)) for h in (hdg[i], hdg[j])]
            axes += [(-y, x) for x, y in axes]
            apart = False
            for ax in np.array(axes):
                pi, pj = corners[i] @ ax, corners[j] @ ax
                margin = max(pj.min() - pi.max(), pi.min() - pj.max())
                if abs(margin) < 1e-9:  # touching within rounding: either answer is right
                    apart = not out[i, j]
                    break
                apart |= margin > 0
            assert out[i, j] == (not apart)


def test_touching_boxes_overlap() -> None:
    # unit squares sharing the edge y = 0.5 touch (overlap); 1 mm further apart they do not
    pos = np.array([[0.0, 0.0], [0.0, 1.0], [3.0, 0.0], [3.0, 1.001]])
    out = box_overlaps(pos, np.zeros(4), np.ones(4), np.ones(4), np.ones(4, dtype=bool))
    assert out[0, 1] and not out[2, 3]


def test_idm_sees_vehicles_added_and_removed_between_steps() -> None:
    # the world caches per-population tables: a vehicle put in front of a cruising IDM car
    # between two steps must make it brake at once, and removing it must free the road again
    ps = PathSet.from_polylines([straight((0, 0), (400, 0))])
    world = World(ps, 3)
    car = world.add(
        Kind.IDM,
        np.array([0]),
        np.array([10.0]),
        np.array([10.0]),
        np.array([4.5]),
        np.array([1.8]),
        idm=IDMParams(desired_speed=10.0),
    )
    none = np.zeros(0, dtype=np.int64), np.zeros((0, 2))
    world.step(*none)
    free_accel = world.action[car[0], 0]
    assert abs(free_accel) < 0.1  # at its desired speed on a free road
    block = world.add(
        Kind.CONTROLLED,
        np.array([0]),
        np.array([world.s[car[0]] + 12.0]),
        np.array([0.0]),
        np.array([4.5]),
        np.array([1.8]),
    )
    world.step(block, np.zeros((1, 2)))
    assert world.action[car[0], 0] < -5.0  # hard braking for the car standing 7.5 m ahead
    world.remove(block)
    world.step(*none)
    assert world.action[car[0], 0] > 0.0  # free again: speeds back up


def test_step_collisions_match_box_overlaps() -> None:
    # the step's collision flags (cached half extents, shared pairwise offsets) equal the
    # pairwise box test on the same boxes
    rng = np.random.default_rng(6)  # 4 of the 10 boxes overlap another
    ps = PathSet.from_polylines([straight((0, 0), (100, 0)), straight((50, -50), (50, 50))])
    world = World(ps, 12)
    slots = world.add(
        Kind.CONTROLLED,
        rng.integers(0, 2, 10),
        rng.uniform(0, 100, 10),
        np.zeros(10),
        rng.uniform(3, 6, 10),
        rng.uniform(1.5, 2.2, 10),
    )
    ev = world.step(slots, np.zeros((10, 2)))
    expect = box_overlaps(
        world.position[slots],
        world.heading[slots],
        world.length[slots],
        world.width[slots],
        np.ones(10, dtype=bool),
    ).any(1)
    assert expect.sum() == 4
    assert ev.collided[slots].tolist() == expect.tolist()
