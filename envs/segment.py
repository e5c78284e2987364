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


def window_starts(
    frames: np.ndarray, first: int, last: int, history: int, length: int, stride: int
) -> np.ndarray:
    """First frames of the windows to cut: ``s = first + k * stride`` (``k >= 0``) such that
    frames ``s .. s + length - 1`` lie in ``first..last`` and one of ``frames`` falls on the
    history frames ``s .. s + history - 1`` (windows with nobody observed are never built, so a
    gap in a recording costs nothing).

    Args:
        frames: ``[R]`` int, the frames that have rows.
        first, last: inclusive frame range to cut from.
        history: observed frames per window (>= 1).
        length: frames per window (>= history).
        stride: frames between two window starts (>= 1).
    Returns:
        ``[W]`` int64, increasing.
    """
    if history < 1 or length < history or stride < 1:
        raise ValueError(
            f"window_starts: need 1 <= history <= length and stride >= 1, got history {history}, "
            f"length {length}, stride {stride}"
        )
    occupied = np.unique(np.asarray(frames, dtype=np.int64))
    occupied = occupied[(occupied >= first) & (occupied <= last)] - first
    # a frame f falls on the history of windows k with k * stride in (f - history, f]
    k_low = np.maximum(-((history - 1 - occupied) // stride), 0)
    k_high = occupied // stride
    counts = np.maximum(k_high - k_low + 1, 0)
    offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    starts = first + np.unique(np.repeat(k_low, counts) + offsets) * stride
    return starts[starts + length - 1 <= last]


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
    for start in window_starts(frames, first, last, history, length, stride):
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
