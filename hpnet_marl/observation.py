"""The forecast observation of controlled agents: their nearest neighbours' joint forecasts.

For each controlled agent ``a`` (pose from the scene's newest frame): the ``M`` nearest other
agents that are valid now (Euclidean distance of current positions, nearest first), their
forecasts ``[K, F, 2]`` in ``a``'s own frame (:mod:`hpnet_marl.frames`), a mask of which of the
``M`` slots hold a real neighbour, and the scene-level mode probabilities. Modes are ordered most
probable first. Fixed shapes, so observation specs stay static; empty slots are zeros.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from envs.scene import Scene
from hpnet_marl.frames import to_agent_frame
from hpnet_marl.streams import JointForecast


@dataclass(frozen=True, eq=False)
class ForecastFeatures:
    """The forecast observation of ``A`` controlled agents.

    Attributes:
        forecast: ``[A, K, M, F, 2]`` float32 metres, agent ``a``'s frame: mode ``k``'s future
            positions of ``a``'s ``m``-th nearest neighbour.
        mask: ``[A, M]`` bool, slot ``m`` holds a real neighbour.
        probs: ``[A, K]`` float32, the scene-level mode probabilities (same for every agent),
            descending.
    """

    forecast: np.ndarray
    mask: np.ndarray
    probs: np.ndarray


def neighbour_forecasts(
    forecast: JointForecast,
    scene: Scene,
    controlled: Sequence[str | None],
    num_neighbors: int,
) -> ForecastFeatures:
    """The forecast observation of the controlled agents (see the module docstring).

    Args:
        forecast: the scene's joint forecast at its newest frame.
        scene: the scene the forecast was made from; its newest frame gives the poses.
        controlled: ``A`` track ids of the controlled agents, or None for an agent that is not in
            the scene any more (its row is all zeros, mask False).
        num_neighbors: ``M``.
    """
    num_modes, _, horizon, _ = forecast.trajectory.shape
    order = np.argsort(-forecast.probs, kind="stable")
    probs = forecast.probs[order]
    trajectory = forecast.trajectory[order]  # [K, N, F, 2]

    agents = scene.agents
    scene_index = {track: i for i, track in enumerate(agents.track_ids)}
    now_valid = agents.valid[:, -1]
    position = agents.position[:, -1]  # [S, 2]
    heading = agents.heading[:, -1]  # [S]

    candidates = np.array(
        [
            n
            for n, track in enumerate(forecast.track_ids)
            if forecast.valid[n] and track in scene_index and now_valid[scene_index[track]]
        ],
        dtype=np.int64,
    )
    cand_position = position[[scene_index[forecast.track_ids[n]] for n in candidates]]
    cand_position = cand_position.reshape(-1, 2)

    num_agents = len(controlled)
    out = np.zeros((num_agents, num_modes, num_neighbors, horizon, 2), dtype=np.float32)
    mask = np.zeros((num_agents, num_neighbors), dtype=bool)
    for a, track in enumerate(controlled):
        if track is None or track not in scene_index or not now_valid[scene_index[track]]:
            continue
        ego = scene_index[track]
        others = np.array(
            [c for c, n in enumerate(candidates) if forecast.track_ids[n] != track],
            dtype=np.int64,
        )
        if others.size == 0:
            continue
        dist = np.linalg.norm(cand_position[others] - position[ego], axis=-1)
        nearest = others[np.argsort(dist, kind="stable")[:num_neighbors]]
        chosen = trajectory[:, candidates[nearest]]  # [K, m, F, 2]
        out[a, :, : nearest.size] = to_agent_frame(
            chosen.astype(np.float64), position[ego], np.asarray(heading[ego])
        )
        mask[a, : nearest.size] = True
    return ForecastFeatures(
        forecast=out,
        mask=mask,
        probs=np.broadcast_to(probs, (num_agents, num_modes)).astype(np.float32),
    )
