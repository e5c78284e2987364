"""INTERACTION datasets laid out as the official release, as sequences of Scenes per split.

Two layouts under one root (see ``docs/data.md``):

- **cases**, the multi-agent challenge: ``train/<scenario>_train.csv``,
  ``val/<scenario>_val.csv``, ``test_multi-agent/<scenario>_obs.csv`` (:mod:`envs.cases`);
- **recordings**: ``recorded_trackfiles/<scenario>/vehicle_tracks_NNN.csv`` with, when present,
  ``pedestrian_tracks_NNN.csv`` of the same number. Each recording is split by time (its first
  ``train_fraction`` of frames train, the rest val) and cut into cases by
  :func:`envs.segment.segment_recording`.

Every scenario's map is ``maps/<scenario>.osm`` (else ``maps/<scenario>.osm_xy``). The challenge's
``DR_CHN_Merging_ZS0`` and ``DR_CHN_Merging_ZS2`` have maps of those names; the recordings'
``DR_CHN_Merging_ZS`` has ``DR_CHN_Merging_ZS.osm``. Maps are loaded once per dataset.

**No track in both splits of a recording.** A track with frames on both sides of the cut (it
"straddles") belongs to val: train drops all its rows, val keeps its rows from the cut on. So
every val case holds every agent that was there, and train cases that overlap a straddling
track lack that agent (a few windows just before the cut).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from tqdm import tqdm

from envs.cases import CASE_FILE_NAME, read_cases
from envs.errors import InteractionDataError
from envs.lanegraph import LaneGraph
from envs.scene import FUTURE_FRAMES, HISTORY_FRAMES, Scene
from envs.segment import segment_recording
from envs.tracks import TrackTable, read_tracks

Split = Literal["train", "val", "test"]
Source = Literal["auto", "cases", "recordings"]

CASE_FOLDERS = {"train": "train", "val": "val", "test": "test_multi-agent"}
"""Folder of each split's case files under the root."""

CASE_KINDS = {"train": "train", "val": "val", "test": "obs"}
"""File-name ending of each split's case files (``<scenario>_<kind>.csv``)."""

RECORDINGS_FOLDER = "recorded_trackfiles"
MAPS_FOLDER = "maps"
_TRACK_FILE = re.compile(r"^(?P<kind>vehicle|pedestrian)_tracks_(?P<number>\d+)\.csv$")


@dataclass(frozen=True)
class SceneFile:
    """One unit of a dataset: a case file, or one recording (vehicle and pedestrian files).

    Attributes:
        scenario: the scenario name.
        files: the case file, or the recording's track files.
        map_path: the scenario's map file.
    """

    scenario: str
    files: tuple[Path, ...]
    map_path: Path


MAX_LINK_FILE_BYTES = 4096
"""A ``maps`` *file* at most this long is read as a link (see :func:`maps_folder`)."""


def maps_folder(root: Path) -> Path:
    """The maps folder of ``root``: ``root/maps``, or where a ``maps`` link file points.

    A symbolic link that was copied or checked out without link support (git's
    ``core.symlinks=false``, some archive tools) becomes a small text file holding the link's
    target; such a file is followed like the link (a relative target is relative to ``root``).

    Raises:
        InteractionDataError: a ``maps`` link file whose target is not a folder.
    """
    folder = root / MAPS_FOLDER
    if not folder.is_file() or folder.stat().st_size > MAX_LINK_FILE_BYTES:
        return folder
    try:
        target = folder.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError):
        return folder
    linked = (root / target) if target else folder
    if not target or not linked.is_dir():
        raise InteractionDataError(
            folder,
            f"a file where the maps folder should be; read as a link, its target "
            f"{target!r} is not a folder",
        )
    return linked


def find_map(root: Path, scenario: str, needed_by: Path) -> Path:
    """``<maps>/<scenario>.osm`` (else ``.osm_xy``), ``<maps>`` from :func:`maps_folder`.

    Raises:
        InteractionDataError: naming ``needed_by`` when the scenario has no map.
    """
    folder = maps_folder(root)
    for suffix in (".osm", ".osm_xy"):
        path = folder / f"{scenario}{suffix}"
        if path.is_file():
            return path
    raise InteractionDataError(
        needed_by, f"no map for scenario {scenario!r}: expected {folder / scenario}.osm"
    )


