"""``merge_v0``: PettingZoo driving on a two-lane highway with an on-ramp merging from the
right (:func:`envs.procedural.highway_merge`).

Usage, as PettingZoo environments are used::

    from envs import merge_v0

    env = merge_v0.parallel_env(num_agents=8, max_cycles=300)
    observations, infos = env.reset(seed=0)
    while env.agents:
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)

Agents are ``agent_0 .. agent_{N-1}``, kinematic bicycles at 10 Hz. Action: ``Box([-a, -d],
[a, d])`` float32, acceleration (m/s², ``a = world.max_accel`` = 4) and front-wheel steering
angle (rad, ``d = world.max_steer`` = 0.6); values outside are clipped, NaN or inf raise
``ValueError`` naming the agent. Observation: a flat float32 vector of
``config.observation.size`` (100 by default) values, laid out in :mod:`envs.sim.observation`
(ego state, route progress, the next route centerline points and the nearest 8 vehicles, all in
the ego frame); ``ObservationLayout.split`` names its fields. Rewards: :mod:`envs.sim.reward`.
Episode rules, ``infos`` and the scene access for forecasters
(``env.unwrapped.current_scene()``, ``agent_track_id``, ``vehicle_states``):
:mod:`envs.sim.env`. Background traffic: :mod:`envs.sim.traffic`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from envs.sim.env import Overlay
from envs.sim.procedural_env import ProceduralConfig, ProceduralEnv, make_config
from envs.sim.traffic import TrafficConfig

__all__ = ["MergeConfig", "env", "metadata", "parallel_env", "raw_env"]

metadata = {
    "name": "merge_v0",
    "render_modes": ["rgb_array"],
    "render_fps": 10,
    "is_parallelizable": True,
}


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


class raw_env(ProceduralEnv):
    """The ``merge_v0`` ParallelEnv.

    Args:
        config: a full :class:`MergeConfig` (default: its defaults).
        render_mode: None or ``"rgb_array"``.
        overlay: drawing hook ``overlay(axes, env)`` for rendered frames.
        **overrides: fields of the config to change, e.g. ``num_agents=4``.
    """

    metadata = metadata

    def __init__(
        self,
        config: MergeConfig | None = None,
        render_mode: str | None = None,
        overlay: Overlay | None = None,
        **overrides: Any,
    ) -> None:
        cfg = make_config(MergeConfig, config, overrides)
        super().__init__("merge", cfg, render_mode, overlay)


def parallel_env(**config: Any) -> raw_env:
    """A new ``merge_v0`` environment; keywords as for :class:`raw_env`."""
    return raw_env(**config)


env = parallel_env
