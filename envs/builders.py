"""The scenarios of the procedural environments, built from their configs: the procedural map
(:mod:`envs.procedural`, above the simulator) is turned into the simulator's
:class:`~envs.sim.traffic.MapData` here and handed to :class:`~envs.sim.traffic.RouteTraffic`,
so ``envs.sim`` needs no map builder of its own. (``interaction_v0`` builds its scenario from a
recording read by :mod:`envs.recordings`.)"""

from __future__ import annotations

import functools

from envs.procedural import procedural_lane_graph
from envs.sim.procedural_env import ProceduralConfig
from envs.sim.traffic import MapData, RouteTraffic, map_data


@functools.lru_cache(maxsize=16)
def procedural_map_data(kind: str, params: tuple[tuple[str, float], ...] = ()) -> MapData:
    """:func:`~envs.sim.traffic.map_data` of :func:`envs.procedural.procedural_lane_graph`
    ``(kind, **params)``, cached (every environment on one map shares it)."""
    return map_data(procedural_lane_graph(kind, **dict(params)))


def route_traffic(kind: str, config: ProceduralConfig) -> RouteTraffic:
    """The scenario of a procedural environment: route traffic on the ``kind`` map
    (``"intersection"``, ``"roundabout"`` or ``"merge"``) built with ``config.map_params``
    (``(name, value)`` pairs or a dict)."""
    params = tuple(sorted(dict(config.map_params).items()))
    return RouteTraffic(
        procedural_map_data(kind, params), config.num_agents, config.traffic, config.world
    )
