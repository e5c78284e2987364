"""The driving world: lane maps (lanelet2), INTERACTION tracks and cases, the simulator and the
PettingZoo environments. numpy only: nothing here imports torch."""

from envs.errors import InteractionDataError
from envs.lanegraph import LaneGraph, Lanelet
from envs.scene import DT, FUTURE_FRAMES, HISTORY_FRAMES, Agents, AgentType, Scene

__all__ = [
    "DT",
    "FUTURE_FRAMES",
    "HISTORY_FRAMES",
    "AgentType",
    "Agents",
    "InteractionDataError",
    "LaneGraph",
    "Lanelet",
    "Scene",
]
