"""Single-agent Gymnasium versions of the driving environments: one controlled vehicle, the
rest of the traffic as in the multi-agent environment (IDM, or the log in ``interaction_v0``).

:class:`SingleAgentEnv` is a ``gymnasium.Env`` view of a PettingZoo ``ParallelEnv`` with one
possible agent. Its observation and action spaces are that agent's, so an observation is laid
out exactly as one agent's observation of the multi-agent environment
(:mod:`envs.sim.observation`), and a wrapper of the parallel env shows through: with
``hpnet_marl.ForecastWrapper`` the observation is its ``Dict`` with the forecast keys.

The ids ``hpnet_marl/Intersection-v0``, ``hpnet_marl/Roundabout-v0``, ``hpnet_marl/Merge-v0``
and ``hpnet_marl/Interaction-v0`` (registered by ``import envs``, see :mod:`envs.registration`)
make one through the functions :func:`intersection`, :func:`roundabout`, :func:`merge` and
:func:`interaction`::

    import gymnasium
    import envs  # registers the ids

    env = gymnasium.make("hpnet_marl/Intersection-v0", max_cycles=200)
    observation, info = env.reset(seed=0)
    observation, reward, terminated, truncated, info = env.step(env.action_space.sample())

Keywords are the environment's config fields, as for ``parallel_env(**config)``, and fail the
same way (``ValueError`` naming the unknown field); ``num_agents`` can only be 1.
``parallel_wrapper=fn`` wraps the one-agent parallel env before the single-agent view, e.g.
``functools.partial(ForecastWrapper, forecaster=ConstantVelocityForecaster())``.

Episode: ``terminated`` when the vehicle collides, leaves the road or reaches its route's end,
``truncated`` after ``max_cycles`` steps; ``info`` holds the flags of
:data:`envs.sim.env.INFO_FLAGS` (``collision``, ``offroad``, ``goal`` and whom a collision was
with). A same seed gives the same episode as the multi-agent environment with ``num_agents=1``
and that seed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium
from pettingzoo import ParallelEnv

from envs.registry import environment, make_parallel_env

ParallelWrapper = Callable[[ParallelEnv], ParallelEnv]


class SingleAgentEnv(gymnasium.Env):
    """The one agent of a one-agent PettingZoo ``ParallelEnv`` as a Gymnasium ``Env``.

    Args:
        par_env: the parallel env (an :mod:`envs` environment made with ``num_agents=1``,
            possibly wrapped).

    Raises:
        ValueError: ``par_env`` has not exactly one possible agent.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, par_env: ParallelEnv) -> None:
        if len(par_env.possible_agents) != 1:
            raise ValueError(
                "SingleAgentEnv needs a parallel env with exactly one possible "
                f"agent, got {list(par_env.possible_agents)}"
            )
        self.par_env = par_env
        self.agent = par_env.possible_agents[0]
        self.observation_space = par_env.observation_space(self.agent)
        self.action_space = par_env.action_space(self.agent)
        self.render_mode = getattr(par_env.unwrapped, "render_mode", None)
        self.metadata = {**type(self).metadata, **dict(getattr(par_env, "metadata", {}))}
        self._started = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """A new episode; ``seed`` seeds the simulator (same seed, same episode).

        Raises:
            RuntimeError: the environment placed no controlled vehicle.
        """
        super().reset(seed=seed)
        observations, infos = self.par_env.reset(seed=seed, options=options)
        if self.agent not in observations:
            raise RuntimeError(
                f"the environment placed no controlled vehicle ({self.agent!r} "
                "has no observation after reset)"
            )
        self._started = True
        return observations[self.agent], infos[self.agent]

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """One 0.1 s step of the controlled vehicle with ``action``.

        Raises:
            RuntimeError: before the first ``reset()``, or after the episode has ended.
        """
        if self.agent not in self.par_env.agents:
            state = "is over" if self._started else "has not started"
            raise RuntimeError(f"step() called but the episode {state}: call reset()")
        observations, rewards, terminations, truncations, infos = self.par_env.step(
            {self.agent: action}
        )
        a = self.agent
        return (
            observations[a],
            float(rewards[a]),
            bool(terminations[a]),
            bool(truncations[a]),
            infos[a],
        )

    def render(self) -> Any:
        """The parallel env's frame (``[600, 600, 3]`` uint8 with ``render_mode="rgb_array"``)."""
        return self.par_env.render()

    def close(self) -> None:
        """Closes the parallel env (its renderer's figure); safe to call twice."""
        self.par_env.close()


def make_single_agent_env(
    name: str, parallel_wrapper: ParallelWrapper | None = None, **config: Any
) -> SingleAgentEnv:
    """``SingleAgentEnv(parallel_wrapper(envs.<name>.parallel_env(num_agents=1, **config)))``.

    Args:
        name: an environment of :data:`envs.registry.ENVIRONMENTS`, e.g. ``"merge_v0"``.
        parallel_wrapper: applied to the one-agent parallel env, e.g. a forecast wrapper.
        **config: keywords of ``parallel_env`` (config fields, ``config=``, ``render_mode``).

    Raises:
        ValueError: an unknown environment or config field, or more than one agent asked for.
    """
    environment(name)  # a clear error for an unknown name
    whole = config.get("config")
    num_agents = config.pop("num_agents", getattr(whole, "num_agents", 1))
    if num_agents != 1:
        raise ValueError(
            f"the single-agent {name} controls one vehicle, got num_agents="
            f"{num_agents}; use envs.{name}.parallel_env for several"
        )
    par_env = make_parallel_env(name, num_agents=1, **config)
    if parallel_wrapper is not None:
        par_env = parallel_wrapper(par_env)
    return SingleAgentEnv(par_env)


def intersection(**config: Any) -> SingleAgentEnv:
    """Entry point of ``hpnet_marl/Intersection-v0``: :func:`make_single_agent_env`."""
    return make_single_agent_env("intersection_v0", **config)


def roundabout(**config: Any) -> SingleAgentEnv:
    """Entry point of ``hpnet_marl/Roundabout-v0``: :func:`make_single_agent_env`."""
    return make_single_agent_env("roundabout_v0", **config)


def merge(**config: Any) -> SingleAgentEnv:
    """Entry point of ``hpnet_marl/Merge-v0``: :func:`make_single_agent_env`."""
    return make_single_agent_env("merge_v0", **config)


def interaction(**config: Any) -> SingleAgentEnv:
    """Entry point of ``hpnet_marl/Interaction-v0`` (needs ``root=`` or
    ``$HPNET_INTERACTION_ROOT``): :func:`make_single_agent_env`."""
    return make_single_agent_env("interaction_v0", **config)
