"""Issue 12's probes of the readers and environments, each a named regression test: bad input
raises ``InteractionDataError`` (or a ``ValueError`` / ``RuntimeError`` naming the problem),
never another exception."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from envs import InteractionDataError, intersection_v0
from envs.datasets import InteractionDataset
from envs.maps import load_lane_graph
from envs.recordings import load_log
from envs.tracks import VALUE_RANGES, read_tracks

FIXTURES = Path(__file__).parent / "fixtures" / "interaction"
MAP = FIXTURES / "maps" / "SYN_Straight.osm"
HEADER = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width\n"


def _tracks(tmp_path: Path, rows: str) -> Path:
    path = tmp_path / "vehicle_tracks_000.csv"
    path.write_text(HEADER + rows)
    return path


@pytest.mark.parametrize(
    ("field", "row"),
    [
        ("x", "1,1,100,car,1e308,2,0,0,0,4,2"),
        ("x", "1,1,100,car,1e39,2,0,0,0,4,2"),
        ("y", "1,1,100,car,1,-2e5,0,0,0,4,2"),
        ("vx", "1,1,100,car,1,2,500,0,0,4,2"),
        ("psi_rad", "1,1,100,car,1,2,0,0,1e30,4,2"),
        ("length", "1,1,100,car,1,2,0,0,0,1e308,2"),
        ("width", "1,1,100,car,1,2,0,0,0,4,11"),
        ("frame_id", "1,100000000,100,car,1,2,0,0,0,4,2"),
    ],
)
def test_probe1_values_outside_the_physical_range(tmp_path: Path, field: str, row: str) -> None:
    path = _tracks(tmp_path, row + "\n")
    with pytest.raises(
        InteractionDataError, match=f"line 2, field '{field}': expected a value in"
    ) as info:
        read_tracks(path)
    assert str(path) in str(info.value)


def test_ranges_hold_in_float32() -> None:
    for low, high in VALUE_RANGES.values():
        assert np.isfinite(np.float32(low)) and np.isfinite(np.float32(high))
        assert np.isfinite(np.float32(high) * np.float32(high))  # squared distances too


def test_probe3_header_only_recording_counts_zero(tmp_path: Path) -> None:
    (tmp_path / "maps").mkdir()
    shutil.copy(MAP, tmp_path / "maps" / "S.osm")
    folder = tmp_path / "recorded_trackfiles" / "S"
    folder.mkdir(parents=True)
    (folder / "vehicle_tracks_000.csv").write_text(HEADER)
    assert len(InteractionDataset(tmp_path, "train")) == 0


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('<osm><node id="1" x="1e12" y="0"/></osm>', "node 1, field 'x': expected metres within"),
        ("<osm>" + "<a>" * 100_000 + "</a>" * 100_000 + "</osm>", "nested at most 3 deep"),
        (
            '<osm><node id="1" x="0" y="0"/><node id="2" x="0" y="5"/>'
            '<way id="3"><nd ref="1"/><nd ref="2"/></way></osm>',
            "the map has no lanelet",
        ),
    ],
)
def test_probe3_bad_maps(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "m.osm_xy"
    path.write_text(text)
    with pytest.raises(InteractionDataError, match=message):
        load_lane_graph(path)


def test_probe3_osm_outside_the_projection(tmp_path: Path) -> None:
    path = tmp_path / "m.osm"
    path.write_text('<osm><node id="7" lat="80" lon="170"/></osm>')
    with pytest.raises(InteractionDataError, match="node 7, field 'lat'"):
        load_lane_graph(path)


def _log_root(tmp_path: Path, rows: str) -> Path:
    (tmp_path / "maps").mkdir()
    shutil.copy(MAP, tmp_path / "maps")
    folder = tmp_path / "recorded_trackfiles" / "SYN_Straight"
    folder.mkdir(parents=True)
    (folder / "vehicle_tracks_000.csv").write_text(HEADER + rows)
    return tmp_path


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        ("a,1,100,car,10,1,1,0,0,4,2\n", "field 'track_id': expected an integer track id"),
        ("P1,1,100,car,10,1,1,0,0,4,2\n", "expected integer track ids for vehicles"),
        ("P1,1,100,pedestrian/bicycle,10,1,1,0,,,\n", "expected at least one vehicle"),
        ("1,1,100,car,10,1,1,0,0,4,2\n2,100000000,100,car,10,1,1,0,0,4,2\n", "field 'frame_id'"),
        (
            "1,1,100,car,10,1,1,0,0,4,2\n2,200001,100,car,10,1,1,0,0,4,2\n",
            "expected at most 100000",
        ),
    ],
)
def test_probe3_interaction_v0_bad_recordings(tmp_path: Path, rows: str, message: str) -> None:
    root = _log_root(tmp_path, rows)
    with pytest.raises(InteractionDataError, match=message):
        load_log(str(root), "SYN_Straight", 0)


def test_probe6_non_integer_track_id_named_with_line(tmp_path: Path) -> None:
    path = _tracks(tmp_path, "1,1,100,car,1,2,0,0,0,4,2\n1.5,1,100,car,1,2,0,0,0,4,2\n")
    with pytest.raises(InteractionDataError, match=r"line 3, field 'track_id'.*got '1\.5'"):
        read_tracks(path)


def test_probe6_unterminated_quote_reported_where_it_opens(tmp_path: Path) -> None:
    rows = [f"{i},{i},100,car,1,2,0,0,0,4,2" for i in range(1, 3000)]
    rows[4] = rows[4].replace(",car,", ',"car,')  # line 6 of the file
    path = _tracks(tmp_path, "\n".join(rows) + "\n")
    with pytest.raises(InteractionDataError, match=r"line 6: malformed CSV: a quoted field"):
        read_tracks(path)


def test_probe6_messages_show_the_text_not_numpy_reprs(tmp_path: Path) -> None:
    path = _tracks(tmp_path, "1,1,100,car,1,2,0,0,0,-4.0,2\n")
    with pytest.raises(InteractionDataError) as info:
        read_tracks(path)
    assert "got '-4.0'" in str(info.value) and "np.float64" not in str(info.value)


def test_probe6_render_before_reset() -> None:
    env = intersection_v0.parallel_env(render_mode="rgb_array")
    with pytest.raises(RuntimeError, match="render\\(\\) before reset\\(\\)"):
        env.render()


@pytest.mark.parametrize("action", ["ab", {"a": 1}, 1 + 2j, [1 + 2j, 0], None])
def test_probe6_non_numeric_actions_named_per_agent(action: object) -> None:
    env = intersection_v0.parallel_env(num_agents=2)
    env.reset(seed=0)
    actions = {agent: np.zeros(2) for agent in env.agents}
    actions[env.agents[1]] = action
    with pytest.raises(ValueError, match=f"action of '{env.agents[1]}'"):
        env.step(actions)
