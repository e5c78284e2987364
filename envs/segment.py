"""Cut a recording into challenge-style cases: 40-frame windows (10 observed + 30 to forecast).

Windows start at the recording's first frame and every ``stride`` frames after it, and must fit
inside the recording. A window's agents are the tracks observed on at least one of its history
frames (an agent first seen in the future cannot be forecast, and a test case file could not
hold it); the agents to predict are, as the challenge marks them, the vehicles observed on all
of its frames. Windows with fewer than ``min_predicted`` such vehicles are dropped.
"""

from __future__ import annotations

import numpy as np

from envs.cases import scene_from_tracks
from envs.lanegraph import LaneGraph
from envs.scene import FUTURE_FRAMES, HISTORY_FRAMES, Scene
from envs.tracks import TrackTable


def window_starts(first: int, last: int, length: int, stride: int) -> np.ndarray:
    """``[W]`` int64: first frames of the ``length``-frame windows, ``stride`` apart from
    ``first``, that end at or before ``last`` (frames ``first..last`` inclusive)."""
    if length < 1 or stride < 1:
        raise ValueError(f"window length and stride must be >= 1, got {length} and {stride}")
    return np.arange(first, last - length + 2, stride, dtype=np.int64)


def segment_recording(
    table: TrackTable,
    lane_graph: LaneGraph,
    scenario: str,
    history: int = HISTORY_FRAMES,
    future: int = FUTURE_FRAMES,
    stride: int = 10,
    min_predicted: int = 1,
    *,
    frame_range: tuple[int, int] | None = None,
) -> list[Scene]:
    """Cut ``table`` (one recording) into cases of ``history + future`` frames.

    Args:
        table: the recording's rows (vehicles, and pedestrians if any).
        lane_graph: the scenario's map, shared by the scenes.
        scenario: the scenario name.
        history: observed frames per case (>= 1).
        future: frames to forecast per case (>= 0).
        stride: frames between the starts of two windows (>= 1).
        min_predicted: keep windows with at least this many vehicles to predict.
        frame_range: ``(first, last)`` inclusive frames to cut from; the whole recording when
            None. Rows outside it are ignored.
    Returns:
        The kept cases in time order, ``case_id`` 1, 2, ... and ``frame_ids`` the recording's.
    Raises:
        ValueError: ``history < 1``, ``future < 0`` or ``stride < 1``.
    """
    if history < 1 or future < 0:
        raise ValueError(
            f"segment_recording: need history >= 1 and future >= 0, got {history}, {future}"
        )
    if len(table) == 0:
        return []
    first, last = frame_range or (int(table.frame_id.min()), int(table.frame_id.max()))
    length = history + future
    order = np.argsort(table.frame_id, kind="stable")
    frames = table.frame_id[order]
    scenes: list[Scene] = []
    for start in window_starts(first, last, length, stride):
        lo, mid, hi = np.searchsorted(frames, [start, start + history, start + length])
        observed = np.unique(table.track_id[order[lo:mid]])
        rows = order[lo:hi]
        rows = np.sort(rows[np.isin(table.track_id[rows], observed)])
        scene = scene_from_tracks(
            table.take(rows),
            np.arange(start, start + length),
            scenario=scenario,
            lane_graph=lane_graph,
            case_id=len(scenes) + 1,
        )
        if int(scene.agents.predict.sum()) >= min_predicted:
            scenes.append(scene)
    return scenes
