"""Conflict areas between paths and who yields there.

Two paths conflict where they come closer than ``threshold`` metres outside a shared start (a
crossing, or the point where two paths merge into one lane). Each unordered pair of paths gets
at most one conflict point, the one earliest along both paths; :func:`conflict_table` stores its
arc length on each path. At run time :func:`yield_gaps` decides, for every pair of vehicles
approaching the same conflict point, which one goes first: the one that has already entered,
else the one that arrives earlier at its current speed (ties: the lower slot index). The other
treats a standing obstacle just before the conflict point.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from envs.sim.paths import DS, PathSet


def conflict_table(paths: PathSet, threshold: float = 1.5) -> np.ndarray:
    """Arc lengths of the conflict point of every ordered pair of paths.

    Points 1 m apart along every path go into one KD-tree; pairs of points of two paths closer
    than ``threshold`` form their shared areas. Where two paths start together (within
    ``threshold``), the common prefix is ignored on both (routes that share their first lanes
    and then part). The conflict point of a pair is its closest pair of points with the smallest
    summed index, i.e. where the shared area begins.

    Args:
        paths: ``R`` paths.
        threshold: metres; closer than this counts as a shared area.

    Returns:
        ``[R, R]`` float64: entry ``[a, b]`` is the arc length (metres) on path ``a`` of its
        conflict point with path ``b``; NaN where they do not conflict and on the diagonal.
    """
    step = 2  # every second point: 1 m apart
    r = paths.num_paths
    table = np.full((r, r), np.nan)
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
    table[pa[first], pb[first]] = ia[first] * step * DS
    table[pb[first], pa[first]] = ib[first] * step * DS
    return table


def yield_gaps(
    conflict: np.ndarray,
    path: np.ndarray,
    s: np.ndarray,
    speed: np.ndarray,
    length: np.ndarray,
    active: np.ndarray,
    yields: np.ndarray,
    horizon: float = 40.0,
    time_horizon: float = 8.0,
    stop_margin: float = 1.0,
) -> np.ndarray:
    """Distance from each vehicle's front to the point where it must stop to give way.

    Args:
        conflict: ``[R, R]`` from :func:`conflict_table`.
        path: ``[V]`` path index per vehicle slot.
        s: ``[V]`` metres, arc length of each vehicle's centre on its path.
        speed: ``[V]`` m/s.
        length: ``[V]`` metres.
        active: ``[V]`` bool, slots holding a vehicle.
        yields: ``[V]`` bool, vehicles that give way (others, e.g. learning agents, never do,
            but others still give way to them).
        horizon: metres; conflicts further than this ahead are ignored.
        time_horizon: seconds; a vehicle arriving later than this does not make others wait.
        stop_margin: metres to stop before the conflict point.

    Returns:
        ``[V]`` metres to the stopping point, ``inf`` where the vehicle need not give way.
    """
    v = len(path)
    cs = conflict[path[:, None], path[None, :]]  # [V, V] arc of the conflict on the row's path
    front = s + 0.5 * length
    d = cs - front[:, None]  # row vehicle's front to the conflict point
    d_other = d.T  # the column vehicle's distance to the same conflict point
    cleared_other = (d_other + length[None, :]) < -stop_margin
    entered_other = d_other <= 0.0
    eta = np.maximum(d, 0.0) / np.maximum(speed[:, None], 0.5)
    eta_other = eta.T
    order = np.arange(v)
    tie = (eta_other == eta) & (order[None, :] < order[:, None])
    other_first = entered_other | (eta_other < eta) | tie
    pair = active[:, None] & active[None, :] & ~np.eye(v, dtype=bool) & np.isfinite(cs)
    must = (pair & yields[:, None] & (d > 0.0) & (d < horizon) & ~cleared_other & other_first
            & (eta_other < time_horizon))
    gaps = np.where(must, d - stop_margin, np.inf)
    return gaps.min(axis=1) if v else np.zeros(0)
