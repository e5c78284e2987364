"""The simulator's fast paths against the plain reference computations of
:mod:`envs.sim.reference` (the sparse giving-way rules against the dense ``[V, V]`` formulation,
path interpolation and windowed projection against interpolation over each path's points and
projection on a list of segments), and against plain numpy: the flat path tables against the
``[R, P]`` ones, free slots in the giving-way arrays, the nearest-point index by hand, and the
world's population counter."""

from __future__ import annotations

import numpy as np
import pytest

from envs.builders import procedural_map_data
from envs.sim.conflicts import yield_gaps
from envs.sim.paths import nearest_point
from envs.sim.reference import dense_yield_gaps, path_points, project_on_path
from envs.sim.traffic import _ScalarPaths
from envs.sim.world import Kind, World


@pytest.mark.parametrize("kind", ["intersection", "roundabout", "merge"])
def test_sparse_giving_way_matches_the_dense_rules(kind: str) -> None:
    data = procedural_map_data(kind)
    lengths = data.paths.length
    rng = np.random.default_rng(3)
    stops = follows = 0
    for _ in range(40):
        v = int(rng.integers(2, 30))
        path = rng.integers(data.paths.num_paths, size=v)
        s = rng.uniform(0.0, lengths[path])
        speed = rng.uniform(0.0, 12.0, v)
        length = rng.uniform(4.0, 5.0, v)
        yields = rng.random(v) < 0.8
        waited = np.where(rng.random(v) < 0.3, rng.uniform(0.0, 8.0, v), 0.0)
        accel = rng.uniform(1.0, 2.0, v)
        blocked = np.where(rng.random(v) < 0.5, rng.uniform(0.0, 30.0, v), np.inf)
        # half the cases: some vehicles (learning agents, say) are given way to by no one
        yielded_to = rng.random(v) < 0.7 if rng.random() < 0.5 else None
        got = yield_gaps(
            data.conflicts,
            path,
            s,
            speed,
            length,
            np.ones(v, dtype=bool),
            yields,
            waited,
            accel,
            yielded_to=yielded_to,
            blocked_at=blocked,
        )
        want = dense_yield_gaps(
            data.conflicts,
            path,
            s,
            speed,
            length,
            yields,
            waited,
            accel,
            blocked,
            yielded_to=yielded_to,
        )
        for g, w in zip(got, want, strict=True):
            assert g.shape == w.shape
            assert np.array_equal(g, w)
        if yielded_to is not None:
            assert not got[3][:, ~yielded_to].any()  # no one gives way to those left out
        stops += int(np.isfinite(want[0]).sum())
        follows += int(np.isfinite(want[1]).sum())
    # the cases were exercised (the merge map has neither a crossing nor a joining lane; the
    # roundabout's stops are its entries' giving way to the ring)
    assert stops > 0 or kind == "merge"
    assert follows > 0 or kind == "intersection"


@pytest.mark.parametrize("kind", ["intersection", "merge"])
def test_inactive_slots_neither_give_way_nor_are_given_way_to(kind: str) -> None:
    # free slots in the arrays change nothing for the others: the results over the active
    # slots are those of the active vehicles alone, and a free slot gives way to no one
    data = procedural_map_data(kind)
    rng = np.random.default_rng(11)
    gave = 0
    for _ in range(40):
        v = int(rng.integers(3, 25))
        path = rng.integers(data.paths.num_paths, size=v)
        s = rng.uniform(0.0, data.paths.length[path])
        speed, length = rng.uniform(0.0, 12.0, v), rng.uniform(4.0, 5.0, v)
        yields, waited = rng.random(v) < 0.8, rng.uniform(0.0, 3.0, v)
        active = rng.random(v) < 0.6
        got = yield_gaps(data.conflicts, path, s, speed, length, active, yields, waited)
        a = active.nonzero()[0]
        alone = yield_gaps(
            data.conflicts,
            path[a],
            s[a],
            speed[a],
            length[a],
            np.ones(len(a), dtype=bool),
            yields[a],
            waited[a],
        )
        for g, w in zip(got[:3], alone[:3], strict=True):
            assert np.array_equal(g[a], w)
        assert np.array_equal(got[3][np.ix_(a, a)], alone[3])
        free = ~active
        assert np.all(np.isinf(got[0][free])) and np.all(np.isinf(got[1][free]))
        assert not got[3][free].any() and not got[3][:, free].any()
        gave += int(alone[3].sum())
    assert gave > 0  # someone gave way among the active vehicles


