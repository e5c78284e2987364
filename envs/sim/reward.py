"""Per-agent rewards from a step's events."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms.

    ``reward = progress * (metres gained along the route) + goal * [goal reached]
    - collision * [collided] - offroad * [left the drivable area]
    - comfort * ((delta accel / max_accel)² + (delta steer / max_steer)²)``,
    the deltas being the change of the (clipped) action since the previous step.
    """

    progress: float = 0.1
    goal: float = 10.0
    collision: float = 10.0
    offroad: float = 5.0
    comfort: float = 0.05


def rewards(
    weights: RewardWeights,
    progress: np.ndarray,
    goal: np.ndarray,
    collided: np.ndarray,
    offroad: np.ndarray,
    action: np.ndarray,
    previous_action: np.ndarray,
    max_accel: float,
    max_steer: float,
) -> np.ndarray:
    """Rewards of ``C`` agents, ``[C]`` float64.

    Args:
        weights: the weights.
        progress: ``[C]`` metres.  goal, collided, offroad: ``[C]`` bool.
        action, previous_action: ``[C, 2]`` clipped actions (m/s², radians).
        max_accel, max_steer: the action bounds used to normalise the comfort term.
    """
    jerk = (action - previous_action) / _scale(max_accel, max_steer)
    jerk *= jerk
    return (
        weights.progress * progress
        + weights.goal * goal
        - weights.collision * collided
        - weights.offroad * offroad
        - weights.comfort * (jerk[:, 0] + jerk[:, 1])
    )


@functools.lru_cache(maxsize=8)
def _scale(max_accel: float, max_steer: float) -> np.ndarray:
    """The ``[2]`` action scale ``(max_accel, max_steer)``, read-only (cached and shared between
    calls)."""
    scale = np.array([max_accel, max_steer])
    scale.flags.writeable = False
    return scale
