"""Segmenter: window counts, agents and predicted vehicles of the synthetic recording, by hand.

The recording (tests/envs/fixtures/make_fixtures.py) spans frames 1..100: cars 1 (1..100),
2 (1..60), 3 (30..100), 4 (41..90); pedestrians P1 (20..70), P2 (80..90).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from envs.lanegraph import LaneGraph
from envs.segment import segment_recording, window_starts
from envs.tracks import TrackTable, read_tracks

RECORDING = (
    Path(__file__).parent / "fixtures" / "interaction" / "recorded_trackfiles" / "SYN_Straight"
)
GRAPH = LaneGraph("SYN_Straight", {})


@pytest.fixture(scope="module")
def table() -> TrackTable:
    return TrackTable.concat(
        [
            read_tracks(RECORDING / name)
            for name in ("vehicle_tracks_000.csv", "pedestrian_tracks_000.csv")
        ]
    )


def test_window_starts() -> None:
    every = np.arange(1, 101)
    assert window_starts(every, 1, 100, 10, 40, 10).tolist() == [1, 11, 21, 31, 41, 51, 61]
    assert window_starts(every, 1, 100, 10, 40, 20).tolist() == [1, 21, 41, 61]
    assert window_starts(every, 5, 44, 10, 40, 10).tolist() == [5]
    assert window_starts(every, 5, 43, 10, 40, 10).tolist() == []
    # frames 1..5 and 10**12: only windows whose history (10 frames) holds one of them
    sparse = np.r_[np.arange(1, 6), 10**12]
    assert window_starts(sparse, 1, 10**12 + 50, 10, 40, 10).tolist() == [1, 10**12 - 9]
    assert window_starts(sparse, 1, 10**12 + 50, 10, 40, 3).tolist() == [
        1,
        4,
        *range(10**12 - 9, 10**12 + 1, 3),
    ]
    with pytest.raises(ValueError, match="stride"):
        window_starts(every, 1, 100, 10, 40, 0)


def test_default_cut(table: TrackTable) -> None:
    scenes = segment_recording(table, GRAPH, "SYN_Straight")
    # windows start at 1, 11, ..., 61 (61 + 39 = 100); every one has two cars seen on all 40
    # frames: cars 1 and 2 until frame 60, then 1 and 3; car 4 (41..90) also fits 41..80, 51..90.
    assert [int(s.frame_ids[0]) for s in scenes] == [1, 11, 21, 31, 41, 51, 61]
    assert [s.case_id for s in scenes] == [1, 2, 3, 4, 5, 6, 7]
    assert all(s.num_frames == 40 and s.scenario == "SYN_Straight" for s in scenes)
    assert [int(s.agents.predict.sum()) for s in scenes] == [2, 2, 2, 2, 3, 3, 2]
    # agents: the tracks seen on one of the 10 history frames (P2, 80..90, never is).
    assert [s.agents.track_ids for s in scenes] == [
        ("1", "2"),
        ("1", "2", "P1"),
        ("1", "2", "3", "P1"),
        ("1", "2", "3", "P1"),
        ("1", "2", "3", "4", "P1"),
        ("1", "2", "3", "4", "P1"),
        ("1", "3", "4", "P1"),
    ]
    predicted = [
        tuple(t for t, p in zip(s.agents.track_ids, s.agents.predict, strict=True) if p)
        for s in scenes
    ]
    assert predicted[4] == ("1", "3", "4") and predicted[6] == ("1", "3")


def test_min_predicted_and_stride(table: TrackTable) -> None:
    three = segment_recording(table, GRAPH, "S", min_predicted=3)
    assert [int(s.frame_ids[0]) for s in three] == [41, 51] and [s.case_id for s in three] == [1, 2]
    assert segment_recording(table, GRAPH, "S", min_predicted=4) == []
    assert len(segment_recording(table, GRAPH, "S", stride=20)) == 4
    # 20-frame cases (5 + 15), stride 10: starts 1..81; cars 1 and 3 cover any window from 30 on.
    short = segment_recording(table, GRAPH, "S", history=5, future=15)
    assert [int(s.frame_ids[0]) for s in short] == list(range(1, 82, 10))


def test_case_values_are_the_recording_rows(table: TrackTable) -> None:
    scene = segment_recording(table, GRAPH, "S")[4]  # frames 41..80
    agents = scene.agents
    n = agents.track_ids.index("4")
    # car 4 starts at frame 41 at x = 10, 5 m/s: at frame 80 (index 39) x = 10 + 0.5 * 39.
    assert agents.valid[n].all() and agents.position[n, 39] == pytest.approx([29.5, 5.25])
    assert (agents.length[n], agents.width[n]) == (12.0, 2.5)
    p = agents.track_ids.index("P1")
    assert agents.valid[p].tolist() == [True] * 30 + [False] * 10  # P1 ends at frame 70
    rows = (table.track_id == "P1") & (table.frame_id >= 41) & (table.frame_id <= 70)
    np.testing.assert_array_equal(
        agents.position[p, :30], np.stack([table.x[rows], table.y[rows]], -1)
    )
    np.testing.assert_array_equal(agents.heading[p, :30], table.psi_rad[rows])


def test_frame_range_and_empty(table: TrackTable) -> None:
    scenes = segment_recording(table, GRAPH, "S", frame_range=(1, 80))
    assert [int(s.frame_ids[-1]) for s in scenes] == [40, 50, 60, 70, 80]
    assert segment_recording(table.take(np.zeros(len(table), bool)), GRAPH, "S") == []
    with pytest.raises(ValueError, match="history"):
        segment_recording(table, GRAPH, "S", history=0)