def test_flat_path_tables_hold_the_path_tables() -> None:
    paths = procedural_map_data("roundabout").paths
    r, k = np.meshgrid(np.arange(paths.num_paths), np.arange(paths.stride), indexing="ij")
    flat = (r * paths.stride + k).ravel()
    x, y, sx, sy = paths.flat_segment.take(flat, axis=1)
    assert np.array_equal(np.stack([x, y], -1), paths.points.reshape(-1, 2))
    assert np.array_equal(np.stack([sx, sy], -1), paths.segment.reshape(-1, 2))
    _, _, c, s = paths.flat_direction.take(flat, axis=1)
    assert np.array_equal(c, np.cos(paths.heading).ravel())
    assert np.array_equal(s, np.sin(paths.heading).ravel())
    assert np.array_equal(paths.flat_minus_two_points, -2.0 * paths.points.reshape(-1, 2))
    assert np.array_equal(paths.flat_heading.take(flat), paths.heading.ravel())


def test_nearest_point_rounds_to_the_grid_and_stops_at_the_last_point() -> None:
    # points every 0.5 m: 0.24 m -> 0, 0.26 m -> 1, 0.75 m (1.5 points, to even) -> 2; 100 m is
    # past the last point (index 10 on the first path, 3 on the second)
    s = np.array([0.0, 0.24, 0.26, 0.75, 100.0, 100.0])
    last = np.array([10, 10, 10, 10, 10, 3])
    assert nearest_point(s, last).tolist() == [0, 0, 1, 2, 10, 3]


def test_population_counter_and_row_map() -> None:
    data = procedural_map_data("merge")
    world = World(data.paths, 6, conflicts=data.conflicts)
    g0 = world.generation
    slots = world.add(
        Kind.IDM,
        np.array([0, 1, 0]),
        np.array([0.0, 5.0, 30.0]),
        np.full(3, 5.0),
        np.full(3, 4.5),
        np.full(3, 1.8),
    )
    assert world.generation == g0 + 1
    world.remove(np.zeros(0, dtype=np.int64))  # nobody: nothing changes
    assert world.generation == g0 + 1
    world.remove(slots[1:2])
    assert world.generation == g0 + 2
    assert world.active_slots().tolist() == [slots[0], slots[2]]
    assert world.active_rows(np.array([slots[2], slots[0]])).tolist() == [1, 0]
    (dx, dy), d2 = world.pair_offsets()
    offset = world.position[slots[2]] - world.position[slots[0]]
    assert (dx[0, 1], dy[0, 1]) == tuple(offset) and dx[1, 0] == -offset[0]
    assert d2[0, 1] == offset[0] ** 2 + offset[1] ** 2 and d2[0, 0] == 0.0


@pytest.mark.parametrize("kind", ["intersection", "roundabout", "merge"])
def test_path_interpolation_matches_the_reference(kind: str) -> None:
    paths = procedural_map_data(kind).paths
    rng = np.random.default_rng(8)
    path = rng.integers(paths.num_paths, size=300)
    s = rng.uniform(-5.0, paths.length[path] + 5.0)  # some beyond either end: clipped
    pos, hdg = paths.interpolate(path, s)
    np.testing.assert_allclose(pos, path_points(paths, path, s), rtol=0.0, atol=1e-9)
    segment = np.minimum(np.clip(s, 0.0, None) // 0.5, paths.last_segment[path]).astype(int)
    assert np.array_equal(hdg, paths.heading[path, segment])
    # the observation's [C, K] form gives the same points as the [N] form
    grid, _ = paths.sample(
        (path * paths.stride)[:, None],
        paths.length[path][:, None],
        paths.last_segment[path][:, None],
        s[:, None] + np.arange(3.0)[None, :],
    )
    assert np.array_equal(grid[:, :, 0].T, pos)
    # the placement tries' Python-float copy gives the same values, bit for bit
    scalar = _ScalarPaths(paths)
    points = [scalar.point(int(r), float(sn)) for r, sn in zip(path, s, strict=True)]
    assert np.array_equal(np.array(points), pos)


@pytest.mark.parametrize("kind", ["intersection", "roundabout"])
def test_windowed_projection_matches_the_reference(kind: str) -> None:
    paths = procedural_map_data(kind).paths
    rng = np.random.default_rng(9)
    n = 200
    path = rng.integers(paths.num_paths, size=n)
    s_true = rng.uniform(0.0, paths.length[path])
    on_path, hdg = paths.interpolate(path, s_true)
    lateral = rng.uniform(-1.0, 1.0, n)
    position = on_path + lateral[:, None] * np.stack([-np.sin(hdg), np.cos(hdg)], -1)
    guess = s_true + rng.uniform(-2.0, 2.0, n)  # the last arc length: near the true one
    s, lat = paths.project(path, position, guess)
    want = np.array(
        [
            project_on_path(paths, int(r), p, g)
            for r, p, g in zip(path, position, guess, strict=True)
        ]
    )
    np.testing.assert_allclose(s, want[:, 0], rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(lat, want[:, 1], rtol=0.0, atol=1e-9)
    assert np.abs(lat).max() > 0.5  # off the path to both sides
    assert (lat < 0).any() and (lat > 0).any()
