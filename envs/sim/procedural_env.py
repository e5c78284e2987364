"""The config of the environments on procedural maps (``intersection_v0``, ``roundabout_v0``,
``merge_v0``); their scenario is :class:`~envs.sim.traffic.RouteTraffic`, built from the map's
:class:`~envs.sim.traffic.MapData` by :func:`envs.builders.route_traffic`."""

from __future__ import annotations

from dataclasses import dataclass, field

from envs.sim.env import EnvConfig
from envs.sim.traffic import TrafficConfig


@dataclass(frozen=True)
class ProceduralConfig(EnvConfig):
    """:class:`~envs.sim.env.EnvConfig` plus the map and its traffic.

    Attributes:
        traffic: background traffic and start states.
        map_params: keyword parameters of the procedural map builder as ``(name, value)`` pairs
            or a dict (see :mod:`envs.procedural`); empty for its defaults.
    """

    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    map_params: tuple[tuple[str, float], ...] = ()
