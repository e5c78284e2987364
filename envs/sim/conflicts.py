"""Conflict areas between paths and who yields there.

Two paths conflict where they come closer than ``threshold`` metres (2.5 m: two cars' bodies
are still apart there, while neighbouring lanes 3.5 m apart never conflict) outside a shared
start: a crossing, or the point where two paths merge into one lane. Each unordered pair of
paths gets at most one conflict point, the one earliest along both paths; :func:`conflict_table`
stores its arc length on each path. At run time :func:`yield_gaps` decides, for every pair of
vehicles approaching the same zone, which one goes first: at a crossing the one that has
already entered (or is inside another crossing), else the one with the smaller priority key
(its arrival time at its nearest zone, accelerating from its current speed, less the time it
has already waited; ties: the lower slot index); the other stops before the zone. At a merge
the vehicle nearer the merge point goes first and the other follows it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from envs.sim.paths import DS, PathSet


def conflict_table(paths: PathSet, threshold: float = 2.5, max_zone: float = 12.0,
                   merge_angle: float = np.pi / 4) -> np.ndarray:
    """Arc lengths where the conflict zone of every ordered pair of paths begins and ends.

    Points 1 m apart along every path go into one KD-tree; pairs of points of two paths closer
    than ``threshold`` form their shared areas. Where two paths start together (within
    ``threshold``), the common prefix is ignored on both (routes that share their first lanes
    and then part). The conflict point of a pair is its closest pair of points with the smallest
    summed index, i.e. where the shared area begins; on each path the zone ends at its last
    shared point at most ``max_zone`` metres further (a crossing is a few metres long; after a
    merge the vehicles follow each other and car-following takes over).

    Args:
        paths: ``R`` paths.
        threshold: metres; closer than this counts as a shared area.
        max_zone: metres, the longest zone.
        merge_angle: radians; zones where the paths' directions differ by less are merges.

    Returns:
        ``[R, R, 3]`` float64: entry ``[a, b]`` holds the arc lengths (metres) on path ``a``
        where its zone shared with path ``b`` begins and ends, and 1.0 for a merge (0.0 for a
        crossing); NaN where they do not conflict and on the diagonal.
    """
    step = 2  # every second point: 1 m apart
    r = paths.num_paths
    table = np.full((r, r, 3), np.nan)
    counts = (paths.num_points - 1) // step + 1
    owner = np.repeat(np.arange(r), counts)
    local = np.arange(len(owner)) - np.repeat(np.cumsum(counts) - counts, counts)
    pts = paths.points[owner, local * step]
    pairs = cKDTree(pts).query_pairs(threshold, output_type="ndarray")
    if not len(pairs):
        return table
    pa, pb = owner[pairs[:, 0]], owner[pairs[:, 1]]
    ia, ib = local[pairs[:, 0]], local[pairs[:, 1]]
    keep = pa != pb
    swap = pa > pb
    pa, pb = np.where(swap, pb, pa)[keep], np.where(swap, pa, pb)[keep]
    ia, ib = np.where(swap, ib, ia)[keep], np.where(swap, ia, ib)[keep]
    # common prefixes of paths that start together
    prefix = np.zeros((r, r), dtype=np.int64)
    starts = paths.points[:, 0]
    for a, b in cKDTree(starts).query_pairs(threshold, output_type="ndarray"):
        n = int(min(counts[a], counts[b]))
        same = np.linalg.norm(paths.points[a, : n * step : step]
                              - paths.points[b, : n * step : step], axis=-1) < threshold
        k = n if same.all() else int(np.argmin(same))
        prefix[a, b] = prefix[b, a] = k
    k = prefix[pa, pb]
    ok = (ia >= k) & (ib >= k)
    pa, pb, ia, ib = pa[ok], pb[ok], ia[ok], ib[ok]
    if not len(pa):
        return table
    order = np.lexsort((ia + ib, pb, pa))
    pa, pb, ia, ib = pa[order], pb[order], ia[order], ib[order]
    first = np.concatenate([[True], (pa[1:] != pa[:-1]) | (pb[1:] != pb[:-1])])
    group = np.cumsum(first) - 1
    a0, b0 = ia[first][group], ib[first][group]
    cap = int(max_zone / (step * DS))
    a_end = np.where((ia >= a0) & (ia <= a0 + cap), ia, a0)
    b_end = np.where((ib >= b0) & (ib <= b0 + cap), ib, b0)
    starts_at = np.flatnonzero(first)
    a_end = np.maximum.reduceat(a_end, starts_at)
    b_end = np.maximum.reduceat(b_end, starts_at)
    ga, gb = pa[first], pb[first]
    ha = paths.heading[ga, ia[first] * step]
    hb = paths.heading[gb, ib[first] * step]
    merge = (np.abs((ha - hb + np.pi) % (2 * np.pi) - np.pi) < merge_angle).astype(np.float64)
    table[ga, gb, :2] = np.stack([ia[first], a_end], -1) * step * DS
    table[gb, ga, :2] = np.stack([ib[first], b_end], -1) * step * DS
    table[ga, gb, 2] = table[gb, ga, 2] = merge
    return table


def yield_gaps(
    conflict: np.ndarray,
    path: np.ndarray,
    s: np.ndarray,
    speed: np.ndarray,
    length: np.ndarray,
    active: np.ndarray,
    yields: np.ndarray,
    waited: np.ndarray | None = None,
    max_accel: np.ndarray | float = 1.5,
    blocked_at: np.ndarray | None = None,
    horizon: float = 40.0,
    time_horizon: float = 8.0,
    stop_margin: float = 1.0,
    zone: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where each vehicle must stop or whom it must follow to give way.

    Crossings: of two vehicles approaching one zone, the one that has entered it (or any zone:
    it is committed to finish its crossing) goes first, else the one that arrives earlier; the
    other stops ``stop_margin`` before the zone, and until the first one's rear has left it.
    No vehicle stops with its body inside a crossing zone: it stops before it instead.
    Merges: the vehicle nearer the merge point goes first and the other follows it as if it
    already drove ahead on its own path (gap: the difference of their distances to the merge).

    Args:
        conflict: ``[R, R, 3]`` from :func:`conflict_table`.
        path: ``[V]`` path index per vehicle slot.
        s: ``[V]`` metres, arc length of each vehicle's centre on its path.
        speed: ``[V]`` m/s.
        length: ``[V]`` metres.
        active: ``[V]`` bool, slots holding a vehicle.
        yields: ``[V]`` bool, vehicles that give way (others, e.g. learning agents, never do,
            but others still give way to them).
        waited: ``[V]`` seconds each vehicle has stood; it is subtracted from the arrival
            time, so a waiting vehicle is not starved by a stream of faster ones.
        max_accel: m/s², scalar or ``[V]``, used for the arrival time of slow vehicles.
        blocked_at: ``[V]`` metres from each vehicle's front to the obstacle ahead of it (inf
            when none); a vehicle held up before a zone by another vehicle makes no one wait
            there (only the first of a queue claims the zone).
        horizon: metres; zones further than this ahead are ignored.
        time_horizon: seconds; a vehicle arriving later than this does not make others wait.
        stop_margin: metres to stop before a zone.
        zone: ``conflict[path[:, None], path[None, :]]`` if the caller has it already.

    Returns:
        ``(stop [V], follow_gap [V], follow_speed [V], gives_way [V, V])``: metres from the front
        to the stopping point (inf: none); metres to the rear of the vehicle followed at a
        merge (inf: none) and its speed in m/s; whether the row vehicle gives way to the
        column vehicle.
    """
    v = len(path)
    if v == 0:
        empty = np.zeros(0)
        return empty, empty, empty, np.zeros((0, 0), dtype=bool)
    if zone is None:
        zone = conflict[path[:, None], path[None, :]]  # [V, V, 3] zone on the row's path
    cs, ce, merge = zone[..., 0], zone[..., 1], zone[..., 2] == 1.0
    front = s + 0.5 * length
    rear = s - 0.5 * length
    d = cs - front[:, None]  # row vehicle's front to the zone start
    d_other = d.T  # the column vehicle's distance to the same zone
    pair = active[:, None] & active[None, :] & ~np.eye(v, dtype=bool) & np.isfinite(cs)
    cross = pair & ~merge
    inside = cross & (d <= 0.0) & (rear[:, None] <= ce + stop_margin)  # row is in that zone
    committed = inside.any(axis=1)  # in a crossing: finishes it, gives way no more
    cleared_other = rear[None, :] > ce.T + stop_margin
    entered_other = (d_other <= 0.0) | committed[None, :]
    # time to reach the zone accelerating from the current speed, minus the time waited
    a = np.broadcast_to(np.asarray(max_accel, dtype=np.float64), (v,))[:, None]
    dd = np.maximum(d, 0.0)
    vv = speed[:, None]
    eta = (np.sqrt(vv * vv + 2.0 * a * dd) - vv) / a
    # one priority key per vehicle (a total order, so waits never go round in a circle): the
    # arrival time at its nearest zone ahead, less the time it has waited
    key = np.where(pair & (d > 0.0), eta, np.inf).min(axis=1)
    key = np.where(np.isfinite(key), key, 0.0)
    if waited is not None:
        key = key - waited
    order = np.arange(v)
    lower = order[None, :] < order[:, None]
    k_row, k_col = key[:, None], key[None, :]
    other_first = entered_other | (k_col < k_row) | ((k_col == k_row) & lower)
    eta_other = eta.T
    if blocked_at is not None:
        other_first &= entered_other | (blocked_at[None, :] > d_other)
    gives = yields[:, None] & (d > 0.0) & (d < horizon) & ~cleared_other
    must = cross & gives & ~committed[:, None] & other_first & (eta_other < time_horizon)
    stop = np.where(must, d - stop_margin, np.inf).min(axis=1)
    # never stand inside a crossing zone: stop before the first one the body would reach
    end = stop + stop_margin
    zone_end = ce - front[:, None]
    blocking = cross & (d > 0.0) & (d < end[:, None]) & (zone_end > (end - length)[:, None])
    stop = np.minimum(stop, np.where(blocking, d - stop_margin, np.inf).min(axis=1))
    # merges: follow whoever is nearer the merge point
    ahead = (d_other < d) | ((d_other == d) & lower)
    follow = pair & merge & gives & ahead & (d_other < horizon)
    fgap = np.where(follow, d - d_other - length[None, :], np.inf)
    j = np.argmin(fgap, axis=1)
    rows = np.arange(v)
    follow_gap = fgap[rows, j]
    follow_speed = np.where(np.isfinite(follow_gap), speed[j], 0.0)
    return stop, follow_gap, follow_speed, must | follow
