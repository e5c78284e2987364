"""The driving world: lane maps (lanelet2), INTERACTION tracks and cases, the simulator and the
PettingZoo environments, and their single-agent Gymnasium versions (ids registered on import:
:mod:`envs.registration`). numpy only: nothing here imports torch."""

from envs.errors import InteractionDataError
from envs.lanegraph import LaneGraph, Lanelet
from envs.registration import register_gym_envs
from envs.scene import DT, FUTURE_FRAMES, HISTORY_FRAMES, Agents, AgentType, Scene

register_gym_envs()  # gymnasium.make("hpnet_marl/Intersection-v0"), see envs.registration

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
