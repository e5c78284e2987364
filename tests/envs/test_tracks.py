"""Track-file reader: values from the synthetic fixtures, and InteractionDataError on bad input."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from envs import tracks
from envs.errors import InteractionDataError
from envs.scene import AgentType
from envs.tracks import TrackTable, file_heading, read_tracks, travel_heading

FIXTURES = Path(__file__).parent / "fixtures"
RECORDING = FIXTURES / "interaction" / "recorded_trackfiles" / "SYN_Straight"
HEADER = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"
GOOD_ROWS = ["1,1,100,car,1.0,2.0,3.0,0.0,0.5,4.0,1.8", "1,2,200,car,1.3,2.0,3.0,0.0,0.5,4.0,1.8"]


def _write(tmp_path: Path, text: str, name: str = "vehicle_tracks_000.csv") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_committed_fixtures_are_what_make_fixtures_writes(tmp_path: Path) -> None:
    spec = importlib.util.spec_from_file_location("make_fixtures", FIXTURES / "make_fixtures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    written = module.write_all(tmp_path)
    assert len(written) == 6
    for path in written:
        committed = FIXTURES / "interaction" / path.relative_to(tmp_path)
        assert path.read_bytes() == committed.read_bytes(), (
            f"{committed} is stale: rerun make_fixtures"
        )


def test_vehicle_file_values() -> None:
    table = read_tracks(RECORDING / "vehicle_tracks_000.csv")
    assert len(table) == 100 + 60 + 71 + 50
    assert table.track_ids() == ("1", "2", "3", "4")
    assert table.frame_id.dtype == np.int64 and table.agent_type.dtype == np.int8
    assert np.all(table.agent_type == AgentType.CAR)
    row = np.flatnonzero((table.track_id == "3") & (table.frame_id == 40))[0]
    # car 3 starts at frame 30 at x = 1 and drives 12 m/s: 10 frames later x = 13 m.
    assert table.x[row] == pytest.approx(13.0)
    assert (table.y[row], table.vx[row], table.vy[row]) == (1.75, 12.0, 0.0)
    assert (table.length[row], table.width[row], table.timestamp_ms[row]) == (5.0, 2.0, 4000)
    assert np.all(table.psi_rad == 0.0)


def test_pedestrian_file_heading_and_size() -> None:
    table = read_tracks(RECORDING / "pedestrian_tracks_000.csv")
    assert table.track_ids() == ("P1", "P2")
    assert np.all(table.agent_type == AgentType.PEDESTRIAN_BICYCLE)
    assert np.all(table.length == 1.0) and np.all(table.width == 1.0)
    p1 = table.take(table.track_id == "P1")
    assert p1.frame_id.tolist() == list(range(20, 71))
    # slow (0.2 m/s) before walking +y: the first fast direction; slow drift held; then -x.
    expected = [math.pi / 2] * 40 + [math.pi] * 11
    np.testing.assert_allclose(p1.psi_rad, expected)
    p2 = table.take(table.track_id == "P2")
    assert np.all(p2.psi_rad == 0.0)  # never faster than 0.5 m/s


def test_concat_keeps_rows_and_refuses_shared_ids() -> None:
    cars = read_tracks(RECORDING / "vehicle_tracks_000.csv")
    people = read_tracks(RECORDING / "pedestrian_tracks_000.csv")
    both = TrackTable.concat([cars, people])
    assert len(both) == len(cars) + len(people)
    assert both.track_ids() == ("1", "2", "3", "4", "P1", "P2")
    with pytest.raises(ValueError, match="track ids in two tables"):
        TrackTable.concat([cars, cars])


def test_file_heading_range_and_identity_inside() -> None:
    angles = np.array([-math.pi, math.pi, 3 * math.pi, -3.0, 0.1 + 2 * math.pi, 7.0])
    wrapped = file_heading(angles)
    np.testing.assert_allclose(wrapped, [math.pi, math.pi, math.pi, -3.0, 0.1, 7.0 - 2 * math.pi])
    inside = np.array([-3.0, 0.25, math.pi])
    assert np.array_equal(file_heading(inside), inside)


def test_travel_heading_holds_per_track() -> None:
    vx = np.array([0.0, 1.0, 0.1, 0.0, 0.0, 0.3])
    vy = np.array([0.1, 0.0, 0.0, -2.0, 0.0, 0.0])
    group = np.array([0, 0, 0, 1, 1, 2])
    # track 0: slow, east, slow -> 0, 0, 0; track 1: south then held; track 2: never fast -> 0.
    np.testing.assert_allclose(
        travel_heading(vx, vy, group), [0, 0, 0, -math.pi / 2, -math.pi / 2, 0]
    )


PED_HEADER = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy"
ROW, ROW2 = GOOD_ROWS
BAD_INPUTS = [
    # (description, file text, line, field, words in the message)
    ("missing column", f"{PED_HEADER[:-3]}\n1,1,100,car,1,2,3\n", 1, "vy", "missing"),
    ("non-numeric", f"{HEADER}\n{ROW}\n1,2,200,car,abc,2,3,0,0.5,4,1.8\n", 3, "x", "'abc'"),
    ("NaN", f"{HEADER}\n1,1,100,car,1,nan,3,0,0.5,4,1.8\n", 2, "y", "finite"),
    ("inf", f"{HEADER}\n{ROW}\n1,2,200,car,1,2,inf,0,0.5,4,1.8\n", 3, "vx", "finite"),
    ("duplicate", f"{HEADER}\n{ROW}\n{ROW2}\n{ROW}\n", 4, "frame_id", "duplicated"),
    ("out of order", f"{HEADER}\n{ROW2}\n{ROW}\n", 3, "frame_id", "out of order"),
    ("unknown type", f"{HEADER}\n1,1,100,truck,1,2,3,0,0.5,4,1.8\n", 2, "agent_type", "'truck'"),
    ("field count", f"{HEADER}\n{ROW}\n1,2,200,car,1,2\n", 3, None, "expected 11 fields"),
    ("fractional frame", f"{HEADER}\n1,1.5,100,car,1,2,3,0,0.5,4,1.8\n", 2, "frame_id", "integer"),
    ("empty car size", f"{HEADER}\n1,1,100,car,1,2,3,0,0.5,,1.8\n", 2, "length", "empty"),
    ("negative size", f"{HEADER}\n1,1,100,car,1,2,3,0,0.5,-4,1.8\n", 2, "length", "positive"),
    ("size changes", f"{HEADER}\n{ROW}\n1,2,200,car,1.3,2,3,0,0.5,4.1,1.8\n", 3, "length", "same"),
    ("car without size", f"{PED_HEADER}\n1,1,100,car,1,2,3,0\n", 2, "psi_rad", "car row"),
    ("empty file", "", 1, None, "empty file"),
    ("empty track id", f"{HEADER}\n,1,100,car,1,2,3,0,0.5,4,1.8\n", 2, "track_id", "empty"),
]


@pytest.mark.parametrize(
    ("what", "text", "line", "field", "words"), BAD_INPUTS, ids=[b[0] for b in BAD_INPUTS]
)
def test_bad_input_names_file_line_and_field(
    tmp_path: Path, what: str, text: str, line: int, field: str | None, words: str
) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(InteractionDataError) as caught:
        read_tracks(path)
    error = caught.value
    assert error.path == path and error.line == line and error.field == field, what
    message = str(error)
    assert str(path) in message and f"line {line}" in message and words in message
    if field is not None:
        assert f"field '{field}'" in message


def test_the_first_unknown_agent_type_is_reported(tmp_path: Path) -> None:
    rows = ["1,1,100,van,1,2,3,0,0.5,4,1.8", "2,1,100,bus,1,2,3,0,0.5,4,1.8"]
    with pytest.raises(InteractionDataError) as caught:
        read_tracks(_write(tmp_path, "\n".join([HEADER, ROW, *rows]) + "\n"))
    assert caught.value.line == 3 and "'van'" in str(caught.value)


def test_blank_lines_are_skipped_and_lines_still_counted(tmp_path: Path) -> None:
    text = f"\n{HEADER}\n{ROW}\n\n{ROW2}\n1,3,300,car,oops,2,3,0,0.5,4,1.8\n"
    with pytest.raises(InteractionDataError) as caught:
        read_tracks(_write(tmp_path, text))
    assert (caught.value.line, caught.value.field) == (6, "x")
    good = read_tracks(_write(tmp_path, f"\n{HEADER}\n{ROW}\n\n{ROW2}\n\n"))
    assert good.frame_id.tolist() == [1, 2]
    with pytest.raises(InteractionDataError) as caught:
        read_tracks(_write(tmp_path, f"\n{HEADER}\n{ROW}\n\n{ROW}\n"))
    assert caught.value.line == 5 and "first given on line 3" in str(caught.value)


def test_chunked_parse_keeps_rows_and_lines(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(tracks, "_CHUNK_ROWS", 2)
    rows = [f"1,{f},{f}00,car,{f}.5,2,3,0,0.5,4,1.8" for f in range(1, 8)]
    table = read_tracks(_write(tmp_path, "\n".join([HEADER, *rows[:3], "", *rows[3:]]) + "\n"))
    assert table.frame_id.tolist() == list(range(1, 8)) and table.x[-1] == 7.5
    rows[5] = "1,6,600,car,1,2,3,0,0.5,4"
    with pytest.raises(InteractionDataError) as caught:
        read_tracks(_write(tmp_path, "\n".join([HEADER, *rows[:3], "", *rows[3:]]) + "\n"))
    assert caught.value.line == 8 and "got 10" in str(caught.value)


def test_missing_file_and_non_utf8(tmp_path: Path) -> None:
    with pytest.raises(InteractionDataError, match="cannot read"):
        read_tracks(tmp_path / "absent.csv")
    path = tmp_path / "latin.csv"
    path.write_bytes(HEADER.encode() + b"\n1,1,100,car,1,2,3,0,0.5,4,1.8\xff\n")
    with pytest.raises(InteractionDataError, match="UTF-8"):
        read_tracks(path)


def test_pedestrian_rows_in_a_vehicle_file_ignore_empty_shape(tmp_path: Path) -> None:
    text = f"{HEADER}\nP7,5,500,pedestrian/bicycle,1,2,0,-1.5,,,\n{GOOD_ROWS[0]}\n"
    table = read_tracks(_write(tmp_path, text))
    assert table.track_ids() == ("P7", "1")
    assert table.psi_rad.tolist() == [-math.pi / 2, 0.5]
    assert table.length.tolist() == [1.0, 4.0]


_VALID = f"{HEADER}\n" + "\n".join([*GOOD_ROWS, "P2,1,100,pedestrian/bicycle,0,0,1,1,,,"]) + "\n"


@st.composite
def _mangled(draw: st.DrawFn) -> str:
    """Valid track-file text with characters deleted, replaced or inserted."""
    text = list(_VALID)
    alphabet = st.sampled_from(list(',.\n\r"-eEnaif0123456789 P\x00x'))
    for _ in range(draw(st.integers(1, 6))):
        where = draw(st.integers(0, len(text)))
        action = draw(st.sampled_from(["delete", "replace", "insert"]))
        if action == "insert" or where == len(text):
            text.insert(where, draw(alphabet))
        elif action == "delete":
            del text[where]
        else:
            text[where] = draw(alphabet)
    return "".join(text)


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(text=_mangled())
def test_mangled_csv_raises_only_interaction_data_error(tmp_path: Path, text: str) -> None:
    path = _write(tmp_path, text, "mangled.csv")
    try:
        table = read_tracks(path)
    except InteractionDataError as error:
        assert str(path) in str(error)
    else:
        assert np.all(np.isfinite(table.x)) and np.all(np.isfinite(table.psi_rad))
        assert np.all(table.length > 0.0)
