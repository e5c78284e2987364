"""The PettingZoo ``ParallelEnv`` shared by every driving environment of :mod:`envs`.

A :class:`DrivingEnv` owns a :class:`~envs.sim.world.World` and a *scenario* that populates it
(where controlled agents start, where background traffic comes from, which vehicles replay a
log). The environment modules (``envs.intersection_v0`` ...) pair it with a scenario and a
frozen config dataclass.

Episode rules: ``possible_agents`` are ``agent_0 .. agent_{N-1}``; an agent terminates on a
collision, on leaving the drivable area or on reaching its route's end, and is then removed from
the world (it is no obstacle afterwards); all agents truncate after ``max_cycles`` steps.
Once ``agents`` is empty a step returns five empty dicts and warns the first time
(:mod:`envs.sim.ended`); stepping before ``reset()`` is a ``RuntimeError``.
``infos[agent]`` holds the ``collision``, ``offroad`` and ``goal`` flags and, of a collision,
whom it was with and how the agent stood (``collision_agent``: another controlled vehicle,
``collision_traffic``: a background one, both can be set; ``collision_standing``: the agent
moved slower than :data:`STANDING_SPEED`), booleans only, so RL wrappers such as torchrl's can
make specs of them; an agent's track id in the scene is :meth:`DrivingEnv.agent_track_id`.

Frames are drawn by the :class:`Renderer` the environment is given (the environment modules give
an :class:`envs.drawing.FrameRenderer`, which owns its figure): the simulator imports nothing
above ``envs.sim`` but the contracts (``envs.scene``, ``envs.lanegraph``, ``envs.errors``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from envs.lanegraph import LaneGraph
from envs.scene import Scene
from envs.sim.ended import step_after_end
from envs.sim.history import History
from envs.sim.observation import ObservationLayout, build_observations
from envs.sim.reward import RewardWeights, rewards
from envs.sim.world import Kind, World, WorldConfig

INFO_FLAGS = (
    "collision",
    "offroad",
    "goal",
    "collision_agent",
    "collision_traffic",
    "collision_standing",
)
"""The keys of ``infos[agent]``, in this order (see the module docstring)."""
STANDING_SPEED = 0.5
"""m/s: an agent that collides slower than this was standing (``collision_standing``)."""


@dataclass(frozen=True)
class EnvConfig:
    """Settings every driving environment has.

    Attributes:
        num_agents: controlled agents (``possible_agents``).
        max_cycles: steps before every agent is truncated (10 steps = 1 s).
        history_frames: frames kept for :meth:`DrivingEnv.current_scene` (bounded memory).
        world: physics and action bounds.
        reward: reward weights.
        observation: observation sizes.
    """

    num_agents: int = 8
    max_cycles: int = 300
    history_frames: int = 10
    world: WorldConfig = field(default_factory=WorldConfig)
    reward: RewardWeights = field(default_factory=RewardWeights)
    observation: ObservationLayout = field(default_factory=ObservationLayout)


class Scenario(Protocol):
    """What populates a world. ``name`` and ``lane_graph`` describe the map."""

    name: str
    lane_graph: LaneGraph

    def reset(self, rng: np.random.Generator) -> tuple[World, np.ndarray]:
        """A new populated world and the ``[N]`` slots of its controlled agents, in agent order."""
        ...

    def replay(self, world: World) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """States of replayed vehicles for the coming frame (see :meth:`World.step`); may add
        and remove replayed vehicles first."""
        ...

    def maintain(self, world: World, rng: np.random.Generator) -> None:
        """After a step: spawn or remove background vehicles."""
        ...


Overlay = Callable[[Any, "DrivingEnv"], None]
"""``overlay(axes, env)``: draws extra things on a rendered frame (matplotlib axes, map metres)."""


class Renderer(Protocol):
    """Draws frames of one environment and owns what it draws on (e.g. a figure).

    :class:`envs.drawing.FrameRenderer` is the one the environment modules give; the simulator
    only calls it, so it imports no drawing code.
    """

    def draw(self, env: DrivingEnv, overlay: Overlay | None) -> np.ndarray:
        """An ``[H, W, 3]`` uint8 frame of ``env``'s current state, ``overlay`` drawn on top."""
        ...

    def close(self) -> None:
        """Release what the renderer holds (it may draw again afterwards)."""
        ...


