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

from envs.sim.paths import DS, PathSet


def conflict_table(paths: PathSet, threshold: float = 1.5) -> np.ndarray:
    """Arc lengths of the conflict point of every ordered pair of paths.

    Args:
        paths: ``R`` paths.
        threshold: metres; closer than this counts as a shared area.

    Returns:
        ``[R, R]`` float64: entry ``[a, b]`` is the arc length (metres) on path ``a`` of its
        conflict point with path ``b``; NaN where they do not conflict and on the diagonal.
    """
    step = 2  # every second point, 1 m apart, is enough to find areas of 1.5 m
    r = paths.num_paths
    table = np.full((r, r), np.nan)
    pts = [paths.points[i, : paths.num_points[i] : step] for i in range(r)]
    lo = np.array([p.min(0) for p in pts]) - threshold
    hi = np.array([p.max(0) for p in pts]) + threshold
    for a in range(r):
        for b in range(a + 1, r):
            if np.any(lo[a] > hi[b]) or np.any(lo[b] > hi[a]):
                continue
            pa, pb = pts[a], pts[b]
            dist = np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=-1)
            close = dist < threshold
            n = min(len(pa), len(pb))
            same = np.linalg.norm(pa[:n] - pb[:n], axis=-1) < threshold
            if same[0]:  # shared start: ignore the common prefix on both paths
                k = int(np.argmin(same)) if not same.all() else n
                close[:k, :] = False
                close[:, :k] = False
            if not close.any():
                continue
            ia, ib = np.nonzero(close)
            best = np.argmin(ia + ib)
            table[a, b] = ia[best] * step * DS
            table[b, a] = ib[best] * step * DS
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
