"""Submission writer/reader, scene plots, augmentation determinism and the quickstart's data."""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from envs.cases import read_cases
from envs.datasets import InteractionDataset
from envs.maps import load_lane_graph
from prediction.synthetic import random_batch
from tests.training.conftest import evaluate_checkpoint
from training import joint, quickstart_data
from training.config import TrainConfig
from training.plots import scene_figure
from training.submission import (
    cases_from_batch,
    read_submission,
    submission_header,
    travel_heading,
    write_submission,
)


def test_travel_heading_hand_computed() -> None:
    path = np.array([[1.0, 0.0], [1.0, 0.01], [1.0, 1.0], [0.0, 1.0]])
    heading = travel_heading(np.zeros(2), np.array(0.3), path)
    assert heading == pytest.approx([0.0, 0.0, math.pi / 2, math.pi])
    still = travel_heading(np.zeros(2), np.array(0.3), np.zeros((2, 2)))
    assert still == pytest.approx([0.3, 0.3])


def _history_batch():
    batch = random_batch(
        np.random.default_rng(0),
        batch_size=2,
        num_agents=(3, 5),
        num_frames=10,
        partial_fraction=0.0,
        pedestrian_fraction=0.0,
    )
    batch["agent", "predict"][1, 0] = False
    return batch


def test_cases_from_batch_orders_modes_and_adds_origin() -> None:
    batch = _history_batch()
    b, n = batch["agent", "mask"].shape
    trajectory = torch.zeros(b, 3, n, 30, 2)
    for k in range(3):
        trajectory[:, k, :, :, 0] = float(k)  # mode k sits at x = k (scene frame)
    logits = torch.tensor([[0.0, 2.0, 1.0], [5.0, -1.0, 0.0]])
    cases = cases_from_batch(batch, trajectory, logits)
    assert [c.case_id for c in cases] == [0, 1]
    origin = batch["origin"].numpy()
    assert cases[0].position[:, 0, 0, 0] - origin[0, 0] == pytest.approx([1.0, 2.0, 0.0])
    assert cases[1].position[:, 0, 0, 0] - origin[1, 0] == pytest.approx([0.0, 2.0, 1.0])
    keep = (batch["agent", "predict"][1] & batch["agent", "mask"][1]).numpy()
    assert cases[1].track_ids == tuple(str(int(t)) for t in batch["agent", "track_id"][1][keep])
    assert cases[0].first_frame == 11 and cases[0].heading.shape == (3, len(cases[0].track_ids), 30)


def test_submission_round_trip_and_atomic(tmp_path: Path, monkeypatch) -> None:
    batch = _history_batch()
    b, n = batch["agent", "mask"].shape
    trajectory = torch.randn(b, 6, n, 30, 2).cumsum(-2)
    cases = cases_from_batch(batch, trajectory, torch.randn(b, 6))
    path = tmp_path / "submission.zip"
    assert write_submission(path, cases) == ["synthetic_sub.csv"]
    with zipfile.ZipFile(path) as archive:
        header = archive.read("synthetic_sub.csv").decode().splitlines()[0]
    assert header == ",".join(submission_header(6))
    assert header.startswith(
        "case_id,track_id,frame_id,timestamp_ms,agent_type,"
        "track_to_predict,interesting_agent,x1,y1,psi_rad1,x2"
    )
    back = read_submission(path)["synthetic"]
    for case in cases:
        got = back[case.case_id]
        assert tuple(got["track_ids"]) == case.track_ids
        assert got["frame_id"].tolist() == list(range(11, 41))
        assert np.array_equal(got["position"], case.position)
        assert np.array_equal(got["heading"], case.heading)

    before = path.read_bytes()
    monkeypatch.setattr(
        "training.submission._scenario_csv",
        lambda cases: (_ for _ in ()).throw(OSError("disk full")),
    )
    with pytest.raises(OSError, match="disk full"):
        write_submission(path, cases)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == [path.name]


def test_official_example_header(interaction_root: Path) -> None:
    example = interaction_root / "submission_example" / "DR_CHN_Merging_ZS0_sub.csv"
    assert example.read_text().splitlines()[0] == ",".join(submission_header(6))


