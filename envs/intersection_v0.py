"""``intersection_v0``: PettingZoo driving on a signal-free four-way intersection, two lanes
each way (:func:`envs.procedural.four_way_intersection`).

Its names (``parallel_env``, ``raw_env``, ``env``, ``metadata``), usage, agents, actions and
observations: :mod:`envs.environment`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from envs.builders import route_traffic
from envs.environment import DeclaredEnv, aec_constructors, metadata_for
from envs.sim.procedural_env import ProceduralConfig
from envs.sim.traffic import RouteTraffic, TrafficConfig

__all__ = ["IntersectionConfig", "env", "metadata", "parallel_env", "raw_env"]


@dataclass(frozen=True)
class IntersectionConfig(ProceduralConfig):
    """Settings of ``intersection_v0``: every field of :class:`ProceduralConfig` and
    :class:`~envs.sim.env.EnvConfig` (``num_agents=8``, ``max_cycles=300``,
    ``history_frames=10``, ``world``, ``reward``, ``observation``), 14 background vehicles at
    desired speeds of 7.0, 13.0 m/s, agents starting at 3.0, 8.0 m/s."""

    traffic: TrafficConfig = field(
        default_factory=lambda: TrafficConfig(
            background_vehicles=14, desired_speed=(7.0, 13.0), agent_speed=(3.0, 8.0)
        )
    )


class parallel_env(DeclaredEnv):
    """The ``intersection_v0`` ParallelEnv. Keywords: ``config=``, ``render_mode``, ``overlay`` and
    config fields, as for :class:`~envs.environment.DeclaredEnv`."""

    metadata = metadata_for("intersection_v0")
    config_class = IntersectionConfig

    def build_scenario(self, config: IntersectionConfig) -> RouteTraffic:
        """Route traffic on the procedural intersection map."""
        return route_traffic("intersection", config)


raw_env, env = aec_constructors(parallel_env)
metadata = parallel_env.metadata
