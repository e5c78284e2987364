"""Per-agent observations: one flat float32 vector, every quantity in the agent's own frame.

The ego frame has its origin at the agent's centre, ``x`` along its heading, ``y`` to its left.
With ``K`` lane points and ``M`` neighbours (defaults 10 and 8) the vector holds, in order:

====================  =========  =====================================================
field                 size       meaning
====================  =========  =====================================================
``speed``             1          ego speed, m/s
``heading_cos``       1          cos of (ego heading - route direction at the ego)
``heading_sin``       1          sin of the same angle
``lateral``           1          signed offset from the route centerline, m (left +)
``length``            1          ego length, m
``width``             1          ego width, m
``progress``          1          arc length driven along the route / route length, 0..1
``remaining``         1          metres left to the route's end
``lane_points``       K * 2      route centerline points ``spacing, 2*spacing, ...`` m
                                 ahead of the ego's projection, (x, y) in the ego frame, m
``neighbours``        M * 9      the ``M`` nearest other vehicles within ``radius``,
                                 nearest first, each ``valid`` (1/0), ``x``, ``y`` (m),
                                 ``vx``, ``vy`` (m/s), ``heading_cos``, ``heading_sin`` (of
                                 the relative heading), ``length``, ``width`` (m); all
                                 zero where ``valid`` is 0
====================  =========  =====================================================

:meth:`ObservationLayout.split` cuts a flat observation (or a batch of them) into these fields.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from envs.sim.paths import nearest_point
from envs.sim.world import World

EGO_FIELDS = (
    "speed",
    "heading_cos",
    "heading_sin",
    "lateral",
    "length",
    "width",
    "progress",
    "remaining",
)
NEIGHBOUR_FIELDS = ("valid", "x", "y", "vx", "vy", "heading_cos", "heading_sin", "length", "width")


@dataclass(frozen=True)
class ObservationLayout:
    """Sizes of the observation.

    Attributes:
        num_lane_points: ``K``.
        lane_spacing: metres between lane points.
        num_neighbours: ``M``.
        radius: metres; vehicles further away are not observed.
    """

    num_lane_points: int = 10
    lane_spacing: float = 2.0
    num_neighbours: int = 8
    radius: float = 60.0

    @property
    def size(self) -> int:
        """Length of the flat vector."""
        lanes = 2 * self.num_lane_points
        return len(EGO_FIELDS) + lanes + len(NEIGHBOUR_FIELDS) * self.num_neighbours

    def split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """Named views of ``obs`` (``[..., size]``).

        Returns:
            ``EGO_FIELDS`` names -> ``[...]``; ``"lane_points"`` -> ``[..., K, 2]``;
            ``"neighbours_<field>"`` for ``NEIGHBOUR_FIELDS`` -> ``[..., M]``.

        Raises:
            ValueError: the last axis is not ``size`` long.
        """
        obs = np.asarray(obs)
        if obs.shape[-1] != self.size:
            raise ValueError(f"observation has {obs.shape[-1]} values, layout expects {self.size}")
        out = {name: obs[..., i] for i, name in enumerate(EGO_FIELDS)}
        k0 = len(EGO_FIELDS)
        k1 = k0 + 2 * self.num_lane_points
        out["lane_points"] = obs[..., k0:k1].reshape(*obs.shape[:-1], self.num_lane_points, 2)
        nb = obs[..., k1:].reshape(*obs.shape[:-1], self.num_neighbours, len(NEIGHBOUR_FIELDS))
        for i, name in enumerate(NEIGHBOUR_FIELDS):
            out[f"neighbours_{name}"] = nb[..., i]
        return out


@functools.lru_cache(maxsize=8)
def _lane_offsets(num_points: int, spacing: float) -> np.ndarray:
    """``[1, K]`` metres ahead of the ego's projection of the lane points (read-only)."""
    out = spacing * np.arange(1, num_points + 1)[None, :]
    out.flags.writeable = False
    return out


