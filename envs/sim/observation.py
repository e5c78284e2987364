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

from dataclasses import dataclass

import numpy as np

from envs.sim.world import World

EGO_FIELDS = ("speed", "heading_cos", "heading_sin", "lateral", "length", "width",
              "progress", "remaining")
NEIGHBOUR_FIELDS = ("valid", "x", "y", "vx", "vy", "heading_cos", "heading_sin", "length",
                    "width")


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


def _to_ego(vec: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """Rotate ``[C, ..., 2]`` vectors by ``-heading`` (``cos``/``sin`` ``[C]``)."""
    shape = (-1,) + (1,) * (vec.ndim - 2)
    c, s = cos.reshape(shape), sin.reshape(shape)
    out = np.empty(vec.shape)
    out[..., 0] = c * vec[..., 0] + s * vec[..., 1]
    out[..., 1] = c * vec[..., 1] - s * vec[..., 0]
    return out


def build_observations(world: World, slots: np.ndarray, layout: ObservationLayout) -> np.ndarray:
    """Observations of the vehicles in ``slots`` (``[C]``), ``[C, layout.size]`` float32."""
    paths = world.paths
    c = np.asarray(slots, dtype=np.int64)
    n = len(c)
    pos, hdg, p, s = world.position[c], world.heading[c], world.path[c], world.s[c]
    cos, sin = np.cos(hdg), np.sin(hdg)
    route_hdg = paths.heading[p, paths.index(p, s)]
    total = paths.length[p]
    out = np.zeros((n, layout.size), dtype=np.float32)
    dh = hdg - route_hdg
    out[:, 0], out[:, 1], out[:, 2] = world.speed[c], np.cos(dh), np.sin(dh)
    out[:, 3], out[:, 4], out[:, 5] = world.lateral[c], world.length[c], world.width[c]
    out[:, 6] = np.minimum(np.maximum(s / total, 0.0), 1.0)
    out[:, 7] = np.maximum(total - s, 0.0)
    k = layout.num_lane_points
    s_pts = s[:, None] + layout.lane_spacing * np.arange(1, k + 1)[None, :]
    pts, _ = paths.interpolate(np.repeat(p, k), s_pts.ravel())
    k0 = len(EGO_FIELDS)

    m = layout.num_neighbours
    act = world.active_slots()  # the other vehicles, compact: [O]
    diff, d2 = world.pairwise()
    row = np.searchsorted(act, c)
    rel = diff[row]  # [C, O, 2]
    dist = np.sqrt(d2[row])
    ok = (dist < layout.radius) & (act[None, :] != c[:, None])
    dist = np.where(ok, dist, np.inf)
    near = np.argsort(dist, axis=1, kind="stable")[:, :m]  # [C, m'] into act
    if near.shape[1] < m:  # fewer vehicles than neighbour rows: pad with invalid ones
        pad = m - near.shape[1]
        valid = np.concatenate([np.take_along_axis(ok, near, 1), np.zeros((n, pad), bool)], 1)
        near = np.concatenate([near, np.zeros((n, pad), dtype=np.int64)], 1)
    else:
        valid = ok[np.arange(n)[:, None], near]
    order = act[near]  # [C, m] slots
    rows = np.arange(n)[:, None]
    # lane points, neighbour offsets and velocities turned into the ego frame at once
    ego = _to_ego(np.concatenate([pts.reshape(n, k, 2) - pos[:, None], rel[rows, near],
                                  world.velocity[order]], axis=1), cos, sin)  # [C, K + 2m, 2]
    out[:, k0 : k0 + 2 * k] = ego[:, :k].reshape(n, -1)
    nrel, nvel = ego[:, k : k + m], ego[:, k + m :]
    dh = world.heading[order] - hdg[:, None]
    nb = np.empty((n, m, len(NEIGHBOUR_FIELDS)))
    nb[..., 0] = 1.0
    nb[..., 1:3], nb[..., 3:5] = nrel, nvel
    nb[..., 5], nb[..., 6] = np.cos(dh), np.sin(dh)
    nb[..., 7], nb[..., 8] = world.length[order], world.width[order]
    nb *= valid[..., None]
    out[:, k0 + 2 * k :] = nb.reshape(n, -1)
    return out