def test_test_split_submission_reads_back(trained_run, tiny_root: Path, tmp_path: Path) -> None:
    config, run = trained_run
    out = tmp_path / "sub"
    assert evaluate_checkpoint(config, run / "best.pt", "--output", str(out), mode="--test") == 0
    back = read_submission(out / "submission.zip")
    obs = tiny_root / "test_multi-agent" / "quickstart_intersection_obs.csv"
    graph = load_lane_graph(tiny_root / "maps" / "quickstart_intersection.osm")
    scenes = read_cases(obs, graph)
    assert sorted(back) == ["quickstart_intersection"]
    cases = back["quickstart_intersection"]
    assert sorted(cases) == sorted(s.case_id for s in scenes)
    for scene in scenes:
        got = cases[scene.case_id]
        predicted = [
            t for t, p in zip(scene.agents.track_ids, scene.agents.predict, strict=True) if p
        ]
        assert list(got["track_ids"]) == predicted
        assert got["frame_id"].tolist() == list(range(11, 41))
        assert got["position"].shape == (6, len(predicted), 30, 2)
        # Forecasts start near the last observed positions (map metres, not the scene frame).
        last = scene.agents.position[[scene.agents.track_ids.index(t) for t in predicted], 9]
        assert np.linalg.norm(got["position"][:, :, 0] - last, axis=-1).max() < 30.0


def test_scene_figure_shades_modes_by_probability() -> None:
    batch = random_batch(
        np.random.default_rng(1),
        batch_size=1,
        num_agents=2,
        partial_fraction=0.0,
        pedestrian_fraction=0.0,
    )
    trajectory = torch.zeros(2, 2, 30, 2)
    figure = scene_figure(batch[0], trajectory, torch.tensor([0.8, 0.2]))
    lines = figure.axes[0].get_lines()
    modes = [line for line in lines if line.get_color() in ("tab:red", "tab:orange")]
    assert sorted(line.get_alpha() for line in modes) == pytest.approx([0.25, 0.25, 1.0, 1.0])
    labels = [t.get_text() for t in figure.axes[0].get_legend().get_texts()]
    assert labels == ["mode 1: p=0.80", "mode 2: p=0.20"]


def test_augmentation_depends_only_on_seed_epoch_index() -> None:
    batch = random_batch(np.random.default_rng(2), batch_size=6, num_agents=3)
    samples = [batch[i] for i in range(6)]
    view = joint.AugmentedDataset(samples, flip_prob=0.5, occlusion=0.2, seed=7)
    first = [view[i] for i in range(6)]
    again = [view[i] for i in reversed(range(6))][::-1]
    assert all(
        torch.equal(a["lane", "mask"], b["lane", "mask"])
        and torch.equal(a["agent", "position"], b["agent", "position"])
        for a, b in zip(first, again, strict=True)
    )
    view.set_epoch(1)
    other = [view[i] for i in range(6)]
    assert any(
        not torch.equal(a["agent", "position"], b["agent", "position"])
        or not torch.equal(a["lane", "mask"], b["lane", "mask"])
        for a, b in zip(first, other, strict=True)
    )


def test_quickstart_data_generated_once(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.setattr(quickstart_data, "simulator_available", lambda: False)
    config = TrainConfig(output=str(tmp_path), quickstart_episodes=1, quickstart_seed=5)
    root = tmp_path / "data"
    record = quickstart_data.ensure_quickstart_data(root, config)
    assert "write_route_cases" in record["generator"]
    train = list(InteractionDataset(root, "train"))
    assert len(train) == 16 and len(InteractionDataset(root, "val")) == 4
    for scene in train:
        a = scene.agents
        assert a.predict.any() and (a.predict == a.valid.all(axis=1)).all()
        moving = a.valid & (np.hypot(a.velocity[..., 0], a.velocity[..., 1]) > 2.0)
        along = np.arctan2(a.velocity[..., 1], a.velocity[..., 0]) - a.heading
        assert (np.abs(np.angle(np.exp(1j * along[moving]))) < 0.5).all()  # noise, wander
    stamp = (root / "train" / "quickstart_intersection_train.csv").stat().st_mtime_ns
    quickstart_data.ensure_quickstart_data(root, config)
    assert "reusing" in capsys.readouterr().out
    assert (root / "train" / "quickstart_intersection_train.csv").stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match="made with"):
        quickstart_data.ensure_quickstart_data(root, TrainConfig(quickstart_episodes=2))
