"""The frame every environment module ``envs.<name>_v0`` fills in, shaped as PettingZoo's own
parallel-native environments:

- ``parallel_env``: the ``ParallelEnv`` class, a :class:`DeclaredEnv` naming its config
  dataclass and building its scenario from a config;
- ``raw_env(**config)``: the same environment under PettingZoo's AEC API,
  ``parallel_to_aec(parallel_env(**config))``;
- ``env(**config)``: ``raw_env`` in the wrappers PettingZoo's continuous-action environments
  apply (``ClipOutOfBoundsWrapper``, warning when it clips a Box action, then
  ``OrderEnforcingWrapper``);
- ``metadata``: the class's metadata (:func:`metadata_for`).

``raw_env`` and ``env`` come from :func:`aec_constructors`; :mod:`envs.registry` lists the
modules.

Usage, as PettingZoo environments are used::

    from envs import intersection_v0  # or roundabout_v0, merge_v0, interaction_v0

    env = intersection_v0.parallel_env(num_agents=8, max_cycles=300)
    observations, infos = env.reset(seed=0)
    while env.agents:
        actions = {agent: env.action_space(agent).sample() for agent in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)

    aec = intersection_v0.env(num_agents=8)  # the same environment, one agent at a time
    aec.reset(seed=0)
    for agent in aec.agent_iter():
        observation, reward, termination, truncation, info = aec.last()
        done = termination or truncation
        aec.step(None if done else aec.action_space(agent).sample())

What every environment has: agents ``agent_0 .. agent_{N-1}``, kinematic bicycles at 10 Hz.
Action: ``Box([-a, -d], [a, d])`` float32, acceleration (m/s², ``a = world.max_accel`` = 4) and
front-wheel steering angle (rad, ``d = world.max_steer`` = 0.6); values outside are clipped (by
the environment itself, so ``parallel_env`` and ``raw_env`` clip silently), NaN or inf raise
``ValueError`` naming the agent. Observation: a flat float32 vector of
``config.observation.size`` (100 by default) values, laid out in :mod:`envs.sim.observation`
(ego state, route progress, the next route centerline points and the nearest 8 vehicles, all in
the ego frame); ``ObservationLayout.split`` names its fields. Rewards: :mod:`envs.sim.reward`.
Episode rules, ``infos`` and the scene access for forecasters
(``env.unwrapped.current_scene()``, ``agent_track_id``, ``vehicle_states``):
:mod:`envs.sim.env`. Background traffic: :mod:`envs.sim.traffic` (procedural maps),
:mod:`envs.sim.replay` (``interaction_v0``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields, replace
from typing import Any, ClassVar, TypeVar

from pettingzoo import AECEnv
from pettingzoo.utils.conversions import parallel_to_aec
from pettingzoo.utils.wrappers import ClipOutOfBoundsWrapper, OrderEnforcingWrapper

from envs.drawing import FrameRenderer
from envs.sim.env import DrivingEnv, EnvConfig, Overlay, Scenario

Config = TypeVar("Config", bound=EnvConfig)


def metadata_for(name: str) -> dict[str, Any]:
    """The PettingZoo metadata of environment ``name``: ``name``, ``render_modes``
    (``["rgb_array"]``), ``render_fps`` (10) and ``is_parallelizable`` (True)."""
    return {**DrivingEnv.metadata, "name": name}


def make_config(cls: type[Config], config: Config | None, overrides: dict[str, Any]) -> Config:
    """``config`` (default ``cls()``) with keyword overrides of its fields.

    Raises:
        ValueError: an override names no field of ``cls``.
    """
    base = cls() if config is None else config
    names = {f.name for f in fields(base)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(
            f"unknown config field(s) {unknown} for {cls.__name__}; fields: {sorted(names)}"
        )
    return replace(base, **overrides)


class DeclaredEnv(DrivingEnv):
    """A :class:`~envs.sim.env.DrivingEnv` made from keyword arguments: the base of every
    ``parallel_env`` class. A subclass sets :attr:`config_class` and ``metadata`` and
    implements :meth:`build_scenario`.

    Args:
        config: a full config (default: ``config_class()``).
        render_mode: None or ``"rgb_array"`` (frames drawn by an
            :class:`envs.drawing.FrameRenderer` of this environment's own).
        overlay: drawing hook ``overlay(axes, env)`` for rendered frames.
        **overrides: fields of the config to change, e.g. ``num_agents=4``.

    Raises:
        ValueError: an unknown config field or a bad setting.
    """

    config_class: ClassVar[type[EnvConfig]] = EnvConfig

    def __init__(
        self,
        config: EnvConfig | None = None,
        render_mode: str | None = None,
        overlay: Overlay | None = None,
        **overrides: Any,
    ) -> None:
        cfg = make_config(self.config_class, config, overrides)
        renderer = FrameRenderer() if render_mode == "rgb_array" else None
        super().__init__(self.build_scenario(cfg), cfg, render_mode, overlay, renderer)

    def build_scenario(self, config: Any) -> Scenario:
        """The scenario that populates the world, from the (complete) config."""
        raise NotImplementedError(f"{type(self).__name__} must implement build_scenario")


def aec_constructors(
    parallel_env: type[DeclaredEnv],
) -> tuple[Callable[..., AECEnv], Callable[..., AECEnv]]:
    """The ``raw_env`` and ``env`` functions of the module defining ``parallel_env`` (see the
    module docstring); both take the keywords of ``parallel_env``."""
    name = parallel_env.metadata["name"]

    def raw_env(**config: Any) -> AECEnv:
        return parallel_to_aec(parallel_env(**config))

    def env(**config: Any) -> AECEnv:
        return OrderEnforcingWrapper(ClipOutOfBoundsWrapper(raw_env(**config)))

    raw_env.__doc__ = f"``{name}`` under the AEC API: ``parallel_to_aec(parallel_env(**config))``."
    env.__doc__ = (
        f"``{name}`` as PettingZoo users get an environment: :func:`raw_env` in "
        "``ClipOutOfBoundsWrapper`` and ``OrderEnforcingWrapper``."
    )
    for function in (raw_env, env):  # named as module attributes, so they pickle by name
        function.__module__ = parallel_env.__module__
        function.__qualname__ = function.__name__
    return raw_env, env
