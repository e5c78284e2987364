"""Route traffic on a lane graph: the scenario of the procedural environments.

Controlled agents start near the beginning of random entry-to-exit routes; background vehicles
(IDM on rails, :class:`~envs.sim.world.Kind` ``IDM``) fill the map at reset and afterwards enter
at free route starts to keep their number at ``background_vehicles``, each with its own IDM
parameters drawn from the configured ranges (so speeds, gaps and turns vary).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from envs.lanegraph import LaneGraph
from envs.sim.conflicts import conflict_table
from envs.sim.drivable import DrivableArea
from envs.sim.paths import DS, PathSet, path_set_from_graph
from envs.sim.world import IDMParams, Kind, World, WorldConfig


@dataclass(frozen=True)
class TrafficConfig:
    """Background traffic and start states.

    Ranges are ``(low, high)`` of uniform draws, one per vehicle.

    Attributes:
        background_vehicles: background vehicles kept on the map.
        spawn_clearance: metres from a spawn point to the nearest vehicle centre.
        desired_speed: m/s, IDM desired speed (curves slow vehicles further).
        time_headway: s.  min_gap: m.  max_accel: m/s².  comfort_decel: m/s².
        vehicle_length, vehicle_width: metres.
        agent_speed: m/s, start speed of controlled agents.
        agent_start: metres along its route where a controlled agent may start.
    """

    background_vehicles: int = 12
    spawn_clearance: float = 12.0
    desired_speed: tuple[float, float] = (7.0, 13.0)
    time_headway: tuple[float, float] = (1.0, 2.0)
    min_gap: tuple[float, float] = (1.5, 3.0)
    max_accel: tuple[float, float] = (1.0, 2.0)
    comfort_decel: tuple[float, float] = (2.0, 3.0)
    vehicle_length: tuple[float, float] = (4.0, 5.0)
    vehicle_width: tuple[float, float] = (1.7, 2.0)
    agent_speed: tuple[float, float] = (3.0, 8.0)
    agent_start: tuple[float, float] = (0.0, 30.0)


@dataclass(frozen=True, eq=False)
class MapData:
    """What the simulator precomputes from a lane graph (shared by every env on that map)."""

    lane_graph: LaneGraph
    paths: PathSet
    conflicts: np.ndarray
    drivable: DrivableArea
    starts: tuple[np.ndarray, ...]


def map_data(lane_graph: LaneGraph) -> MapData:
    """Routes, their conflict table, the drivable raster and the routes grouped by start."""
    paths = path_set_from_graph(lane_graph)
    first = np.array([r[0] for r in paths.lanelets])
    starts = tuple(np.flatnonzero(first == f) for f in dict.fromkeys(first.tolist()))
    drivable = DrivableArea.from_lane_graph(lane_graph)
    return MapData(lane_graph, paths, conflict_table(paths), drivable, starts)


class _ScalarPaths:
    """A :class:`PathSet` as Python lists, for placement tries one at a time.

    Kept for speed: a try costs about 1 us here against about 20 us through
    :meth:`PathSet.sample`, which made a reset twice as slow (see docs/envs.md, Speed).
    """

    def __init__(self, paths: PathSet) -> None:
        self.num_paths = paths.num_paths
        self.length = paths.length.tolist()
        self.last_segment = paths.last_segment.tolist()
        self.points = paths.points.tolist()

    def point(self, r: int, s: float) -> tuple[float, float]:
        """The point at ``s`` metres along path ``r``: :meth:`PathSet.sample`'s arithmetic on
        Python floats (the same values, bit for bit)."""
        s = min(max(s, 0.0), self.length[r])
        k = min(int(s / DS), self.last_segment[r])
        frac = (s - k * DS) / DS
        (x0, y0), (x1, y1) = self.points[r][k], self.points[r][k + 1]
        return x0 + (x1 - x0) * frac, y0 + (y1 - y0) * frac


_IDM = int(Kind.IDM)  # plain int: comparing arrays with an IntEnum member is slow


class RouteTraffic:
    """Scenario: controlled agents and IDM traffic on a map's routes.

    Args:
        data: the map's precomputed data.
        num_agents: controlled agents to place at reset.
        traffic: background settings.
        world: physics settings.
    """

    def __init__(
        self, data: MapData, num_agents: int, traffic: TrafficConfig, world: WorldConfig
    ) -> None:
        self.data = data
        self.name = data.lane_graph.name
        self.lane_graph = data.lane_graph
        self.num_agents = num_agents
        self.traffic = traffic
        self.world_config = world
        # [G, 2] first point of each group of routes with the same start (the spawn points)
        self._start_points = data.paths.points[[g[0] for g in data.starts], 0]
        self._scalar_paths = _ScalarPaths(data.paths)

    def _empty_world(self) -> World:
        d = self.data
        capacity = self.num_agents + self.traffic.background_vehicles + 4
        return World(d.paths, capacity, self.world_config, d.drivable, d.conflicts)

    def _sizes(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        t = self.traffic
        return rng.uniform(*t.vehicle_length, n), rng.uniform(*t.vehicle_width, n)

    def _idm(self, rng: np.random.Generator, n: int) -> IDMParams:
        t = self.traffic
        return IDMParams(
            rng.uniform(*t.desired_speed, n),
            rng.uniform(*t.time_headway, n),
            rng.uniform(*t.min_gap, n),
            rng.uniform(*t.max_accel, n),
            rng.uniform(*t.comfort_decel, n),
        )

    @staticmethod
    def _occupied(world: World) -> tuple[np.ndarray, np.ndarray]:
        """``x [O]``, ``y [O]`` metres: the active vehicles' centres."""
        act = world.active_slots()
        return world.position[act, 0], world.position[act, 1]

    def _place(
        self,
        world: World,
        rng: np.random.Generator,
        kind: Kind,
        count: int,
        s_range: tuple[float, float] | None,
        tries: int = 30,
    ) -> np.ndarray:
        """Place up to ``count`` vehicles one by one where they are clear of the others."""
        paths, t = self._scalar_paths, self.traffic
        lengths = paths.length
        ox, oy = self._occupied(world)  # renewed after each add
        slots = []
        for _ in range(count * tries):
            if len(slots) == count:
                break
            r = int(rng.integers(paths.num_paths))
            hi = lengths[r] - 10.0 if s_range is None else min(s_range[1], lengths[r])
            s = float(rng.uniform(0.0 if s_range is None else s_range[0], max(hi, 0.0)))
            if len(ox):
                x, y = paths.point(r, s)
                dx, dy = ox - x, oy - y
                if math.sqrt(float((dx * dx + dy * dy).min())) < t.spawn_clearance:
                    continue
            length, width = self._sizes(rng, 1)
            if kind == Kind.CONTROLLED:
                speed, idm = rng.uniform(*t.agent_speed, 1), None
            else:
                idm = self._idm(rng, 1)
                speed = 0.7 * np.asarray(idm.desired_speed)
            slots.append(
                int(world.add(kind, np.array([r]), np.array([s]), speed, length, width, idm=idm)[0])
            )
            ox, oy = self._occupied(world)
        return np.array(slots, dtype=np.int64)

    def reset(self, rng: np.random.Generator) -> tuple[World, np.ndarray]:
        world = self._empty_world()
        agents = self._place(world, rng, Kind.CONTROLLED, self.num_agents, self.traffic.agent_start)
        self._place(world, rng, Kind.IDM, self.traffic.background_vehicles, None)
        return world, agents

    def replay(self, world: World) -> None:
        return None

    def maintain(self, world: World, rng: np.random.Generator) -> None:
        """Spawn background vehicles at free route starts, up to the configured number."""
        t = self.traffic
        deficit = t.background_vehicles - int(np.count_nonzero(world.active & (world.kind == _IDM)))
        if deficit <= 0:
            return
        groups = self.data.starts
        free = np.flatnonzero(world.clearance(self._start_points) >= t.spawn_clearance)
        if not len(free):
            return
        chosen = rng.permutation(free)[:deficit]
        routes = np.array([groups[g][rng.integers(len(groups[g]))] for g in chosen])
        n = len(routes)
        length, width = self._sizes(rng, n)
        idm = self._idm(rng, n)
        world.add(
            Kind.IDM,
            routes,
            np.zeros(n),
            0.7 * np.asarray(idm.desired_speed),
            length,
            width,
            idm=idm,
        )
