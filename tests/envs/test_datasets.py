"""InteractionDataset over the synthetic root: case splits, the recordings' time split, maps."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from envs.cases import read_cases
from envs.datasets import InteractionDataset, find_map, split_recording
from envs.errors import InteractionDataError
from envs.lanegraph import LaneGraph
from envs.tracks import TrackTable, read_tracks

ROOT = Path(__file__).parent / "fixtures" / "interaction"
RECORDING = ROOT / "recorded_trackfiles" / "SYN_Straight"


class CountingLoader:
    """A map loader that returns an empty LaneGraph and counts its calls."""

    def __init__(self) -> None:
        self.calls: list[Path] = []

    def __call__(self, path: Path) -> LaneGraph:
        self.calls.append(path)
        return LaneGraph(path.stem, {})


def _tracks(scenes: list) -> set[str]:
    return {
        t
        for s in scenes
        for t, v in zip(s.agents.track_ids, s.agents.valid.any(1), strict=True)
        if v
    }


@pytest.mark.parametrize(
    ("split", "folder", "count"),
    [
        ("train", "train/SYN_Straight_train.csv", 2),
        ("val", "val/SYN_Straight_val.csv", 1),
        ("test", "test_multi-agent/SYN_Straight_obs.csv", 1),
    ],
)
def test_case_splits(split: str, folder: str, count: int) -> None:
    loader = CountingLoader()
    data = InteractionDataset(ROOT, split, map_loader=loader)
    assert data.source == "cases" and data.scenarios() == ["SYN_Straight"]
    assert data.source_files() == [ROOT / folder, ROOT / "maps" / "SYN_Straight.osm"]
    scenes = list(data)
    assert len(data) == count == len(scenes)
    expected = read_cases(ROOT / folder, scenes[0].lane_graph)
    assert [s.case_id for s in scenes] == [s.case_id for s in expected]
    for a, b in zip(scenes, expected, strict=True):
        np.testing.assert_array_equal(a.agents.position, b.agents.position)
    assert loader.calls == [ROOT / "maps" / "SYN_Straight.osm"]  # loaded once, cached


def test_split_recording_gives_straddling_tracks_to_val() -> None:
    table = TrackTable.concat(
        [
            read_tracks(RECORDING / "vehicle_tracks_000.csv"),
            read_tracks(RECORDING / "pedestrian_tracks_000.csv"),
        ]
    )
    train, train_range = split_recording(table, "train", 0.8)
    val, val_range = split_recording(table, "val", 0.8)
    # frames 1..100, cut at 1 + floor(0.8 * 100) = 81. Cars 1, 3, 4 and P2 have frames >= 81.
    assert (train_range, val_range) == ((1, 80), (81, 100))
    assert set(train.track_ids()) == {"2", "P1"} and set(val.track_ids()) == {"1", "3", "4", "P2"}
    assert train.frame_id.max() <= 80 and val.frame_id.min() >= 81
    assert len(val) == 20 + 20 + 10 + 10  # cars 1 and 3 81..100, car 4 81..90, P2 81..90
    with pytest.raises(ValueError, match="train_fraction"):
        split_recording(table, "train", 1.5)
    with pytest.raises(ValueError, match="train_fraction"):
        split_recording(table, "train", 0.0)
    whole, whole_range = split_recording(table, "train", 1.0)  # a root that only trains
    assert whole_range == (1, 100) and len(whole) == len(table)
    assert len(split_recording(table, "val", 1.0)[0]) == 0


def test_recordings_split_has_no_track_in_both() -> None:
    kwargs = {"source": "recordings", "history": 5, "future": 5, "map_loader": CountingLoader()}
    train = list(InteractionDataset(ROOT, "train", **kwargs))
    val = list(InteractionDataset(ROOT, "val", **kwargs))
    assert _tracks(train) == {"2", "P1"} and _tracks(val) == {"1", "3", "4", "P2"}
    assert not _tracks(train) & _tracks(val)
    # 10-frame windows from frame 1 (train, ..80) or 81 (val, ..100) with a car seen on all
    # 10 frames: car 2 (1..60) gives train 1..51; val has 81 and 91.
    assert [int(s.frame_ids[0]) for s in train] == [1, 11, 21, 31, 41, 51]
    assert [int(s.frame_ids[0]) for s in val] == [81, 91]
    assert max(int(s.frame_ids[-1]) for s in train) <= 80 < min(int(s.frame_ids[0]) for s in val)


def test_recordings_default_cases_and_files() -> None:
    data = InteractionDataset(ROOT, "train", source="recordings", map_loader=CountingLoader())
    assert len(data) == 3  # 40-frame windows 1..40, 11..50, 21..60 hold car 2 throughout
    assert data.source_files() == [
        RECORDING / "vehicle_tracks_000.csv",
        RECORDING / "pedestrian_tracks_000.csv",
        ROOT / "maps" / "SYN_Straight.osm",
    ]
    assert (
        len(InteractionDataset(ROOT, "val", source="recordings", map_loader=CountingLoader())) == 0
    )


def test_auto_falls_back_to_recordings(tmp_path: Path) -> None:
    shutil.copytree(ROOT / "maps", tmp_path / "maps")
    shutil.copytree(ROOT / "recorded_trackfiles", tmp_path / "recorded_trackfiles")
    data = InteractionDataset(tmp_path, "val", history=5, future=5, map_loader=CountingLoader())
    assert data.source == "recordings" and len(data) == 2
    with pytest.raises(ValueError, match="test split needs case files"):
        InteractionDataset(tmp_path, "test", map_loader=CountingLoader())


def test_missing_map_names_the_case_file(tmp_path: Path) -> None:
    shutil.copytree(ROOT / "val", tmp_path / "val")
    with pytest.raises(InteractionDataError) as caught:
        InteractionDataset(tmp_path, "val", map_loader=CountingLoader())
    message = str(caught.value)
    assert caught.value.path == tmp_path / "val" / "SYN_Straight_val.csv"
    assert (
        "no map for scenario 'SYN_Straight'" in message
        and str(tmp_path / "maps" / "SYN_Straight.osm") in message
    )


def test_a_track_id_in_both_files_of_a_recording(tmp_path: Path) -> None:
    shutil.copytree(ROOT / "maps", tmp_path / "maps")
    folder = tmp_path / "recorded_trackfiles" / "SYN_Straight"
    shutil.copytree(RECORDING, folder)
    people = folder / "pedestrian_tracks_000.csv"
    people.write_text(people.read_text().replace("P2,", "2,"))
    data = InteractionDataset(tmp_path, "train", map_loader=CountingLoader())
    with pytest.raises(InteractionDataError) as caught:
        list(data)
    assert caught.value.path == people and "track_id 2 is also in another" in str(caught.value)


def test_find_map_prefers_osm_then_osm_xy(tmp_path: Path) -> None:
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "A.osm_xy").write_text("<osm_xy/>")
    assert find_map(tmp_path, "A", tmp_path) == tmp_path / "maps" / "A.osm_xy"
    (tmp_path / "maps" / "A.osm").write_text("<osm/>")
    assert find_map(tmp_path, "A", tmp_path) == tmp_path / "maps" / "A.osm"


def test_bad_arguments_and_no_data(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="split"):
        InteractionDataset(ROOT, "dev")
    with pytest.raises(ValueError, match="source"):
        InteractionDataset(ROOT, "train", source="files")
    with pytest.raises(ValueError, match="stride >= 1"):
        InteractionDataset(ROOT, "train", stride=0)
    with pytest.raises(ValueError, match="no recordings data"):
        InteractionDataset(tmp_path, "train")
    with pytest.raises(ValueError, match="no cases data"):
        InteractionDataset(
            ROOT, "train", scenarios=["DR_USA_Roundabout_FT"], map_loader=CountingLoader()
        )


def test_default_map_loader_reads_the_fixture_map() -> None:
    data = InteractionDataset(ROOT, "train")
    scenes = list(data)
    graph = scenes[0].lane_graph
    assert scenes[1].lane_graph is graph and graph.name == "SYN_Straight"
    assert len(graph.lanelets) == 4
    positions = np.concatenate(
        [s.agents.position[s.agents.valid & (s.agents.agent_type[:, None] == 0)] for s in scenes]
    )
    assert graph.contains(positions).all()  # the cars drive on the road


def test_a_maps_link_file_is_followed(tmp_path: Path) -> None:
    """A ``maps`` symlink copied as a text file (git without symlink support) still finds the
    maps; a link file to nowhere is an error naming it."""
    shared = tmp_path / "first"
    (shared / "maps").mkdir(parents=True)
    (shared / "maps" / "S.osm").write_text("<osm/>")
    second = tmp_path / "second"
    second.mkdir()
    (second / "maps").write_text("../first/maps")
    assert find_map(second, "S", second) == second / "../first/maps" / "S.osm"
    (second / "maps").write_text("../nowhere\n")
    with pytest.raises(InteractionDataError, match="not a folder") as error:
        find_map(second, "S", second)
    assert str(second / "maps") in str(error.value)
