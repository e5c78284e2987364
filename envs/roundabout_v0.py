"""``roundabout_v0``: PettingZoo driving on a single-lane roundabout with four arms
(:func:`envs.procedural.roundabout`).

Its names (``parallel_env``, ``raw_env``, ``env``, ``metadata``), usage, agents, actions and
observations: :mod:`envs.environment`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from envs.builders import route_traffic
from envs.environment import DeclaredEnv, aec_constructors, metadata_for
from envs.sim.procedural_env import ProceduralConfig
from envs.sim.traffic import RouteTraffic, TrafficConfig

__all__ = ["RoundaboutConfig", "env", "metadata", "parallel_env", "raw_env"]


@dataclass(frozen=True)
class RoundaboutConfig(ProceduralConfig):
    """Settings of ``roundabout_v0``: every field of :class:`ProceduralConfig` and
    :class:`~envs.sim.env.EnvConfig` (``num_agents=8``, ``max_cycles=300``,
    ``history_frames=10``, ``world``, ``reward``, ``observation``), 12 background vehicles at
    desired speeds of 6.0, 11.0 m/s, agents starting at 3.0, 7.0 m/s."""

    traffic: TrafficConfig = field(
        default_factory=lambda: TrafficConfig(
            background_vehicles=12, desired_speed=(6.0, 11.0), agent_speed=(3.0, 7.0)
        )
    )


class parallel_env(DeclaredEnv):
    """The ``roundabout_v0`` ParallelEnv. Keywords: ``config=``, ``render_mode``, ``overlay`` and
    config fields, as for :class:`~envs.environment.DeclaredEnv`."""

    metadata = metadata_for("roundabout_v0")
    config_class = RoundaboutConfig

    def build_scenario(self, config: RoundaboutConfig) -> RouteTraffic:
        """Route traffic on the procedural roundabout map."""
        return route_traffic("roundabout", config)


raw_env, env = aec_constructors(parallel_env)
metadata = parallel_env.metadata
