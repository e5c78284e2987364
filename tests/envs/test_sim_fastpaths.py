"""The simulator's fast paths against plain reference computations: the sparse giving-way
rules against the dense ``[V, V]`` formulation they replaced, the stacked collision test against
:func:`pair_overlaps`, the flat path tables against the ``[R, P]`` ones, free slots in the
giving-way arrays, the nearest-point index by hand, and the world's population counter."""

from __future__ import annotations

import numpy as np
import pytest

from envs.builders import procedural_map_data
from envs.sim.collision import box_axes, pair_overlaps, stacked_overlaps
from envs.sim.conflicts import yield_gaps
from envs.sim.paths import nearest_point
from envs.sim.world import Kind, World


def dense_yield_gaps(
    conflict,
    path,
    s,
    speed,
    length,
    yields,
    waited,
    max_accel,
    blocked_at,
    horizon=40.0,
    time_horizon=8.0,
    margin=1.0,
):
    """The giving-way rules of :func:`yield_gaps` on dense ``[V, V]`` tables, written plainly."""
    v = len(s)
    zone = conflict[path[:, None], path[None, :]]
    cs, ce = zone[..., 0], zone[..., 1]
    pair = ~np.eye(v, dtype=bool) & np.isfinite(cs)
    is_merge = zone[..., 2] == 1.0
    cross, merge = pair & ~is_merge, pair & is_merge
    ce_margin = ce + margin
    lower = np.arange(v)[None, :] < np.arange(v)[:, None]
    accel = np.broadcast_to(max_accel, (v,))[:, None]
    with np.errstate(invalid="ignore"):
        front, rear = s + 0.5 * length, s - 0.5 * length
        d = cs - front[:, None]
        reached, ahead_of = d <= 0.0, d > 0.0
        inside = cross & reached & (rear[:, None] <= ce_margin)
        committed = inside.any(axis=1)
        entered_other = reached.T | committed[None, :]
        vv = speed[:, None]
        eta = (np.sqrt(vv * vv + 2.0 * accel * np.maximum(d, 0.0)) - vv) / accel
        key = np.where(pair & ahead_of, eta, np.inf).min(axis=1)
        key = np.where(key < np.inf, key, 0.0) - waited
        rank = np.empty(v, dtype=np.int64)
        rank[np.argsort(key, kind="stable")] = np.arange(v)
        other_first = entered_other | (rank[None, :] < rank[:, None])
        other_first &= entered_other | (blocked_at[None, :] > d.T)
        near = d < horizon
        gives = yields[:, None] & ahead_of & near & (rear[None, :] <= ce_margin.T)
        eta_other, d_other = eta.T, d.T
        must = cross & gives & other_first & (eta_other < time_horizon) & ~committed[:, None]
        before = d - margin
        stop = np.where(must, before, np.inf).min(axis=1)
        end = stop + margin
        blocking = (
            cross
            & ahead_of
            & (d < end[:, None])
            & ((ce - front[:, None]) > (end - length)[:, None])
        )
        stop = np.minimum(stop, np.where(blocking, before, np.inf).min(axis=1))
        ahead = (d_other < d) | ((d_other == d) & lower)
        follow = merge & gives & ahead & near.T
        fgap = np.where(follow, d - d_other - length[None, :], np.inf)
    j = np.argmin(fgap, axis=1)
    follow_gap = fgap[np.arange(v), j]
    return stop, follow_gap, np.where(follow_gap < np.inf, speed[j], 0.0), must | follow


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
            blocked_at=blocked,
        )
        want = dense_yield_gaps(
            data.conflicts, path, s, speed, length, yields, waited, accel, blocked
        )
        for g, w in zip(got, want, strict=True):
            assert g.shape == w.shape
            assert np.array_equal(g, w)
        stops += int(np.isfinite(want[0]).sum())
        follows += int(np.isfinite(want[1]).sum())
    # the cases were exercised (the merge map has no crossing)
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


def test_stacked_overlaps_match_pair_overlaps() -> None:
    rng = np.random.default_rng(5)
    p = 400
    offset = rng.uniform(-4.0, 4.0, (p, 2))
    heading = rng.uniform(-np.pi, np.pi, 2 * p)
    half = np.stack([rng.uniform(1.5, 2.6, 2 * p), rng.uniform(0.7, 1.1, 2 * p)], -1)
    axes = box_axes(heading)
    want = pair_overlaps(offset, axes[:p], axes[p:], half[:p], half[p:])
    got = stacked_overlaps(np.concatenate([offset, offset]), axes, half)
    assert 0 < want.sum() < p  # both outcomes occur
    assert np.array_equal(got, want)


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