class DrivingEnv(ParallelEnv):
    """A multi-agent driving environment (PettingZoo parallel API).

    Args:
        scenario: populates the world.
        config: settings.
        render_mode: None or ``"rgb_array"``.
        overlay: called as ``overlay(axes, env)`` after each rendered frame is drawn, e.g. to
            draw forecasts (matplotlib axes in map metres); the attribute ``overlay`` may be
            set later too.
        renderer: draws the frames of ``render_mode="rgb_array"`` (required with it).

    Raises:
        ValueError: a bad ``render_mode``, ``"rgb_array"`` without a renderer, or fewer than
            one agent.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "driving",
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: Scenario,
        config: EnvConfig,
        render_mode: str | None = None,
        overlay: Overlay | None = None,
        renderer: Renderer | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if render_mode == "rgb_array" and renderer is None:
            raise ValueError(
                "render_mode='rgb_array' needs a renderer, e.g. envs.drawing.FrameRenderer()"
            )
        if config.num_agents < 1:
            raise ValueError(f"num_agents must be at least 1, got {config.num_agents}")
        self.scenario = scenario
        self.config = config
        self.render_mode = render_mode
        self.overlay = overlay
        self.renderer = renderer
        self.max_cycles = config.max_cycles
        self.possible_agents = [f"agent_{i}" for i in range(config.num_agents)]
        self.agents: list[str] = []
        self.world: World | None = None  # built by reset()
        self.history: History | None = None
        self._rng = np.random.default_rng()
        self._slot: dict[str, int] = {}
        self._slots = np.zeros(0, dtype=np.int64)
        self._track: dict[str, str] = {}
        self.num_steps = 0
        self.warned_step_after_end = False  # see envs.sim.ended
        wc = config.world
        self._action_space = spaces.Box(
            low=np.array([-wc.max_accel, -wc.max_steer], dtype=np.float32),
            high=np.array([wc.max_accel, wc.max_steer], dtype=np.float32),
            dtype=np.float32,
        )
        size = config.observation.size
        self._observation_space = spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)

    # -------------------------------------------------------------- spaces
    def observation_space(self, agent: str) -> spaces.Box:
        """Flat float32 observation (the same object for every agent and call); layout in
        :mod:`envs.sim.observation`."""
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Box:
        """``[acceleration m/s², steering angle rad]``, bounded by ``config.world``."""
        return self._action_space

    # -------------------------------------------------------------- episode
    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Start an episode; ``seed`` makes it reproducible."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.world, slots = self.scenario.reset(self._rng)
        self.history = History(self.world.capacity, self.config.history_frames)
        self.agents = self.possible_agents[: len(slots)]
        self._slot = dict(zip(self.agents, (int(s) for s in slots), strict=True))
        self._slots = np.asarray(slots, dtype=np.int64)  # of the live agents, in agent order
        self._track = {a: str(self.world.track_id[s]) for a, s in self._slot.items()}
        self.num_steps = 0
        self.history.record(self.world)
        obs = build_observations(self.world, slots, self.config.observation)
        flags = dict.fromkeys(INFO_FLAGS, False)
        return (
            {a: obs[i] for i, a in enumerate(self.agents)},
            {a: dict(flags) for a in self.agents},
        )

    def _actions(self, actions: dict[str, Any]) -> np.ndarray:
        """``[C, 2]`` float64 actions of the live agents, in agent order (checked)."""
        try:
            out = np.array([actions[a] for a in self.agents], dtype=np.float64)
        except (KeyError, ValueError, TypeError):
            out = None
        if (
            out is None
            or out.shape != (len(self.agents), 2)
            or np.count_nonzero(np.isfinite(out)) != out.size
        ):
            for agent in self.agents:  # find the culprit for the message
                if agent not in actions:
                    raise ValueError(f"no action given for live agent {agent!r}")
                a = _numeric_action(agent, actions[agent])
                if a.shape != (2,):
                    raise ValueError(f"action of {agent!r} must have 2 values, got {a.shape}")
                if not np.all(np.isfinite(a)):
                    raise ValueError(f"action of {agent!r} is not finite: {a.tolist()}")
            out = np.array([np.asarray(actions[a], np.float64).reshape(2) for a in self.agents])
        return out

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """One 0.1 s step. Actions outside the Box are clipped to it; NaN or inf raise
        ``ValueError`` naming the agent. With no live agents (the episode is over) see
        :func:`envs.sim.ended.step_after_end`: five empty dicts, a warning the first time."""
        if not self.agents:
            return step_after_end(self, actions)
        assert self.world is not None and self.history is not None
        act = self._actions(actions)
        world, cfg = self.world, self.config
        slots = self._slots
        previous = world.action.take(slots, axis=0)
        ev = world.step(slots, act, self.scenario.replay(world))
        self.num_steps += 1
        col, off, goal = ev.collided[slots], ev.offroad[slots], ev.goal[slots]
        rew = rewards(
            cfg.reward,
            ev.progress[slots],
            goal,
            col,
            off,
            world.action.take(slots, axis=0),
            previous,
            cfg.world.max_accel,
            cfg.world.max_steer,
        )
        obs = build_observations(world, slots, cfg.observation)
        term = col | off | goal
        trunc = self.num_steps >= self.max_cycles
        agents = self.agents
        observations = dict(zip(agents, obs, strict=True))
        reward = dict(zip(agents, rew.tolist(), strict=True))
        term_l = term.tolist()
        terminations = dict(zip(agents, term_l, strict=True))
        if trunc:
            truncations = {a: not t for a, t in zip(agents, term_l, strict=True)}
        else:
            truncations = dict.fromkeys(agents, False)
        flags = {
            "collision": col,
            "offroad": off,
            "goal": goal,
            "collision_agent": ev.hit_controlled[slots],
            "collision_traffic": ev.hit_traffic[slots],
            "collision_standing": col & (world.speed.take(slots) < STANDING_SPEED),
        }
        rows = zip(*(value.tolist() for value in flags.values()), strict=True)  # one per agent
        infos = {a: dict(zip(flags, row, strict=True)) for a, row in zip(agents, rows, strict=True)}
        gone = slots if trunc else slots[term]
        if np.count_nonzero(ev.collided):  # background vehicles that crashed leave too
            gone = np.concatenate(
                [gone, (ev.collided & world.active & (world.kind == int(Kind.IDM))).nonzero()[0]]
            )
        world.remove(gone)
        if trunc or any(term_l):  # someone ended: update the agent list and slots
            self.agents = [] if trunc else [a for a, t in zip(agents, term_l, strict=True) if not t]
            self._slots = slots[:0] if trunc else slots[~term]
        self.scenario.maintain(world, self._rng)
        self.history.record(world)
        return observations, reward, terminations, truncations, infos

    # -------------------------------------------------------------- scene access
    def _require_reset(self) -> None:
        if self.world is None:
            raise RuntimeError("the environment has no state yet: call reset() first")

    def current_scene(self, num_frames: int = 10) -> Scene:
        """The last ``num_frames`` frames of every vehicle on the map now (controlled and
        background), with the map, as an :class:`envs.Scene`; see :meth:`History.scene`."""
        self._require_reset()
        return self.history.scene(
            self.world, self.scenario.lane_graph, num_frames, self.scenario.name
        )

    def agent_track_id(self, agent: str) -> str:
        """The track id of a (possible) agent in :meth:`current_scene`'s Scene."""
        if agent not in self._track:
            raise KeyError(f"unknown agent {agent!r}; agents of this episode: {list(self._track)}")
        return self._track[agent]

    def vehicle_states(self) -> dict[str, np.ndarray]:
        """The vehicles on the map now, cheaply: ``position [V, 2]`` m, ``heading [V]`` rad,
        ``velocity [V, 2]`` m/s, ``length [V]``, ``width [V]`` m, ``track_id [V]`` (str),
        ``controlled [V]`` bool; in the same order as :meth:`current_scene`'s agents."""
        self._require_reset()
        w = self.world
        idx = np.flatnonzero(w.active)
        return {
            "position": w.position[idx].copy(),
            "heading": w.heading[idx].copy(),
            "velocity": w.velocity[idx].copy(),
            "length": w.length[idx].copy(),
            "width": w.width[idx].copy(),
            "track_id": w.track_id[idx].astype(str),
            "controlled": w.kind[idx] == Kind.CONTROLLED,
        }

    # -------------------------------------------------------------- rendering
    def render(self) -> np.ndarray | None:
        """An ``[H, W, 3]`` uint8 frame when ``render_mode == "rgb_array"``, else None."""
        if self.render_mode is None:
            return None
        if self.world is None:
            raise RuntimeError("render() before reset(): call reset() first")
        assert self.renderer is not None  # checked by __init__
        return self.renderer.draw(self, self.overlay)

    def close(self) -> None:
        """Release the renderer's figure, if any."""
        if self.renderer is not None:
            self.renderer.close()


def _numeric_action(agent: str, action: Any) -> np.ndarray:
    """``[n]`` float64 values of one agent's action; anything that is not an array of real
    numbers (a string, a mapping, complex values) is a ``ValueError`` naming the agent."""
    array = np.asarray(action)
    if array.dtype.kind not in "biuf":
        raise ValueError(
            f"action of {agent!r} must be 2 real numbers, got "
            f"{type(action).__name__} {action!r:.80}"
        )
    return array.astype(np.float64).reshape(-1)
