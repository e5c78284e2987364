"""SceneDataset: samples equal scene_to_sample's, the cache is built once, rebuilt when stale or
corrupted, and readable with weights_only."""

from __future__ import annotations

import json
import logging
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torch.utils.data import DataLoader

from envs import Scene
from prediction.augment import horizontal_flip
from prediction.data import SAMPLE_VERSION, collate_scenes, scene_to_sample
from prediction.dataset import SceneDataset
from prediction.synthetic import random_lane_graph, random_scene


class CountingSource:
    """Scenes drawn from a seed, with one file on disk standing for their source data."""

    def __init__(self, file: Path, seed: int = 0, count: int = 5, frames: int = 40) -> None:
        self.file, self.seed, self.count, self.frames = file, seed, count, frames
        self.iterations = 0

    def source_files(self) -> list[Path]:
        return [self.file]

    def scenes(self) -> list[Scene]:
        rng = np.random.default_rng(self.seed)
        graph = random_lane_graph(rng)
        return [
            random_scene(rng, 2 + i % 4, self.frames, lane_graph=graph, case_id=i)
            for i in range(self.count)
        ]

    def __iter__(self):
        self.iterations += 1
        return iter(self.scenes())


def _equal(a: TensorDict, b: TensorDict) -> bool:
    keys = set(a.keys(True, True))
    return keys == set(b.keys(True, True)) and all(torch.equal(a[k], b[k]) for k in keys)


@pytest.fixture
def source(tmp_path: Path) -> CountingSource:
    file = tmp_path / "tracks.csv"
    file.write_text("1,2,3\n")
    return CountingSource(file)


def test_samples_equal_scene_to_sample(source: CountingSource, tmp_path: Path) -> None:
    dataset = SceneDataset(source, tmp_path / "cache", split_name="train", shard_size=2)
    expected = [scene_to_sample(scene) for scene in source.scenes()]
    assert len(dataset) == 5
    assert len(list((tmp_path / "cache" / "train").glob("shard-*.pt"))) == 3
    for i, sample in enumerate(expected):
        assert _equal(dataset[i], sample)
        assert dataset[i]["scenario"] == "synthetic"
    assert _equal(dataset[-1], expected[-1])
    with pytest.raises(IndexError):
        dataset[5]


