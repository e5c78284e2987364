"""A tiny scripted PettingZoo env with the scene API of :mod:`envs` environments.

Vehicles drive straight; each controlled agent's action is its acceleration along its heading
(m/s², clipped to [-1, 1]); other traffic keeps its velocity. Lets the hpnet_marl tests check
geometry exactly and run fast, independent of the simulator.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import ClassVar

import gymnasium
import numpy as np
import pytest
from pettingzoo import ParallelEnv

from envs.lanegraph import LaneGraph
from envs.scene import DT, Agents, Scene


class StraightTrafficEnv(ParallelEnv):
    """``V`` vehicles from ``starts`` (rows ``x, y, vx, vy``); the first ``num_controlled`` are the
    agents ``agent_0 ..``; episodes are truncated after ``max_steps`` steps."""

    metadata: ClassVar[dict] = {"name": "straight_traffic_v0", "render_modes": []}

    def __init__(
        self, starts: Sequence[Sequence[float]], num_controlled: int, max_steps: int = 20
    ) -> None:
        self.starts = np.asarray(starts, dtype=np.float64)
        self.track_ids = tuple(str(10 + i) for i in range(len(self.starts)))
        self.possible_agents = [f"agent_{i}" for i in range(num_controlled)]
        self.agents: list[str] = []
        self.max_steps = max_steps
        self.lane_graph = LaneGraph("straight", {})
        self._history: list[np.ndarray] = []
        self._rng = np.random.default_rng(0)
        self._observation_spaces = {
            a: gymnasium.spaces.Box(-np.inf, np.inf, (4,), np.float32) for a in self.possible_agents
        }
        self._action_spaces = {
            a: gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32) for a in self.possible_agents
        }

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._action_spaces[agent]

    def _observations(self) -> dict[str, np.ndarray]:
        state = self._history[-1]
        return {a: state[i].astype(np.float32) for i, a in enumerate(self.agents)}

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self._history = [self.starts.copy()]
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]):
        state = self._history[-1].copy()
        for i, agent in enumerate(self.agents):
            speed = np.linalg.norm(state[i, 2:])
            if speed > 0 and agent in actions:
                accel = float(np.clip(np.asarray(actions[agent]).reshape(-1)[0], -1.0, 1.0))
                state[i, 2:] *= max(speed + accel * DT, 0.0) / speed
        state[:, :2] += DT * state[:, 2:]
        self._history.append(state)
        truncated = len(self._history) > self.max_steps
        agents = list(self.agents)
        obs = self._observations()
        rewards = {a: float(state[i, 2]) * DT for i, a in enumerate(agents)}
        if truncated:
            self.agents = []
        return (
            obs,
            rewards,
            {a: False for a in agents},
            {a: truncated for a in agents},
            {a: {} for a in agents},
        )

    def agent_track_id(self, agent: str) -> str:
        return self.track_ids[self.possible_agents.index(agent)]

    def current_scene(self, num_frames: int = 10) -> Scene:
        frames = self._history[-num_frames:]
        pad = num_frames - len(frames)
        count = len(self.starts)
        states = np.zeros((count, num_frames, 4))
        states[:, pad:] = np.stack(frames, axis=1)
        valid = np.zeros((count, num_frames), dtype=bool)
        valid[:, pad:] = True
        heading = np.where(valid, np.arctan2(states[..., 3], states[..., 2]), 0.0)
        agents = Agents(
            track_ids=self.track_ids,
            agent_type=np.zeros(count, dtype=np.int8),
            position=states[..., :2].copy(),
            velocity=states[..., 2:].copy(),
            heading=heading,
            valid=valid,
            length=np.full(count, 4.5),
            width=np.full(count, 1.8),
            predict=np.ones(count, dtype=bool),
            interest=np.zeros(count, dtype=bool),
        )
        first = len(self._history) - len(frames)
        return Scene(
            scenario="straight",
            lane_graph=self.lane_graph,
            agents=agents,
            frame_ids=np.arange(first - pad, first - pad + num_frames, dtype=np.int64),
        )


def make_straight_env(max_steps: int = 20) -> StraightTrafficEnv:
    """Five vehicles on a 2-D plane: three controlled, two traffic; headings of all kinds."""
    starts = [
        (0.0, 0.0, 5.0, 0.0),
        (0.0, 3.5, 5.0, 0.0),
        (20.0, -10.0, 0.0, 4.0),
        (-15.0, 2.0, 3.0, 3.0),
        (40.0, 40.0, -2.0, 0.0),
    ]
    return StraightTrafficEnv(starts, num_controlled=3, max_steps=max_steps)


@pytest.fixture
def straight_env_factory() -> Callable[..., StraightTrafficEnv]:
    """``factory(max_steps=20)`` -> a fresh :class:`StraightTrafficEnv`."""
    return make_straight_env
