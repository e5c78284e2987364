"""Case files: reading the synthetic fixtures, writing them back, and bad input."""

from __future__ import annotations

import math
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from envs.cases import read_cases, scenario_of, scene_from_tracks, write_cases
from envs.errors import InteractionDataError
from envs.lanegraph import LaneGraph
from envs.scene import Agents, AgentType, Scene
from envs.segment import segment_recording
from envs.tracks import TrackTable, read_tracks

ROOT = Path(__file__).parent / "fixtures" / "interaction"
TRAIN = ROOT / "train" / "SYN_Straight_train.csv"
VAL = ROOT / "val" / "SYN_Straight_val.csv"
TEST = ROOT / "test_multi-agent" / "SYN_Straight_obs.csv"
GRAPH = LaneGraph("SYN_Straight", {})
HEADER = "case_id,track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"


def assert_scenes_equal(a: Scene, b: Scene, *, heading_of_cars_only: bool = False) -> None:
    """Every field of two scenes equal, arrays exactly."""
    assert (a.scenario, a.case_id, a.dt, a.lane_graph) == (
        b.scenario,
        b.case_id,
        b.dt,
        b.lane_graph,
    )
    np.testing.assert_array_equal(a.frame_ids, b.frame_ids)
    for f in fields(Agents):
        x, y = getattr(a.agents, f.name), getattr(b.agents, f.name)
        if f.name == "heading" and heading_of_cars_only:
            cars = a.agents.agent_type == AgentType.CAR
            x, y = x[cars], y[cars]
        if isinstance(x, tuple):
            assert x == y
        else:
            assert x.dtype == y.dtype, f.name
            np.testing.assert_array_equal(x, y, err_msg=f.name)


def test_scenario_of_official_names() -> None:
    assert scenario_of("train/DR_CHN_Merging_ZS0_train.csv") == "DR_CHN_Merging_ZS0"
    assert scenario_of("DR_USA_Roundabout_FT_val.csv") == "DR_USA_Roundabout_FT"
    assert scenario_of("DR_USA_Intersection_EP0_obs.csv") == "DR_USA_Intersection_EP0"
    assert scenario_of("DR_LaneChange_ET1_train_3.csv") == "DR_LaneChange_ET1"
    assert scenario_of("cases.csv") == "cases"


def test_train_cases_values() -> None:
    scenes = read_cases(TRAIN, GRAPH)
    assert [s.case_id for s in scenes] == [1, 2]
    first = scenes[0]
    assert first.scenario == "SYN_Straight" and first.lane_graph is GRAPH
    np.testing.assert_array_equal(first.frame_ids, np.arange(1, 41))
    agents = first.agents
    assert agents.track_ids == ("1", "2", "3", "P1")
    assert agents.agent_type.tolist() == [0, 0, 0, 1]
    # cars 1 and 2 are seen on all 40 frames; car 3 from frame 30; P1 from 20 (not a vehicle).
    assert agents.predict.tolist() == [True, True, False, False]
    assert not agents.interest.any()
    assert agents.valid.sum(axis=1).tolist() == [40, 40, 11, 21]
    assert agents.position[2, 29].tolist() == [1.0, 1.75] and agents.velocity[2, 29].tolist() == [
        12.0,
        0.0,
    ]
    assert not agents.valid[2, 28] and agents.position[2, 28].tolist() == [0.0, 0.0]
    assert agents.length.tolist() == [4.5, 4.0, 5.0, 1.0] and agents.width.tolist() == [
        1.8,
        1.7,
        2.0,
        1.0,
    ]
    assert scenes[1].agents.track_ids == ("1", "2", "3", "4", "P1")


def test_pedestrian_heading_is_computed_within_the_case() -> None:
    (case,) = read_cases(VAL, GRAPH)
    assert case.agents.track_ids == ("1", "2", "3", "4", "P1", "P2")
    assert case.agents.predict.tolist() == [True, False, True, True, False, False]
    p1 = case.agents.heading[4, case.agents.valid[4]]
    # frames 51..59 drift slowly: no fast frame before them in this case, so the first fast
    # direction after them (walking -x, frames 60..70) is used.
    np.testing.assert_allclose(p1, [math.pi] * 20)
    assert np.all(case.agents.heading[5] == 0.0)


def test_test_cases_take_the_flags() -> None:
    (case,) = read_cases(TEST, GRAPH)
    np.testing.assert_array_equal(case.frame_ids, np.arange(11, 21))
    assert case.agents.track_ids == ("1", "2", "P1")
    assert case.agents.predict.tolist() == [True, True, False]
    assert case.agents.interest.tolist() == [True, False, False]


@pytest.mark.parametrize("path", [TRAIN, VAL, TEST], ids=["train", "val", "test"])
def test_writing_read_cases_gives_the_same_text(tmp_path: Path, path: Path) -> None:
    out = tmp_path / path.name
    write_cases(out, read_cases(path, GRAPH), with_flags=path == TEST)
    assert out.read_text() == path.read_text()
    again = read_cases(out, GRAPH)
    for a, b in zip(read_cases(path, GRAPH), again, strict=True):
        assert_scenes_equal(a, b)