def split_recording(
    table: TrackTable, split: Literal["train", "val"], train_fraction: float
) -> tuple[TrackTable, tuple[int, int]]:
    """One split of a recording, by time, with no track in both splits.

    Frames ``first..last`` are cut at ``cut = first + floor(train_fraction * (last - first + 1))``:
    train is frames ``first..cut-1`` and val ``cut..last``. Tracks with rows on both sides belong
    to val (their rows before the cut are dropped).

    Returns:
        The split's rows and its inclusive ``(first, last)`` frame range.
    With ``train_fraction = 1`` train is the whole recording (a root used for training only)
    and val is empty.

    Raises:
        ValueError: ``train_fraction`` not in (0, 1].
    """
    if not 0.0 < train_fraction <= 1.0:
        raise ValueError(f"train_fraction must be in (0, 1], got {train_fraction}")
    first, last = int(table.frame_id.min()), int(table.frame_id.max())
    cut = first + int(np.floor(train_fraction * (last - first + 1)))
    after = table.frame_id >= cut
    if split == "val":
        return table.take(after), (cut, last)
    late_tracks = np.unique(table.track_id[after])
    keep = ~after & ~np.isin(table.track_id, late_tracks)
    return table.take(keep), (first, cut - 1)


def _read_recording(files: Sequence[Path]) -> TrackTable:
    """One recording's track files (vehicles, pedestrians) as one table.

    Raises:
        InteractionDataError: a track id in two of the files.
    """
    tables = [read_tracks(path) for path in files]
    for i, table in enumerate(tables[1:], start=1):
        shared = np.intersect1d(table.track_id, np.concatenate([t.track_id for t in tables[:i]]))
        if shared.size:
            problem = f"track_id {shared[0]} is also in another track file of this recording"
            raise InteractionDataError(files[i], problem, field="track_id")
    return TrackTable.concat(tables)


