"""The readers on the real INTERACTION files of ``$HPNET_INTERACTION_ROOT`` (skipped when unset).

Run with ``HPNET_INTERACTION_ROOT=/work/shared/data/interaction pytest tests/envs``.
Expected values come from an independent parse of the same files with the ``csv`` module.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from envs.datasets import InteractionDataset
from envs.maps import load_lane_graph
from envs.scene import AgentType
from envs.segment import segment_recording
from envs.tracks import TrackTable, read_tracks

pytestmark = pytest.mark.real_data


def _recordings(root: Path) -> list[Path]:
    folders = sorted(p for p in (root / "recorded_trackfiles").iterdir() if p.is_dir())
    if not folders:
        pytest.skip(f"{root}/recorded_trackfiles holds no recordings")
    return folders


def _raw_rows(path: Path) -> dict[tuple[str, int], dict[str, str]]:
    with path.open(newline="") as file:
        return {(row["track_id"], int(row["frame_id"])): row for row in csv.DictReader(file)}


def test_every_recording_reads(interaction_root: Path) -> None:
    for folder in _recordings(interaction_root):
        files = sorted(folder.glob("*_tracks_*.csv"))
        assert files, folder
        for path in files:
            table = read_tracks(path)
            raw = _raw_rows(path)
            assert len(table) == len(raw), path
            assert set(table.track_ids()) == {track for track, _ in raw}, path
            pedestrians = path.name.startswith("pedestrian")
            assert np.all(
                table.agent_type == (AgentType.PEDESTRIAN_BICYCLE if pedestrians else AgentType.CAR)
            )
            assert np.all(np.isfinite(table.psi_rad)) and np.all(np.abs(table.psi_rad) <= math.pi)


def test_vehicles_drive_inside_their_maps(interaction_root: Path) -> None:
    for folder in _recordings(interaction_root):
        table = read_tracks(folder / "vehicle_tracks_000.csv")
        graph = load_lane_graph(interaction_root / "maps" / f"{folder.name}.osm")
        inside = graph.contains(np.stack([table.x, table.y], axis=-1))
        assert inside.mean() >= 0.8, (
            f"{folder.name}: only {inside.mean():.1%} of positions on the map"
        )


def test_cases_cut_from_ep0_agree_with_the_raw_rows(interaction_root: Path) -> None:
    folder = interaction_root / "recorded_trackfiles" / "DR_USA_Intersection_EP0"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    files = [folder / "vehicle_tracks_000.csv", folder / "pedestrian_tracks_000.csv"]
    files = [path for path in files if path.is_file()]
    raw: dict[tuple[str, int], dict[str, str]] = {}
    for path in files:
        raw.update(_raw_rows(path))
    frames_of: dict[str, set[int]] = {}
    for track, frame in raw:
        frames_of.setdefault(track, set()).add(frame)
    table = TrackTable.concat([read_tracks(path) for path in files])
    graph = load_lane_graph(interaction_root / "maps" / "DR_USA_Intersection_EP0.osm")
    scenes = segment_recording(table, graph, "DR_USA_Intersection_EP0")
    first, last = min(f for _, f in raw), max(f for _, f in raw)
    assert len(scenes) >= 0.8 * ((last - first + 1 - 40) // 10 + 1)  # few windows lack a vehicle
    checked = 0
    for scene in scenes:
        frames = [int(f) for f in scene.frame_ids]
        history = set(frames[:10])
        expected_agents = {t for t, fs in frames_of.items() if fs & history}
        agents = scene.agents
        assert set(agents.track_ids) == expected_agents
        for n, track in enumerate(agents.track_ids):
            for t, frame in enumerate(frames):
                row = raw.get((track, frame))
                assert agents.valid[n, t] == (row is not None)
                if row is None:
                    continue
                values = [float(row[k]) for k in ("x", "y", "vx", "vy")]
                assert [*agents.position[n, t], *agents.velocity[n, t]] == values
                if row["agent_type"] == "car":
                    # psi_rad is written rounded, e.g. -3.142 < -pi: wrapped into (-pi, pi]
                    turn = agents.heading[n, t] - float(row["psi_rad"])
                    assert abs(math.remainder(turn, 2 * math.pi)) < 1e-12
                    assert (agents.length[n], agents.width[n]) == (
                        float(row["length"]),
                        float(row["width"]),
                    )
                checked += 1
            full = all((track, f) in raw for f in frames)
            assert agents.predict[n] == (full and raw[(track, frames[0])]["agent_type"] == "car")
    assert checked > 10_000


def test_recording_splits_share_no_track(interaction_root: Path) -> None:
    scenario = "DR_USA_Intersection_EP0"
    kwargs = {"source": "recordings", "scenarios": [scenario]}
    train = list(InteractionDataset(interaction_root, "train", **kwargs))
    val = list(InteractionDataset(interaction_root, "val", **kwargs))
    assert len(train) > 100 and len(val) > 20
    train_tracks = {t for s in train for t in s.agents.track_ids}
    val_tracks = {t for s in val for t in s.agents.track_ids}
    assert train_tracks and val_tracks and not train_tracks & val_tracks
    assert max(int(s.frame_ids[-1]) for s in train) < min(int(s.frame_ids[0]) for s in val)
