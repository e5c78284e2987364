"""The forecast observation of controlled agents: their nearest neighbours' joint forecasts.

For each controlled agent ``a`` (pose from the scene's newest frame): the ``M`` nearest other
agents that are valid now (Euclidean distance of current positions, nearest first), their
forecasts ``[K, F, 2]`` in ``a``'s own frame (:mod:`hpnet_marl.frames`), a mask of which of the
``M`` slots hold a real neighbour, and the scene-level mode probabilities. Modes are ordered most
probable first. Fixed shapes, so observation specs stay static; empty slots are zeros, and so
are the trajectories of a mode whose probability is exactly 0 (the oracle's unused modes,
:mod:`hpnet_marl.oracle`: a mode that cannot happen carries no positions).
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
    rows = [
        (a, scene_index[track])
        for a, track in enumerate(controlled)
        if track is not None and track in scene_index and now_valid[scene_index[track]]
    ]
    if rows and candidates.size:
        row, ego = (np.array(x, dtype=np.int64) for x in zip(*rows, strict=True))
        cand_tracks = np.array([forecast.track_ids[n] for n in candidates], dtype=object)
        ego_tracks = np.array([agents.track_ids[e] for e in ego], dtype=object)
        dist = np.linalg.norm(cand_position[None] - position[ego][:, None], axis=-1)  # [R, C]
        dist[cand_tracks[None, :] == ego_tracks[:, None]] = np.inf  # never oneself
        count = min(num_neighbors, candidates.size)
        nearest = np.argsort(dist, axis=1, kind="stable")[:, :count]  # [R, m]
        real = np.take_along_axis(dist, nearest, axis=1) < np.inf  # [R, m]
        chosen = trajectory[:, candidates[nearest]]  # [K, R, m, F, 2]
        local = to_agent_frame(
            chosen.transpose(1, 0, 2, 3, 4).astype(np.float64), position[ego], heading[ego]
        )  # [R, K, m, F, 2]
        out[row, :, :count] = np.where(real[:, None, :, None, None], local, 0.0)
        out[:, probs == 0] = 0.0  # impossible modes are empty (module docstring)
        mask[row, :count] = real
    return ForecastFeatures(
        forecast=out,
        mask=mask,
        probs=np.broadcast_to(probs, (num_agents, num_modes)).astype(np.float32),
    )
