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
where one path joins the other's lane (a roundabout's entry joining the ring, a turn or a ramp
joining a through lane: :func:`joining_paths`) the joining vehicle gives way: it stops before
the zone while a vehicle on the main road would reach it within ``merge_gap`` seconds, and the
main road's vehicles follow a joining one only once it has reached the zone. At other merges
the vehicle nearer the merge point goes first and the other follows it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from envs.angles import wrap_angle
from envs.sim.paths import DS, PathSet


def conflict_table(
    paths: PathSet, threshold: float = 2.5, max_zone: float = 12.0, merge_angle: float = np.pi / 4
) -> np.ndarray:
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
        merge_angle: radians; zones where the paths' directions differ by less at the zone's
            end are merges.

    Returns:
        ``[R, R, 4]`` float64: entry ``[a, b]`` holds the arc lengths (metres) on path ``a``
        where its zone shared with path ``b`` begins and ends, 1.0 for a merge (0.0 for a
        crossing), and 1.0 where path ``a`` joins path ``b``'s lane there (it gives way;
        :func:`joining_paths`; else 0.0); NaN where they do not conflict and on the diagonal.
    """
    step = 2  # every second point: 1 m apart
    r = paths.num_paths
    table = np.full((r, r, CONFLICT_FIELDS), np.nan)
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
        same = (
            np.linalg.norm(
                paths.points[a, : n * step : step] - paths.points[b, : n * step : step], axis=-1
            )
            < threshold
        )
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
    # merge or crossing by the directions where the zone ends: merging paths approach each
    # other at any angle (a roundabout's entries meet the ring at 47 degrees where they come
    # within the threshold) but end in one lane, crossing ones leave at the angle they met
    ha = paths.heading[ga, a_end * step]
    hb = paths.heading[gb, b_end * step]
    merge = (np.abs(wrap_angle(ha - hb)) < merge_angle).astype(np.float64)
    table[ga, gb, :2] = np.stack([ia[first], a_end], -1) * step * DS
    table[gb, ga, :2] = np.stack([ib[first], b_end], -1) * step * DS
    table[ga, gb, 2] = table[gb, ga, 2] = merge
    table[ga, gb, 3] = table[gb, ga, 3] = 0.0
    a, b = np.nonzero(table[..., 2] == 1.0)
    table[a, b, 3] = joining_paths(
        paths, a, b, table[a, b, 0], table[a, b, 1], table[b, a, 0], table[b, a, 1]
    )
    return table


CONFLICT_FIELDS = 4
"""Values per ordered pair of paths in :func:`conflict_table`: zone start, zone end (metres),
merge, joins."""


def joining_paths(
    paths: PathSet,
    path: np.ndarray,
    other: np.ndarray,
    zone_start: np.ndarray,
    zone_end: np.ndarray,
    other_start: np.ndarray,
    other_end: np.ndarray,
    shared: float = 4.0,
    margin: float = np.radians(10.0),
) -> np.ndarray:
    """``[N]`` 1.0 where ``path`` joins ``other``'s lane at their merge (else 0.0).

    The lane after a merge continues the main road: traced back from the zone's end with the
    curvature of the zone's last ``shared`` metres (where both paths are in one lane), it
    arrives at the zone's start in the main road's direction, while a joining path comes in at
    an angle to it (a roundabout's entry at 47 degrees to the ring, a turn or a ramp). ``path``
    joins where its deviation from that direction exceeds ``other``'s by more than ``margin``;
    two paths that come in alike (two ramps, two turns) join neither, and the nearer vehicle
    goes first there.

    Args:
        paths: the paths.  path, other: ``[N]`` path indices of merging pairs.
        zone_start, zone_end: ``[N]`` metres, the zone on ``path``.
        other_start, other_end: ``[N]`` metres, the zone on ``other``.
        shared: metres.  margin: radians.
    """

    def heading(p: np.ndarray, at: np.ndarray) -> np.ndarray:
        return paths.interpolate(p, at)[1]

    end = heading(path, zone_end)
    turn = wrap_angle(end - heading(path, zone_end - shared))
    curvature = turn / shared  # 1/m, signed, the shared lane's

    def deviation(p: np.ndarray, start: np.ndarray, stop: np.ndarray) -> np.ndarray:
        lane = end - curvature * (stop - start)  # the lane's direction traced back to start
        return np.abs(wrap_angle(heading(p, start) - lane))

    own = deviation(path, zone_start, zone_end)
    theirs = deviation(other, other_start, other_end)
    return (own > theirs + margin).astype(np.float64)


@dataclass(frozen=True, eq=False)
class PairTables:
    """What :func:`yield_gaps` needs that changes only when vehicles come or go, over the ``P``
    *pairs* of ``V`` vehicles: ordered pairs (row vehicle, column vehicle) of two different
    active vehicles whose paths conflict, in row-major order. Giving way is decided on these
    ``[P]`` arrays only (no other pair ever gives way), with per-row results reduced over each
    row's run of pairs.

    Attributes:
        size: ``V``.
        index: ``[P]`` int, ``row * V + column``.  row, col: ``[P]`` int.
        transpose: ``[P]`` int, the position of the pair (column, row) (the relation is
            symmetric).
        cs, ce: ``[P]`` metres, where the zone of the row vehicle's path shared with the column
            vehicle's path begins and ends on the row's path.
        ce_margin: ``[P]`` ``ce + stop_margin``.
        cross: ``[P]`` bool, the zone is a crossing.  merge: it is a merge.
        joins: ``[P]`` bool, a merge where the row's path joins the column's lane (the row
            gives way).  main: one where the column's path joins the row's.
        lower: ``[P]`` bool, the column index is below the row index.
        accel, accel2: ``[P]`` m/s², the row vehicle's ``max_accel`` and twice it.
        rows: ``[R]`` int, the rows that have pairs.  starts: ``[R]`` int, each one's first pair.
        row_start: ``[V]`` int, ``V * row``, the flat index of each row of a ``[V, V]`` array.
        order: ``[V]`` int, ``arange(V)``.
        stop_margin: metres, the margin the tables were built with.
        any_cross, any_merge, any_join: whether ``cross`` (``merge``, ``joins``) holds anywhere.
    """

    size: int
    index: np.ndarray
    row: np.ndarray
    col: np.ndarray
    transpose: np.ndarray
    cs: np.ndarray
    ce: np.ndarray
    ce_margin: np.ndarray
    cross: np.ndarray
    merge: np.ndarray
    joins: np.ndarray
    main: np.ndarray
    lower: np.ndarray
    accel: np.ndarray
    accel2: np.ndarray
    rows: np.ndarray
    starts: np.ndarray
    row_start: np.ndarray
    order: np.ndarray
    stop_margin: float
    any_cross: bool
    any_merge: bool
    any_join: bool


def pair_tables(
    conflict: np.ndarray,
    path: np.ndarray,
    active: np.ndarray,
    max_accel: np.ndarray | float = 1.5,
    stop_margin: float = 1.0,
    zone: np.ndarray | None = None,
) -> PairTables:
    """The :class:`PairTables` of ``V`` vehicles.

    Args:
        conflict: ``[R, R, 4]`` from :func:`conflict_table`.
        path: ``[V]`` path index per vehicle.  active: ``[V]`` bool, slots holding a vehicle.
        max_accel: m/s², scalar or ``[V]``.  stop_margin: metres.
        zone: ``conflict[path[:, None], path[None, :]]`` if the caller has it already.
    """
    v = len(path)
    if zone is None:
        zone = conflict[path[:, None], path[None, :]]  # [V, V, 4] zone on the row's path
    zone = zone.reshape(-1, CONFLICT_FIELDS)
    cs = zone[:, 0]
    order = np.arange(v)
    pair = cs == cs  # not NaN: the paths conflict
    pair[:: v + 1] = False  # a vehicle and itself
    if np.count_nonzero(active) < v:
        pair &= (active[:, None] & active[None, :]).ravel()
    index = pair.nonzero()[0]
    row, col = np.divmod(index, max(v, 1))
    position = np.empty(v * v, dtype=np.int64)
    position[index] = np.arange(len(index))
    cs_p, ce_p, kind, joining = zone.take(index, axis=0).T.copy()  # [P] each
    is_merge = kind == 1.0
    joins = joining == 1.0
    transpose = position[col * v + row]
    accel = np.asarray(max_accel, dtype=np.float64)
    a = accel[row] if accel.ndim else np.full(len(row), float(accel))  # [P]
    first = np.ones(len(row), dtype=bool)  # the first pair of each row (rows are sorted)
    np.not_equal(row[1:], row[:-1], out=first[1:])
    starts = first.nonzero()[0]
    rows = row[starts]
    return PairTables(
        size=v,
        index=index,
        row=row,
        col=col,
        transpose=transpose,
        cs=cs_p,
        ce=ce_p,
        ce_margin=ce_p + stop_margin,
        cross=~is_merge,
        merge=is_merge,
        joins=joins,
        main=joins.take(transpose),
        lower=col < row,
        accel=a,
        accel2=2.0 * a,
        rows=rows,
        starts=starts,
        row_start=v * order,
        order=order,
        stop_margin=stop_margin,
        any_cross=bool(np.count_nonzero(~is_merge)),
        any_merge=bool(np.count_nonzero(is_merge)),
        any_join=bool(np.count_nonzero(joins)),
    )


def _row_min(t: PairTables, values: np.ndarray) -> np.ndarray:
    """``[V]`` the minimum of ``values`` (``[P]``) over each row's pairs (inf without any)."""
    out = np.empty(t.size)
    out.fill(np.inf)
    out[t.rows] = np.minimum.reduceat(values, t.starts)
    return out


def _arrival_times(t: PairTables, speed: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``[P]`` seconds for each pair's row vehicle (``speed`` ``[V]`` m/s) to reach the zone
    ``d`` (``[P]`` metres) ahead, accelerating at its ``max_accel``; 0 once it has reached it."""
    vv = speed.take(t.row)
    return (np.sqrt(vv * vv + t.accel2 * np.maximum(d, 0.0)) - vv) / t.accel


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
    yielded_to: np.ndarray | None = None,
    blocked_at: np.ndarray | None = None,
    horizon: float = 40.0,
    time_horizon: float = 8.0,
    stop_margin: float = 1.0,
    tables: PairTables | None = None,
    merge_gap: float = 3.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where each vehicle must stop or whom it must follow to give way.

    Crossings: of two vehicles approaching one zone, the one that has entered it (or any zone:
    it is committed to finish its crossing) goes first, else the one that arrives earlier; the
    other stops ``stop_margin`` before the zone, and until the first one's rear has left it.
    No vehicle stops with its body inside a crossing zone: it stops before it instead.
    Merges: the vehicle nearer the merge point goes first and the other follows it as if it
    already drove ahead on its own path (gap: the difference of their distances to the merge);
    but a vehicle joining the main road (:func:`joining_paths`) stops before the zone for a
    main-road vehicle that is not nearer and would reach the zone within ``merge_gap``, and a
    main-road vehicle follows a joining one only once that one has reached the zone.

    Args:
        conflict: ``[R, R, 4]`` from :func:`conflict_table`.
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
        yielded_to: ``[V]`` bool, vehicles that others give way to (None: every vehicle; the
            priority tasks leave learning agents out, so traffic does not stop for them).
        blocked_at: ``[V]`` metres from each vehicle's front to the obstacle ahead of it (inf
            when none); a vehicle held up before a zone by another vehicle makes no one wait
            there (only the first of a queue claims the zone).
        horizon: metres; zones further than this ahead are ignored.
        time_horizon: seconds; a vehicle arriving later than this does not make others wait.
        stop_margin: metres to stop before a zone.
        tables: :func:`pair_tables` of these vehicles if the caller keeps them (then
            ``conflict``, ``path``, ``active``, ``max_accel`` and ``stop_margin`` are not read).
        merge_gap: seconds; a joining vehicle waits for a main-road vehicle that would reach
            the zone (accelerating from its speed) sooner than this.

    Returns:
        ``(stop [V], follow_gap [V], follow_speed [V], gives_way [V, V])``: metres from the front
        to the stopping point (inf: none); metres to the rear of the vehicle followed at a
        merge (inf: none) and its speed in m/s; whether the row vehicle gives way to the
        column vehicle.
    """
    v = len(s)
    t = tables or pair_tables(conflict, path, active, max_accel, stop_margin)
    stop, follow_gap = np.empty(v), np.empty(v)
    stop.fill(np.inf)
    follow_gap.fill(np.inf)
    follow_speed = np.zeros(v)
    gives_way = np.zeros(v * v, dtype=bool)
    if not len(t.index):
        return stop, follow_gap, follow_speed, gives_way.reshape(v, v)
    row, col, tr, margin = t.row, t.col, t.transpose, t.stop_margin
    half = 0.5 * length
    front = s + half
    rear = s - half
    front_r = front.take(row)
    d = t.cs - front_r  # row vehicle's front to the zone start
    d_other = d.take(tr)  # the column vehicle's distance to the same zone
    ahead_of = d > 0.0
    near = d < horizon
    not_left = rear.take(row) <= t.ce_margin  # the row's rear has not left that zone
    gives = ahead_of & near & yields.take(row) & not_left.take(tr)
    if yielded_to is not None:
        gives &= yielded_to.take(col)
    reached = d <= 0.0
    committed = np.zeros(v, dtype=bool)  # in a crossing: finishes it, gives way no more
    if t.any_cross:
        inside = t.cross & reached & not_left  # row is in that zone
        committed[t.rows] = np.logical_or.reduceat(inside, t.starts)
    eta = None  # [P] the row vehicle's arrival time at the zone, computed once where needed
    if t.any_merge:
        nearer = (d_other < d) | ((d_other == d) & t.lower)  # the column is nearer the merge
    if t.any_join and np.count_nonzero(join := t.joins & gives & ~nearer):
        # joining the main road: wait before the zone for its vehicles due within merge_gap
        join &= ~committed.take(row)
        eta = _arrival_times(t, speed, d)
        join &= eta.take(tr) < merge_gap
        if blocked_at is not None:
            join &= blocked_at.take(col) > d_other  # one held up before the zone claims nothing
        stop = _row_min(t, np.where(join, d - margin, np.inf))
        gives_way[t.index[join]] = True
    if t.any_cross and np.count_nonzero(must := t.cross & gives):
        must &= ~committed.take(row)
        if np.count_nonzero(must):
            if eta is None:
                eta = _arrival_times(t, speed, d)
            # one priority key per vehicle (a total order, so waits never go round in a
            # circle): the arrival time at its nearest zone ahead, less the time it has waited;
            # ties go to the lower index, so the column goes first where its (key, index)
            # ranks below the row's
            key = _row_min(t, np.where(ahead_of, eta, np.inf))
            key = np.where(key < np.inf, key, 0.0)
            if waited is not None:
                key = key - waited
            rank = np.empty(v, dtype=np.int64)
            rank[key.argsort(kind="stable")] = t.order
            other_first = rank.take(col) < rank.take(row)
            if blocked_at is not None:
                other_first &= blocked_at.take(col) > d_other
            other_first |= reached.take(tr)  # the column has entered the zone
            other_first |= committed.take(col)  # or any crossing
            must &= other_first
            must &= eta.take(tr) < time_horizon
            stop = np.minimum(stop, _row_min(t, np.where(must, d - margin, np.inf)))
            gives_way[t.index] |= must
    if t.any_cross and np.count_nonzero(stop < np.inf):
        # never stand inside a crossing zone: stop before the first one the body would reach
        end = stop + margin
        blocking = (
            t.cross & ahead_of & (d < end.take(row)) & ((t.ce - front_r) > (end - length).take(row))
        )
        stop = np.minimum(stop, _row_min(t, np.where(blocking, d - margin, np.inf)))
    if t.any_merge:
        # merges: follow whoever is nearer the merge point; the main road follows a joining
        # vehicle only once it has reached the zone
        follow = t.merge & gives & nearer
        if t.any_join:
            follow &= ~t.main | reached.take(tr)
        if np.count_nonzero(follow):
            follow &= near.take(tr)
            fgap = np.empty(v * v)
            fgap.fill(np.inf)
            fgap[t.index] = np.where(follow, d - d_other - length.take(col), np.inf)
            j = fgap.reshape(v, v).argmin(axis=1)
            follow_gap = fgap.take(t.row_start + j)
            follow_speed = np.where(follow_gap < np.inf, speed[j], 0.0)
            gives_way[t.index[follow]] = True
    return stop, follow_gap, follow_speed, gives_way.reshape(v, v)