def test_segmented_scenes_round_trip(tmp_path: Path) -> None:
    recording = ROOT / "recorded_trackfiles" / "SYN_Straight"
    table = TrackTable.concat(
        [
            read_tracks(recording / f)
            for f in ("vehicle_tracks_000.csv", "pedestrian_tracks_000.csv")
        ]
    )
    scenes = segment_recording(table, GRAPH, "SYN_Straight")
    for with_flags in (False, True):
        path = tmp_path / f"SYN_Straight_{with_flags}.csv"
        write_cases(path, scenes, with_flags=with_flags)
        back = read_cases(path, GRAPH, scenario="SYN_Straight")
        assert len(back) == len(scenes) == 7
        for a, b in zip(scenes, back, strict=True):
            # pedestrians' heading is recomputed within the case (P1 is slow before frame 30)
            assert_scenes_equal(a, b, heading_of_cars_only=True)


def test_the_same_track_and_frame_in_two_cases_is_fine(tmp_path: Path) -> None:
    rows = [f"{c}.0,7,{f},{f}00,car,{f}.0,0.0,10.0,0.0,0.0,4.0,2.0" for c in (1, 2) for f in (5, 6)]
    path = tmp_path / "X_train.csv"
    path.write_text("\n".join([HEADER, *rows]) + "\n")
    scenes = read_cases(path, GRAPH)
    assert [s.case_id for s in scenes] == [1, 2] and scenes[1].agents.position[0, 1].tolist() == [
        6.0,
        0.0,
    ]


def _case_text(rows: list[str], flags: str = "") -> str:
    return "\n".join([HEADER + flags, *rows]) + "\n"


CASE_ROW = "1.0,7,5,500,car,1.0,0.0,10.0,0.0,0.0,4.0,2.0"
FLAGS = ",track_to_predict,interesting_agent"
NEXT_ROW = CASE_ROW.replace(",5,500", ",6,600")
BAD_CASES = [
    # (description, file text, line, field, words in the message)
    ("fractional case id", _case_text(["1.5,7,5,500,car,1,0,10,0,0,4,2"]), 2, "case_id", "integer"),
    ("duplicate", _case_text([CASE_ROW, CASE_ROW]), 3, "frame_id", "duplicated"),
    (
        "one flag column",
        _case_text([CASE_ROW + ",1"], FLAGS[:17]),
        1,
        "interesting_agent",
        "not this",
    ),
    ("flag not 0/1", _case_text([CASE_ROW + ",2,0"], FLAGS), 2, "track_to_predict", "0 or 1"),
    (
        "flag changes",
        _case_text([CASE_ROW + ",1,0", NEXT_ROW + ",0,0"], FLAGS),
        3,
        "track_to_predict",
        "same",
    ),
    ("missing case_id", HEADER[8:] + "\n", 1, "case_id", "missing"),
    (
        "case too long",
        _case_text([CASE_ROW, CASE_ROW.replace(",5,500", ",99999,9999900")]),
        3,
        "frame_id",
        "at most 10000 frames",
    ),
]


@pytest.mark.parametrize(
    ("what", "text", "line", "field", "words"), BAD_CASES, ids=[b[0] for b in BAD_CASES]
)
def test_bad_case_files(
    tmp_path: Path, what: str, text: str, line: int, field: str, words: str
) -> None:
    path = tmp_path / "X_obs.csv"
    path.write_text(text)
    with pytest.raises(InteractionDataError) as caught:
        read_cases(path, GRAPH)
    assert (caught.value.line, caught.value.field) == (line, field), what
    assert str(path) in str(caught.value) and words in str(caught.value)


def test_write_cases_refuses_unwritable_scene_lists(tmp_path: Path) -> None:
    scenes = read_cases(TRAIN, GRAPH)
    with pytest.raises(ValueError, match="repeated case_id"):
        write_cases(tmp_path / "a.csv", [scenes[0], scenes[0]], with_flags=False)
    anonymous = Scene("SYN_Straight", GRAPH, scenes[0].agents, scenes[0].frame_ids)
    with pytest.raises(ValueError, match="needs a case_id"):
        write_cases(tmp_path / "a.csv", [anonymous], with_flags=False)
    other = Scene("OTHER", GRAPH, scenes[1].agents, scenes[1].frame_ids, case_id=9)
    with pytest.raises(ValueError, match="several scenarios"):
        write_cases(tmp_path / "a.csv", [scenes[0], other], with_flags=False)


def test_scene_from_tracks_checks_its_arguments() -> None:
    table = read_tracks(ROOT / "recorded_trackfiles" / "SYN_Straight" / "vehicle_tracks_000.csv")
    with pytest.raises(ValueError, match="consecutive"):
        scene_from_tracks(table, np.array([1, 3]), scenario="S", lane_graph=GRAPH)
    with pytest.raises(ValueError, match="no flag for track '2'"):
        scene_from_tracks(
            table, np.arange(1, 5), scenario="S", lane_graph=GRAPH, predict={"1": True}
        )
    scene = scene_from_tracks(table, np.arange(95, 101), scenario="S", lane_graph=GRAPH)
    assert scene.agents.track_ids == ("1", "3")  # the cars with rows on frames 95..100
    assert scene.agents.predict.tolist() == [True, True]


@settings(
    max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_mangled_case_file_raises_only_interaction_data_error(
    tmp_path: Path, data: st.DataObject
) -> None:
    text = list(TEST.read_text()[:900])
    for _ in range(data.draw(st.integers(1, 5))):
        where = data.draw(st.integers(0, len(text) - 1))
        text[where] = data.draw(st.sampled_from(list(',.\n"-e0123456789 Px')))
    path = tmp_path / "X_obs.csv"
    path.write_text("".join(text))
    try:
        scenes = read_cases(path, GRAPH)
    except InteractionDataError as error:
        assert str(path) in str(error)
    else:
        assert all(np.isfinite(s.agents.position).all() for s in scenes)
