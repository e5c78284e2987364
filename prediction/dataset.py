"""A torch Dataset of scene-batch samples with an on-disk preprocessing cache.

:class:`SceneDataset` runs :func:`prediction.data.scene_to_sample` over every scene of a source
(an :class:`envs.datasets.InteractionDataset`, or any iterable of Scenes) once, and stores the
samples under ``cache_dir/<split_name>/``; later constructions and every epoch read only that
cache, never a CSV or OSM file.

Cache layout (format :data:`CACHE_FORMAT`):

- ``manifest.json``: the cache key, and per shard its file name, sample count,
  size in bytes and BLAKE2b digest. Written last, so a cache without one is incomplete.
- ``shard-<key>-<i>.pt``: up to ``shard_size`` samples as a few concatenated ("ragged") plain
  tensors plus per-sample counts (see :func:`_pack`), loadable with
  ``torch.load(path, weights_only=True)``; opened memory-mapped. Targets are not stored; they are
  sliced from the stored positions on reading (:func:`prediction.data.future_targets`), and lane
  relations are stored as an edge list.

The cache key hashes the source files' paths, sizes and modification times (``source_files()``
of the source), the source's split settings, the caller's ``cache_key``, the preprocessing
parameters and :data:`prediction.data.SAMPLE_VERSION`. A cache with another key (stale) or one
that fails its checks (a missing, truncated, altered or unreadable file) is rebuilt, with a
logged warning saying why. Every file is written to a temporary name and moved into place with
``os.replace``; a lock file serialises builders of the same cache (e.g. DDP ranks on one node).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torch.utils.data import Dataset
from tqdm import tqdm

from envs.scene import Scene
from prediction.data import SAMPLE_VERSION, future_targets, scene_to_sample

log = logging.getLogger(__name__)

CACHE_FORMAT = 1
"""Version of the on-disk layout; part of the cache key."""

_AGENT_FRAME_KEYS = ("position", "velocity", "heading", "valid")
_AGENT_KEYS = ("length", "width", "type", "track_id", "predict", "interest")
_LANE_KEYS = ("position", "heading", "length", "type", "points", "left_bound", "right_bound")
_SOURCE_SETTINGS = (
    "split",
    "source",
    "stride",
    "train_fraction",
    "history",
    "future",
    "min_predicted",
)
"""Attributes of an InteractionDataset that change its scenes without changing its files."""


def _file_stats(paths: Iterable[Path]) -> list[list[object]]:
    out = []
    for path in paths:
        stat = Path(path).stat()
        out.append([str(Path(path).resolve()), stat.st_size, stat.st_mtime_ns])
    return out


def cache_key_of(source: object, cache_key: str | None, params: dict[str, Any]) -> str:
    """The hex cache key of a scene source and preprocessing parameters.

    Args:
        source: an object with ``source_files() -> list[Path]`` (its files' paths, sizes and
            mtimes are hashed, with its :data:`_SOURCE_SETTINGS` attributes), or any other
            iterable of Scenes (then ``cache_key`` must name its content).
        cache_key: the caller's own key, hashed too.
        params: preprocessing parameters.

    Raises:
        ValueError: a source without ``source_files()`` and no ``cache_key``.
    """
    description: dict[str, Any] = {
        "format": CACHE_FORMAT,
        "sample_version": SAMPLE_VERSION,
        "params": params,
        "cache_key": cache_key,
    }
    source_files = getattr(source, "source_files", None)
    if callable(source_files):
        description["files"] = _file_stats(source_files())
        description["settings"] = {
            name: repr(getattr(source, name)) for name in _SOURCE_SETTINGS if hasattr(source, name)
        }
    elif cache_key is None:
        raise ValueError(
            f"SceneDataset: a scene source without source_files() ({type(source).__name__}) "
            "needs a cache_key that changes whenever its scenes do"
        )
    text = json.dumps(description, sort_keys=True, default=str)
    return hashlib.blake2b(text.encode(), digest_size=16).hexdigest()


def _pack(samples: list[TensorDict]) -> dict[str, Any]:
    """Samples (``batch_size=[]``, as made by ``scene_to_sample``) as ragged tensors.

    Per sample ``s``: ``num_agents``, ``num_frames``, ``num_lanes``, ``num_edges``,
    ``has_target``, ``origin``, ``case_id``, ``scenario``. Agent keys concatenated over agents
    (``agent.<key>`` ``[sum N, ...]``), per-frame agent keys over agent-frames
    (``[sum N*T_all, ...]``), lane keys over lanes, and the non-zero lane relations as
    ``edge_index`` ``[sum E, 2]`` (lane-local ``i, j``) and ``edge_code`` ``[sum E]`` int8.
    """
    packed: dict[str, Any] = {
        "num_agents": torch.tensor([s["agent"].batch_size[0] for s in samples]),
        "num_frames": torch.tensor([s["agent", "valid"].shape[-1] for s in samples]),
        "num_lanes": torch.tensor([s["lane"].batch_size[0] for s in samples]),
        "has_target": torch.tensor(["target" in s["agent"] for s in samples]),
        "origin": torch.stack([s["origin"] for s in samples]),
        "case_id": torch.stack([s["case_id"] for s in samples]),
        "scenario": [str(s["scenario"]) for s in samples],
    }
    for key in _AGENT_FRAME_KEYS:
        packed[f"agent.{key}"] = torch.cat([s["agent", key].flatten(0, 1) for s in samples])
    for key in _AGENT_KEYS:
        packed[f"agent.{key}"] = torch.cat([s["agent", key] for s in samples])
    for key in _LANE_KEYS:
        packed[f"lane.{key}"] = torch.cat([s["lane", key] for s in samples])
    edges = [s["lane", "relation"].nonzero() for s in samples]
    packed["num_edges"] = torch.tensor([len(e) for e in edges])
    packed["edge_index"] = torch.cat(edges)
    packed["edge_code"] = torch.cat(
        [s["lane", "relation"][e[:, 0], e[:, 1]] for s, e in zip(samples, edges, strict=True)]
    ).to(torch.int8)
    return packed


class _Shard:
    """Random access to the samples of one packed shard."""

    def __init__(self, packed: dict[str, Any]) -> None:
        self.packed = packed
        n, t = packed["num_agents"], packed["num_frames"]
        zero = torch.zeros(1, dtype=torch.int64)
        self.agent_start = torch.cat([zero, n.cumsum(0)]).tolist()
        self.frame_start = torch.cat([zero, (n * t).cumsum(0)]).tolist()
        self.lane_start = torch.cat([zero, packed["num_lanes"].cumsum(0)]).tolist()
        self.edge_start = torch.cat([zero, packed["num_edges"].cumsum(0)]).tolist()

    def __len__(self) -> int:
        return len(self.packed["scenario"])

    def sample(self, i: int) -> TensorDict:
        p = self.packed
        n, t, m = int(p["num_agents"][i]), int(p["num_frames"][i]), int(p["num_lanes"][i])
        a0, f0, l0, e0 = (
            self.agent_start[i],
            self.frame_start[i],
            self.lane_start[i],
            self.edge_start[i],
        )
        agent = {k: p[f"agent.{k}"][a0 : a0 + n].clone() for k in _AGENT_KEYS}
        for k in _AGENT_FRAME_KEYS:
            flat = p[f"agent.{k}"][f0 : f0 + n * t]
            agent[k] = flat.reshape(n, t, *flat.shape[1:]).clone()
        agent["mask"] = torch.ones(n, dtype=torch.bool)
        if bool(p["has_target"][i]):
            agent["target"], agent["target_valid"] = future_targets(
                agent["position"], agent["valid"]
            )
        lane = {k: p[f"lane.{k}"][l0 : l0 + m].clone() for k in _LANE_KEYS}
        lane["mask"] = torch.ones(m, dtype=torch.bool)
        relation = torch.zeros(m, m, dtype=torch.int64)
        index = p["edge_index"][e0 : self.edge_start[i + 1]]
        relation[index[:, 0], index[:, 1]] = p["edge_code"][e0 : self.edge_start[i + 1]].long()
        lane["relation"] = relation
        sample = TensorDict(
            {
                "origin": p["origin"][i].clone(),
                "case_id": p["case_id"][i].clone(),
                "agent": TensorDict(agent, batch_size=[n]),
                "lane": TensorDict(lane, batch_size=[m]),
            },
            batch_size=[],
        )
        sample["scenario"] = p["scenario"][i]
        return sample


def _atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Write through ``write(temp_path)`` next to ``path``, then ``os.replace`` it into place."""
    fd, temp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(temp))
        os.replace(temp, path)
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise


def _load(path: Path) -> dict[str, Any]:
    """A shard's packed tensors, memory-mapped (pages are read on use)."""
    return torch.load(path, mmap=True, weights_only=True)


def file_digest(path: Path) -> str:
    """The BLAKE2b-128 hex digest of a file's bytes."""
    digest = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@contextmanager
def _locked(folder: Path) -> Iterator[None]:
    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


class _CacheError(Exception):
    """Why a cache cannot be used (it leads to a rebuild)."""


class _NoCache(_CacheError):
    """There is no complete cache yet (it leads to a first build)."""


class SceneDataset(Dataset[TensorDict]):
    """Preprocessed scene-batch samples of one split, cached on disk.

    ``dataset[i]`` is a sample (``batch_size=[]``, keys of :mod:`prediction.batch`) passed
    through ``transform``; batch with :func:`prediction.data.collate_scenes`.

    Args:
        scenes_source: an :class:`envs.datasets.InteractionDataset` (anything with
            ``source_files()`` that iterates Scenes), or any iterable of Scenes with a
            ``cache_key``. Iterated only when the cache is (re)built.
        cache_dir: folder of the caches; this split's lives in ``cache_dir/split_name``.
        split_name: the cache's name, e.g. ``"train"``.
        transform: sample -> sample applied on every read (e.g. :class:`TrainAugment`).
        cache_key: a string naming the source's content; required for sources without
            ``source_files()``, hashed into the key otherwise.
        lane_radius: passed to :func:`scene_to_sample`.
        shard_size: samples per shard file.
        verify: check every shard's digest on opening (reads the whole cache once).

    Raises:
        ValueError: a source without ``source_files()`` and no ``cache_key``; an empty source.
    """

    def __init__(
        self,
        scenes_source: Iterable[Scene],
        cache_dir: str | Path,
        *,
        split_name: str,
        transform: Callable[[TensorDict], TensorDict] | None = None,
        cache_key: str | None = None,
        lane_radius: float | None = 100.0,
        shard_size: int = 1024,
        verify: bool = True,
    ) -> None:
        if shard_size < 1:
            raise ValueError(f"SceneDataset: shard_size must be >= 1, got {shard_size}")
        self.transform = transform
        self.folder = Path(cache_dir) / split_name
        self.split_name = split_name
        self.lane_radius = lane_radius
        self.key = cache_key_of(scenes_source, cache_key, {"lane_radius": lane_radius})
        self.folder.mkdir(parents=True, exist_ok=True)
        with _locked(self.folder):
            try:
                manifest, shards = self._open(verify)
            except _NoCache:
                log.info("SceneDataset %r: building the cache in %s", split_name, self.folder)
                self._build(scenes_source, shard_size)
                manifest, shards = self._open(verify)
            except _CacheError as reason:
                log.warning(
                    "SceneDataset %r: %s; rebuilding the cache in %s",
                    split_name,
                    reason,
                    self.folder,
                )
                self._build(scenes_source, shard_size)
                manifest, shards = self._open(verify)
        self._shard_files = [self.folder / s["file"] for s in manifest["shards"]]
        self._shard_end = torch.tensor([len(shard) for shard in shards]).cumsum(0)
        self._shards: list[_Shard | None] = list(shards)
        self._length = int(self._shard_end[-1])

    def _open(self, verify: bool) -> tuple[dict[str, Any], list[_Shard]]:
        """The checked manifest and its opened shards; raises :class:`_CacheError` saying what
        is wrong."""
        path = self.folder / "manifest.json"
        if not path.is_file():
            raise _NoCache(f"{path} does not exist")
        try:
            manifest = json.loads(path.read_text())
            key, shards = manifest["key"], manifest["shards"]
        except (ValueError, KeyError, TypeError) as error:
            raise _CacheError(f"{path} is corrupted ({error})") from None
        if key != self.key:
            raise _CacheError("the cache is stale (source files or preprocessing changed)")
        opened = []
        for shard in shards:
            file = self.folder / shard["file"]
            if not file.is_file():
                raise _CacheError(f"cache file {file} is missing")
            if file.stat().st_size != shard["bytes"] or (
                verify and file_digest(file) != shard["digest"]
            ):
                raise _CacheError(f"cache file {file} is corrupted (size or digest differs)")
            try:
                opened.append(_Shard(_load(file)))
            except Exception as error:
                raise _CacheError(f"cache file {file} is unreadable ({error})") from None
            if len(opened[-1]) != shard["count"]:
                raise _CacheError(
                    f"cache file {file} holds {len(opened[-1])} samples, "
                    f"the manifest says {shard['count']}"
                )
        if not opened:
            raise _CacheError(f"{path} lists no shards")
        return manifest, opened

    def _scenes_with_progress(self, scenes: Iterable[Scene]) -> Iterator[Scene]:
        """The source's scenes under a progress bar: one step per file for a source made of
        files (``units`` and ``scenes_of``, as :class:`envs.datasets.InteractionDataset`), so
        every file is read once (asking the source's ``len`` would read them all first), else
        one step per scene."""
        units, scenes_of = getattr(scenes, "units", None), getattr(scenes, "scenes_of", None)
        desc = f"caching {self.split_name} scenes"
        if units is None or not callable(scenes_of):
            yield from tqdm(iter(scenes), desc=desc, unit="scene", disable=None)
            return
        progress = tqdm(units, desc=desc, unit="file", disable=None)
        total = 0
        for unit in progress:
            unit_scenes = scenes_of(unit)
            total += len(unit_scenes)
            progress.set_postfix(scenes=total)
            yield from unit_scenes

    def _build(self, scenes: Iterable[Scene], shard_size: int) -> None:
        (self.folder / "manifest.json").unlink(missing_ok=True)
        shards: list[dict[str, Any]] = []
        pending: list[TensorDict] = []

        def flush() -> None:
            name = f"shard-{self.key[:12]}-{len(shards):05d}.pt"
            path = self.folder / name
            packed = _pack(pending)
            _atomic_write(path, lambda temp: torch.save(packed, temp))
            shards.append(
                {
                    "file": name,
                    "count": len(pending),
                    "bytes": path.stat().st_size,
                    "digest": file_digest(path),
                }
            )
            pending.clear()

        for scene in self._scenes_with_progress(scenes):
            pending.append(scene_to_sample(scene, lane_radius=self.lane_radius))
            if len(pending) == shard_size:
                flush()
        if pending:
            flush()
        if not shards:
            raise ValueError(f"SceneDataset {self.split_name!r}: the scene source gave no scenes")
        manifest = {"key": self.key, "shards": shards}
        _atomic_write(
            self.folder / "manifest.json",
            lambda temp: temp.write_text(json.dumps(manifest, indent=1)),
        )
        keep = {s["file"] for s in shards} | {"manifest.json", ".lock"}
        for stale in self.folder.glob("shard-*.pt"):
            if stale.name not in keep:
                stale.unlink(missing_ok=True)

    def _shard(self, index: int) -> _Shard:
        shard = self._shards[index]
        if shard is None:
            shard = self._shards[index] = _Shard(_load(self._shard_files[index]))
        return shard

    def __len__(self) -> int:
        return self._length

    def __getitem__(self, index: int) -> TensorDict:
        if not -self._length <= index < self._length:
            raise IndexError(
                f"SceneDataset {self.split_name!r}: index {index} out of range "
                f"for {self._length} samples"
            )
        index %= self._length
        shard = int(torch.searchsorted(self._shard_end, index, right=True))
        start = 0 if shard == 0 else int(self._shard_end[shard - 1])
        sample = self._shard(shard).sample(index - start)
        return sample if self.transform is None else self.transform(sample)

    def __getstate__(self) -> dict[str, Any]:
        """Pickled (spawned DataLoader workers) without the opened shards; they reopen lazily."""
        state = self.__dict__.copy()
        state["_shards"] = [None] * len(self._shard_files)
        return state
