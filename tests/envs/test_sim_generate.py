"""envs.generate: recorded episodes read back through the dataset reader."""

from __future__ import annotations

import numpy as np

from envs.datasets import InteractionDataset
from envs.generate import generate, record_episode


def test_generated_root_reads_back_with_the_recorded_positions(tmp_path) -> None:
    counts = generate(
        "intersection", 2, tmp_path, seed=3, frames=60, warmup=20, stride=10, progress=False
    )
    assert (tmp_path / "maps" / "intersection.osm").is_file()
    # 60 frames -> windows starting at 1, 11, 21 (40 frames each) per episode
    assert counts == {"train": 3, "val": 3}
    train = list(InteractionDataset(tmp_path, "train"))
    val = list(InteractionDataset(tmp_path, "val"))
    assert len(train) == 3 and len(val) == 3
    # episode 0 (seed 3 * 100_003) went to train: compare with a fresh recording
    table = record_episode("intersection", 3 * 100_003, frames=60, warmup=20)
    for scene in train:
        a = scene.agents
        assert scene.num_frames == 40 and a.predict.any()
        for n, tid in enumerate(a.track_ids):
            for t in np.flatnonzero(a.valid[n]):
                row = np.flatnonzero(
                    (table.track_id == tid) & (table.frame_id == scene.frame_ids[t])
                )
                assert len(row) == 1
                np.testing.assert_allclose(
                    a.position[n, t], [table.x[row[0]], table.y[row[0]]], atol=1e-9
                )
                np.testing.assert_allclose(
                    a.velocity[n, t], [table.vx[row[0]], table.vy[row[0]]], atol=1e-9
                )
    # the map read back from the .osm is the procedural one
    assert len(train[0].lane_graph.lanelets) == 32


def test_recordings_have_behavioural_diversity() -> None:
    table = record_episode("intersection", 0, frames=300, warmup=50)
    speed = np.hypot(table.vx, table.vy)
    turned = []
    for tid in np.unique(table.track_id):
        h = np.unwrap(table.psi_rad[table.track_id == tid])
        turned.append(abs(h[-1] - h[0]) > np.pi / 4)
    assert 0.1 < np.mean(turned) < 0.9  # some vehicles turn, some go straight
    assert np.mean(speed < 0.5) > 0.01  # some stop to give way
    assert np.percentile(speed, 90) > 7.0  # and others drive at speed