def test_short_scenes_without_targets(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    source = CountingSource(tmp_path / "f", count=3, frames=10)
    dataset = SceneDataset(source, tmp_path / "cache", split_name="test")
    assert "target" not in dataset[0]["agent"]
    assert _equal(dataset[2], scene_to_sample(source.scenes()[2]))


def test_cache_is_built_once(source: CountingSource, tmp_path: Path) -> None:
    SceneDataset(source, tmp_path / "cache", split_name="train")
    assert source.iterations == 1
    again = SceneDataset(source, tmp_path / "cache", split_name="train")
    assert source.iterations == 1
    assert again[3]["agent"].batch_size[0] == 5
    other = SceneDataset(source, tmp_path / "cache", split_name="val")  # its own cache
    assert source.iterations == 2 and len(other) == 5


def test_stale_cache_is_rebuilt(
    source: CountingSource, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    first = SceneDataset(source, tmp_path / "cache", split_name="train")[0]
    source.file.write_text("1,2,3,4\n")  # the source file changed: new size and mtime
    source.seed = 1
    with caplog.at_level(logging.WARNING, logger="prediction.dataset"):
        dataset = SceneDataset(source, tmp_path / "cache", split_name="train")
    assert source.iterations == 2
    assert "stale" in caplog.text
    assert _equal(dataset[0], scene_to_sample(source.scenes()[0]))
    assert not _equal(dataset[0], first)
    # old shards are gone
    manifest = json.loads((tmp_path / "cache" / "train" / "manifest.json").read_text())
    on_disk = {p.name for p in (tmp_path / "cache" / "train").glob("shard-*.pt")}
    assert on_disk == {s["file"] for s in manifest["shards"]}
    SceneDataset(source, tmp_path / "cache", split_name="train", lane_radius=30.0)
    assert source.iterations == 3  # preprocessing parameters are in the key


def test_new_sample_version_rebuilds_the_cache(
    source: CountingSource, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A cache written before a change of the sample layout (e.g. version 1, without the lane
    bounds) is stale, not read."""
    SceneDataset(source, tmp_path / "cache", split_name="train")
    monkeypatch.setattr("prediction.dataset.SAMPLE_VERSION", SAMPLE_VERSION + 1)
    dataset = SceneDataset(source, tmp_path / "cache", split_name="train")
    assert source.iterations == 2
    assert {"left_bound", "right_bound"} <= set(dataset[0]["lane"].keys())


@pytest.mark.parametrize("damage", ["garbage", "truncate", "flip_byte", "manifest", "delete"])
def test_corrupted_cache_is_rebuilt(
    damage: str, source: CountingSource, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    SceneDataset(source, tmp_path / "cache", split_name="train", shard_size=2)
    folder = tmp_path / "cache" / "train"
    shard = sorted(folder.glob("shard-*.pt"))[1]
    data = shard.read_bytes()
    if damage == "garbage":
        shard.write_bytes(os.urandom(len(data)))
    elif damage == "truncate":
        shard.write_bytes(data[: len(data) // 2])
    elif damage == "flip_byte":
        shard.write_bytes(data[:-100] + bytes([data[-100] ^ 0xFF]) + data[-99:])
    elif damage == "manifest":
        (folder / "manifest.json").write_text('{"key": ')
    else:
        shard.unlink()
    with caplog.at_level(logging.WARNING, logger="prediction.dataset"):
        dataset = SceneDataset(source, tmp_path / "cache", split_name="train", shard_size=2)
    assert source.iterations == 2
    assert "rebuilding" in caplog.text
    assert ("missing" if damage == "delete" else "corrupted") in caplog.text
    assert _equal(dataset[3], scene_to_sample(source.scenes()[3]))


def test_shards_load_with_weights_only(source: CountingSource, tmp_path: Path) -> None:
    SceneDataset(source, tmp_path / "cache", split_name="train")
    (shard,) = (tmp_path / "cache" / "train").glob("shard-*.pt")
    packed = torch.load(shard, weights_only=True)
    assert packed["num_agents"].tolist() == [2, 3, 4, 5, 2]
    assert packed["agent.position"].shape == (16 * 40, 2)
    assert packed["edge_code"].dtype == torch.int8


def test_iterable_without_files_needs_a_cache_key(source: CountingSource, tmp_path: Path) -> None:
    scenes = source.scenes()
    with pytest.raises(ValueError, match="cache_key"):
        SceneDataset(scenes, tmp_path / "cache", split_name="train")
    dataset = SceneDataset(scenes, tmp_path / "cache", split_name="train", cache_key="seed0")
    assert _equal(dataset[1], scene_to_sample(scenes[1]))
    with pytest.raises(ValueError, match="no scenes"):
        SceneDataset([], tmp_path / "cache", split_name="empty", cache_key="none")


def test_transform_dataloader_and_pickling(source: CountingSource, tmp_path: Path) -> None:
    dataset = SceneDataset(
        source, tmp_path / "cache", split_name="train", transform=horizontal_flip, shard_size=2
    )
    plain = scene_to_sample(source.scenes()[4])
    assert _equal(dataset[4], horizontal_flip(plain))
    batches = list(DataLoader(dataset, batch_size=3, collate_fn=collate_scenes))
    assert [b.batch_size[0] for b in batches] == [3, 2]
    assert batches[1]["agent", "mask"].sum(1).tolist() == [5, 2]
    clone = pickle.loads(pickle.dumps(dataset))
    assert clone._shards == [None] * 3
    assert _equal(clone[4], dataset[4])


@pytest.mark.real_data
def test_real_recording_cache(
    interaction_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from envs.datasets import InteractionDataset

    source = InteractionDataset(interaction_root, "val", scenarios=["DR_USA_Intersection_EP0"])
    dataset = SceneDataset(source, tmp_path, split_name="val")
    scenes = list(source)
    assert len(dataset) == len(scenes) > 0
    for i in (0, len(scenes) - 1):
        assert _equal(dataset[i], scene_to_sample(scenes[i]))
    assert dataset[0]["agent", "target"].shape[1:] == (10, 30, 2)

    def no_reading(self: object) -> None:
        raise AssertionError("the cached dataset read the source")

    monkeypatch.setattr(InteractionDataset, "__iter__", no_reading)
    monkeypatch.setattr(InteractionDataset, "scenes_of", no_reading)
    assert len(SceneDataset(source, tmp_path, split_name="val")) == len(scenes)
