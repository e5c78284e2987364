"""``merge_v0``: PettingZoo driving on a two-lane highway with an on-ramp merging from the
right (:func:`envs.procedural.highway_merge`).

Its names (``parallel_env``, ``raw_env``, ``env``, ``metadata``), usage, agents, actions and
observations: :mod:`envs.environment`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from envs.builders import route_traffic
from envs.environment import DeclaredEnv, aec_constructors, metadata_for
from envs.sim.procedural_env import ProceduralConfig
from envs.sim.traffic import RouteTraffic, TrafficConfig

__all__ = ["MergeConfig", "env", "metadata", "parallel_env", "raw_env"]


@dataclass(frozen=True)
class MergeConfig(ProceduralConfig):
    """Settings of ``merge_v0``: every field of :class:`ProceduralConfig` and
    :class:`~envs.sim.env.EnvConfig` (``num_agents=8``, ``max_cycles=300``,
    ``history_frames=10``, ``world``, ``reward``, ``observation``), 16 background vehicles at
    desired speeds of 20.0, 28.0 m/s, agents starting at 15.0, 22.0 m/s in the first 120 m of
    their routes (three routes: room for eight)."""

    traffic: TrafficConfig = field(
        default_factory=lambda: TrafficConfig(
            background_vehicles=16,
            desired_speed=(20.0, 28.0),
            agent_speed=(15.0, 22.0),
            agent_start=(0.0, 120.0),
        )
    )


class parallel_env(DeclaredEnv):
    """The ``merge_v0`` ParallelEnv. Keywords: ``config=``, ``render_mode``, ``overlay`` and
    config fields, as for :class:`~envs.environment.DeclaredEnv`."""

    metadata = metadata_for("merge_v0")
    config_class = MergeConfig

    def build_scenario(self, config: MergeConfig) -> RouteTraffic:
        """Route traffic on the procedural merge map."""
        return route_traffic("merge", config)


raw_env, env = aec_constructors(parallel_env)
metadata = parallel_env.metadata