def build_observations(world: World, slots: np.ndarray, layout: ObservationLayout) -> np.ndarray:
    """Observations of the vehicles in ``slots`` (``[C]``), ``[C, layout.size]`` float32.

    Vectors are kept as ``[2, ...]`` stacks, ``x`` then ``y`` on the leading axis (numpy loops
    over a trailing axis of two are slow), and gathered by flat index
    (:class:`~envs.sim.paths.PathSet`'s flat tables, :meth:`World.slot_tables`). The live
    agents' lane points, neighbour offsets and neighbour velocities are turned into the ego
    frame as one ``[2, C, K + 2M]`` stack.
    """
    paths = world.paths
    c = np.asarray(slots, dtype=np.int64)
    t = world.slot_tables(c)
    n = len(c)
    m = layout.num_neighbours
    # the M nearest other vehicles within the radius (padded with invalid rows)
    act = world.active_slots()  # the other vehicles, compact: [O]
    dxy, d2 = world.pair_offsets()
    dist = np.sqrt(d2.take(t.rows, axis=0))  # [C, O]
    ok = dist < layout.radius
    ok &= t.not_self
    near = np.where(ok, dist, np.inf).argsort(axis=1, kind="stable")[:, :m]  # [C, m']
    valid = ok.take(t.take_rows + near)
    if near.shape[1] < m:  # fewer vehicles than neighbour rows: pad with invalid ones
        pad = m - near.shape[1]
        valid = np.concatenate([valid, np.zeros((n, pad), bool)], 1)
        near = np.concatenate([near, np.zeros((n, pad), dtype=np.int64)], 1)
    order = act[near]  # [C, m] slots

    pos, hdg, s = world.position.take(c, axis=0), world.heading[c], world.s[c]
    base = t.base
    # controlled vehicles' arc lengths are projections, never negative
    route_hdg = paths.flat_heading.take(base + nearest_point(s, t.last_point))
    # every angle at once: own heading, heading relative to the route, neighbours' relative
    angle = np.concatenate([hdg, hdg - route_hdg, (world.heading[order] - hdg[:, None]).ravel()])
    cos_a, sin_a = np.cos(angle), np.sin(angle)
    total = t.route_length
    out = np.empty((n, layout.size), dtype=np.float32)
    out[:, 0], out[:, 1], out[:, 2] = world.speed[c], cos_a[n : 2 * n], sin_a[n : 2 * n]
    out[:, 3], out[:, 4], out[:, 5] = world.lateral[c], t.length, t.width
    out[:, 6] = np.minimum(np.maximum(s / total, 0.0), 1.0)  # not np.clip: see PathSet.sample
    out[:, 7] = np.maximum(total - s, 0.0)
    k = layout.num_lane_points
    # lane points at s + spacing, 2 spacing, ... along the route, [2, C, K]
    lane_xy, _ = paths.sample(
        base[:, None],
        total[:, None],
        t.last_segment[:, None],
        s[:, None] + _lane_offsets(k, layout.lane_spacing),
    )

    pair = t.pair_rows + near  # [C, m] flat index into the [O, O] offsets
    # lane points, neighbour offsets and velocities, [2, C, K + 2m] (x then y), turned into
    # the ego frame at once
    v = np.concatenate(
        [
            lane_xy - pos.T[:, :, None],
            dxy.reshape(2, -1).take(pair, axis=1),
            world.velocity.take(order, axis=0).transpose(2, 0, 1),
        ],
        axis=2,
    )
    vc, vs = v * cos_a[:n, None], v * sin_a[:n, None]
    e = np.empty_like(v)
    np.add(vc[0], vs[1], out=e[0])  # cos x + sin y
    np.subtract(vc[1], vs[0], out=e[1])  # cos y - sin x
    k0 = len(EGO_FIELDS)
    out[:, k0 : k0 + 2 * k].reshape(n, k, 2)[...] = e[:, :, :k].transpose(1, 2, 0)  # a view
    nb = out[:, k0 + 2 * k :].reshape(n, m, len(NEIGHBOUR_FIELDS))  # a view
    nb[..., 0] = 1.0
    # x, y, vx, vy: e[:, :, k:] is [xy, C, (offset, velocity), m]
    nb[..., 1:5].reshape(n, m, 2, 2)[...] = e[:, :, k:].reshape(2, n, 2, m).transpose(1, 3, 2, 0)
    nb[..., 5], nb[..., 6] = cos_a[2 * n :].reshape(n, m), sin_a[2 * n :].reshape(n, m)
    nb[..., 7], nb[..., 8] = world.length[order], world.width[order]
    nb *= valid[..., None]  # float32 x * 1 and x * 0 as the float64 products would round
    return out
