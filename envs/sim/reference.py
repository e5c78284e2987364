"""Plain reference computations of the simulator's fast paths, written as the rules read.

The step computes the same quantities with cheaper data layouts (pair lists instead of dense
``[V, V]`` tables, flat path tables gathered by one index, a search window around the last arc
length); ``tests/envs/test_sim_fastpaths.py`` checks each fast path against the function here.
Nothing in the step calls this module.
"""

from __future__ import annotations

import numpy as np

from envs.sim.collision import box_axes, pair_overlaps
from envs.sim.paths import DS, PathSet


def path_points(paths: PathSet, path: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``[N, 2]`` metres, the points at arc lengths ``s`` (``[N]`` metres, clipped to the path)
    on paths ``path`` (``[N]``): linear interpolation between the path points, point ``k`` at
    ``k * DS`` (:meth:`PathSet.sample`)."""
    out = np.empty((len(path), 2))
    for n, (r, sn) in enumerate(zip(path, s, strict=True)):
        arc = DS * np.arange(paths.num_points[r])
        pts = paths.points[r, : paths.num_points[r]]
        sn = min(max(sn, 0.0), arc[-1])
        out[n] = np.interp(sn, arc, pts[:, 0]), np.interp(sn, arc, pts[:, 1])
    return out


def project_on_path(
    paths: PathSet,
    path: int,
    position: np.ndarray,
    s_guess: float,
    behind: float = 4.0,
    ahead: float = 16.0,
) -> tuple[float, float]:
    """Arc length (metres) and signed lateral offset (metres, left +) of ``position`` (``[2]``)
    on the nearest segment of path ``path`` that starts within ``[s_guess - behind, s_guess +
    ahead]`` (:meth:`PathSet.project`, one vehicle at a time, over a list of segments).

    Segment ``k`` spans arc lengths ``k * DS`` to ``(k + 1) * DS``, and a position's parameter
    on it is its offset from point ``k`` along the segment over ``DS²``, as the path's arc
    length is defined (the points are ``DS`` apart along the original polyline; the chord
    between them is shorter on a curve).
    """
    pts = paths.points[path, : paths.num_points[path]]
    first = max(round(s_guess / DS) - int(behind / DS), 0)
    last = min(round(s_guess / DS) + int(ahead / DS), len(pts) - 2)
    a, b = pts[first : last + 1], pts[first + 1 : last + 2]
    seg = b - a
    t = np.clip(((position - a) * seg).sum(-1) / (DS * DS), 0.0, 1.0)
    foot = a + seg * t[:, None]
    dist = np.linalg.norm(position - foot, axis=-1)
    k = int(dist.argmin())
    off = position - a[k]
    side = np.sign(seg[k, 0] * off[1] - seg[k, 1] * off[0])
    return (first + k + t[k]) * DS, side * dist[k]


def box_overlaps(
    position: np.ndarray,
    heading: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    active: np.ndarray,
) -> np.ndarray:
    """Which pairs of boxes overlap (the world's collision test over all pairs).

    Only pairs whose centres are closer than the sum of their half-diagonals are tested
    (:func:`~envs.sim.collision.pair_overlaps`).

    Args:
        position: ``[N, 2]`` box centres, metres.
        heading: ``[N]`` radians.
        length, width: ``[N]`` metres.
        active: ``[N]`` bool; inactive boxes overlap nothing.

    Returns:
        ``[N, N]`` bool, symmetric, False on the diagonal.
    """
    n = len(position)
    out = np.zeros((n, n), dtype=bool)
    reach = 0.5 * np.hypot(length, width)
    diff = position[None] - position[:, None]  # [N, N, 2] row box to column box
    d2 = (diff * diff).sum(-1)
    near = np.triu(d2 < (reach[:, None] + reach[None]) ** 2, 1) & active[:, None] & active[None]
    a, b = np.nonzero(near)
    if not len(a):
        return out
    axes = box_axes(heading)
    half = 0.5 * np.stack([length, width], -1)
    hit = pair_overlaps(diff[a, b], axes[a], axes[b], half[a], half[b])
    out[a[hit], b[hit]] = True
    out[b[hit], a[hit]] = True
    return out


def dense_yield_gaps(
    conflict: np.ndarray,
    path: np.ndarray,
    s: np.ndarray,
    speed: np.ndarray,
    length: np.ndarray,
    yields: np.ndarray,
    waited: np.ndarray,
    max_accel: np.ndarray | float,
    blocked_at: np.ndarray,
    horizon: float = 40.0,
    time_horizon: float = 8.0,
    margin: float = 1.0,
    yielded_to: np.ndarray | None = None,
    merge_gap: float = 3.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The giving-way rules of :func:`~envs.sim.conflicts.yield_gaps` on dense ``[V, V]``
    tables (row vehicle, column vehicle), for ``V`` active vehicles; arguments and results as
    there."""
    v = len(s)
    zone = conflict[path[:, None], path[None, :]]
    cs, ce = zone[..., 0], zone[..., 1]
    pair = ~np.eye(v, dtype=bool) & np.isfinite(cs)
    is_merge = zone[..., 2] == 1.0
    cross, merge = pair & ~is_merge, pair & is_merge
    joins = merge & (zone[..., 3] == 1.0)  # the row joins the column's lane
    main = joins.T  # the column joins the row's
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
        if yielded_to is not None:
            gives &= yielded_to[None, :]
        eta_other, d_other = eta.T, d.T
        must = cross & gives & other_first & (eta_other < time_horizon) & ~committed[:, None]
        before = d - margin
        ahead = (d_other < d) | ((d_other == d) & lower)  # the column is nearer the merge point
        join = joins & gives & ~ahead & ~committed[:, None] & (eta_other < merge_gap)
        join &= blocked_at[None, :] > d_other
        stop = np.where(must | join, before, np.inf).min(axis=1)
        end = stop + margin
        blocking = (
            cross
            & ahead_of
            & (d < end[:, None])
            & ((ce - front[:, None]) > (end - length)[:, None])
        )
        stop = np.minimum(stop, np.where(blocking, before, np.inf).min(axis=1))
        follow = merge & gives & ahead & near.T & (~main | reached.T)
        fgap = np.where(follow, d - d_other - length[None, :], np.inf)
    j = np.argmin(fgap, axis=1)
    follow_gap = fgap[np.arange(v), j]
    return stop, follow_gap, np.where(follow_gap < np.inf, speed[j], 0.0), must | join | follow
