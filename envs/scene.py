"""The Scene contract between the world layer (``envs``) and the forecaster (``prediction``).

A :class:`Scene` is one window of traffic on one map: every agent's per-frame state with a
validity mask, and a reference to the scenario's :class:`~envs.lanegraph.LaneGraph`. The same
type comes from an INTERACTION case file, a cut of a recording, or a live simulator state.
Coordinates are the dataset's local metres; time steps are ``dt = 0.1 s`` apart.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from envs.lanegraph import LaneGraph

DT = 0.1
"""Seconds between two frames (INTERACTION records at 10 Hz)."""

HISTORY_FRAMES = 10
"""Observed frames of a challenge case (1 s)."""

FUTURE_FRAMES = 30
"""Frames to forecast after the last observed one (3 s)."""

CASE_FRAMES = HISTORY_FRAMES + FUTURE_FRAMES


class AgentType(enum.IntEnum):
    """Agent classes of INTERACTION (``agent_type`` column)."""

    CAR = 0
    PEDESTRIAN_BICYCLE = 1


@dataclass(frozen=True, eq=False)
class Agents:
    """Per-agent, per-frame states of ``N`` agents over ``T`` frames.

    Attributes:
        track_ids: ``N`` track ids as the files write them (``"12"``, or ``"P4"`` for pedestrians).
        agent_type: ``[N]`` int8, values of :class:`AgentType`.
        position: ``[N, T, 2]`` float64, metres, map frame. Zero where not valid.
        velocity: ``[N, T, 2]`` float64, m/s, map frame. Zero where not valid.
        heading: ``[N, T]`` float64, radians in (-pi, pi], map frame. For pedestrians and
            bicycles (the files give none) the direction of travel, held while slower than
            0.5 m/s. Zero where not valid.
        valid: ``[N, T]`` bool, whether the agent was observed at that frame.
        length: ``[N]`` float64, metres (1.0 for pedestrians/bicycles, which have no size).
        width: ``[N]`` float64, metres (1.0 for pedestrians/bicycles).
        predict: ``[N]`` bool, the agents scored by the joint metrics (``track_to_predict``).
        interest: ``[N]`` bool, ``interesting_agent`` of the test cases (False elsewhere).
    """

    track_ids: tuple[str, ...]
    agent_type: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    heading: np.ndarray
    valid: np.ndarray
    length: np.ndarray
    width: np.ndarray
    predict: np.ndarray
    interest: np.ndarray

    @property
    def num_agents(self) -> int:
        return len(self.track_ids)

    @property
    def num_frames(self) -> int:
        return int(self.valid.shape[1])


@dataclass(frozen=True, eq=False)
class Scene:
    """One scene: a map and the agents on it over consecutive frames.

    Attributes:
        scenario: the location name, e.g. ``"DR_USA_Intersection_EP0"``; also the map's name.
        lane_graph: the scenario's map (shared between scenes of one scenario).
        agents: the agents' tracks, ``T`` frames long.
        frame_ids: ``[T]`` int64, the files' ``frame_id`` of each frame.
        case_id: the case file's ``case_id``, or None for a cut that has none.
        dt: seconds between frames.
    """

    scenario: str
    lane_graph: LaneGraph
    agents: Agents
    frame_ids: np.ndarray
    case_id: int | None = None
    dt: float = DT
    extras: dict[str, object] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(self.frame_ids.shape[0])