class InteractionDataset:
    """The scenes of one split of an INTERACTION root.

    Args:
        root: the dataset root (``maps/`` plus case folders or ``recorded_trackfiles/``).
        split: ``"train"``, ``"val"`` or ``"test"`` (test needs case files).
        source: ``"cases"``, ``"recordings"``, or ``"auto"``: cases when the split's case folder
            holds case files, else recordings.
        stride: frames between two cases cut from a recording.
        train_fraction: share of each recording's frames given to train, in (0, 1]; 1 gives
            train every frame (a root that only trains) and is refused for val.
        history, future: frames per case cut from a recording.
        min_predicted: cases cut from recordings need at least this many vehicles to predict.
        scenarios: only these scenarios (all when None).
        map_loader: path -> LaneGraph; :func:`envs.maps.load_lane_graph` by default.
    Raises:
        InteractionDataError: a case file or recording whose scenario has no map, or a
            recording folder without track files.
        ValueError: an unknown split or source, no data for the split, or a test split asked
            of recordings.
    """

    def __init__(
        self,
        root: str | Path,
        split: Split,
        *,
        source: Source = "auto",
        stride: int = 10,
        train_fraction: float = 0.8,
        history: int = HISTORY_FRAMES,
        future: int = FUTURE_FRAMES,
        min_predicted: int = 1,
        scenarios: Sequence[str] | None = None,
        map_loader: Callable[[Path], LaneGraph] | None = None,
    ) -> None:
        if split not in CASE_FOLDERS:
            raise ValueError(f"split must be 'train', 'val' or 'test', got {split!r}")
        if source not in ("auto", "cases", "recordings"):
            raise ValueError(f"source must be 'auto', 'cases' or 'recordings', got {source!r}")
        if not 0.0 < train_fraction <= 1.0:
            raise ValueError(f"train_fraction must be in (0, 1], got {train_fraction}")
        if stride < 1 or history < 1 or future < 0:
            raise ValueError(
                f"need stride >= 1, history >= 1, future >= 0; got {stride}, {history}, {future}"
            )
        self.root = Path(root)
        self.split = split
        self.stride = stride
        self.train_fraction = train_fraction
        self.history = history
        self.future = future
        self.min_predicted = min_predicted
        self._map_loader = map_loader
        self._lane_graphs: dict[Path, LaneGraph] = {}
        self._counts: dict[SceneFile, int] = {}
        case_files = self._case_files()
        if source == "auto":
            source = "cases" if case_files else "recordings"
        self.source: Literal["cases", "recordings"] = source
        if source == "cases":
            units = [self._case_unit(path) for path in case_files]
        else:
            if split == "test":
                raise ValueError(
                    f"{self.root}: the test split needs case files in "
                    f"{CASE_FOLDERS['test']}/; recordings give train and val only"
                )
            if split == "val" and train_fraction == 1.0:
                raise ValueError(
                    f"{self.root}: train_fraction = 1 leaves no recording frames for val"
                )
            units = self._recording_units()
        if scenarios is not None:
            units = [unit for unit in units if unit.scenario in set(scenarios)]
        if not units:
            raise ValueError(f"{self.root}: no {source} data for split {split!r}")
        self.units: tuple[SceneFile, ...] = tuple(units)

    def _case_files(self) -> list[Path]:
        folder = self.root / CASE_FOLDERS[self.split]
        if not folder.is_dir():
            return []
        return sorted(
            path
            for path in folder.iterdir()
            if (match := CASE_FILE_NAME.match(path.name))
            and match["kind"] == CASE_KINDS[self.split]
        )

    def _case_unit(self, path: Path) -> SceneFile:
        scenario = CASE_FILE_NAME.match(path.name)["scenario"]
        return SceneFile(scenario, (path,), find_map(self.root, scenario, path))

    def _recording_units(self) -> list[SceneFile]:
        folder = self.root / RECORDINGS_FOLDER
        if not folder.is_dir():
            return []
        units = []
        for scene_dir in sorted(
            p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")
        ):
            recordings: dict[str, list[Path]] = {}
            matches = [(m, p) for p in scene_dir.iterdir() if (m := _TRACK_FILE.match(p.name))]
            for match, path in sorted(
                matches, key=lambda mp: (mp[0]["kind"] != "vehicle", mp[1].name)
            ):
                recordings.setdefault(match["number"], []).append(path)
            if not recordings:
                raise InteractionDataError(
                    scene_dir, "expected vehicle_tracks_NNN.csv files in this folder"
                )
            map_path = find_map(self.root, scene_dir.name, scene_dir)
            units.extend(
                SceneFile(scene_dir.name, tuple(files), map_path)
                for _, files in sorted(recordings.items())
            )
        return units

    def scenarios(self) -> list[str]:
        """The scenario names of the split, sorted."""
        return sorted({unit.scenario for unit in self.units})

    def source_files(self) -> list[Path]:
        """Every file the scenes are read from: case or track files, then the maps they use."""
        data = [path for unit in self.units for path in unit.files]
        maps = sorted({unit.map_path for unit in self.units})
        return [*data, *maps]

    def lane_graph(self, map_path: Path) -> LaneGraph:
        """The map at ``map_path``, loaded once per dataset."""
        if map_path not in self._lane_graphs:
            loader = self._map_loader
            if loader is None:
                from envs.maps import load_lane_graph as loader
            self._lane_graphs[map_path] = loader(map_path)
        return self._lane_graphs[map_path]

    def scenes_of(self, unit: SceneFile) -> list[Scene]:
        """The scenes of one case file or recording of this split."""
        lane_graph = self.lane_graph(unit.map_path)
        if self.source == "cases":
            scenes = read_cases(unit.files[0], lane_graph, scenario=unit.scenario)
        else:
            table = _read_recording(unit.files)
            if len(table) == 0:
                self._counts[unit] = 0
                return []
            rows, frame_range = split_recording(table, self.split, self.train_fraction)
            scenes = segment_recording(
                rows,
                lane_graph,
                unit.scenario,
                self.history,
                self.future,
                self.stride,
                self.min_predicted,
                frame_range=frame_range,
            )
        self._counts[unit] = len(scenes)
        return scenes

    def __iter__(self) -> Iterator[Scene]:
        for unit in self.units:
            yield from self.scenes_of(unit)

    def counts(self) -> dict[SceneFile, int]:
        """Scenes per case file or recording; reads every file once (then cached)."""
        pending = [unit for unit in self.units if unit not in self._counts]
        for unit in tqdm(pending, desc=f"counting {self.split} scenes", unit="file", disable=None):
            self.scenes_of(unit)
        return {unit: self._counts[unit] for unit in self.units}

    def __len__(self) -> int:
        """The number of scenes (see :meth:`counts`)."""
        return sum(self.counts().values())
