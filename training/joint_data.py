"""The data of ``training/joint.py``: the data roots, the cached scene datasets of their splits
(checked to share no recording), the training view with augmentation, and the loaders.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from pathlib import Path

import torch
from tensordict import TensorDict
from torch.utils.data import ConcatDataset, DataLoader, Dataset, Sampler, Subset

from envs.datasets import InteractionDataset
from prediction.augment import horizontal_flip, lane_occlusion
from prediction.data import collate_scenes
from prediction.dataset import SceneDataset, file_digest
from training.config import TrainConfig
from training.distributed import DistInfo, barrier
from training.quickstart_data import ensure_quickstart_data

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def resolve_path(path: str) -> Path:
    """A relative path from the current folder if it exists there, else from the project root."""
    candidate = Path(path)
    if candidate.is_absolute() or candidate.exists():
        return candidate
    return PROJECT_ROOT / candidate


class AugmentedDataset(Dataset):
    """Training view of a sample dataset with the paper's augmentation (flip, lane occlusion).

    The random draws of sample ``i`` in epoch ``e`` come from a generator seeded by
    ``(seed, e, i)``, so they do not depend on worker count, sample order or where a run was
    resumed: a resumed run sees exactly the samples an uninterrupted one would.
    """

    def __init__(self, base: Dataset, flip_prob: float, occlusion: float, seed: int) -> None:
        self.base = base
        self.flip_prob = flip_prob
        self.occlusion = occlusion
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, index: int) -> TensorDict:
        sample = self.base[index]
        seed = (self.seed * 1_000_003 + self.epoch) * 1_000_033 + index
        rng = torch.Generator().manual_seed(seed % (2**63))
        if torch.rand((), generator=rng).item() < self.flip_prob:
            sample = horizontal_flip(sample)
        if self.occlusion > 0:
            sample = lane_occlusion(sample, self.occlusion, rng)
        return sample


def data_root_of(config: TrainConfig, dist: DistInfo) -> tuple[Path, str]:
    """The data root and the dataset ``source`` to read it with (generating quickstart data)."""
    if config.data_source == "quickstart":
        root = Path(config.output) / "data"
        if dist.is_main:
            ensure_quickstart_data(root, config)
        barrier()
        return root, "cases"
    if config.data_root is None:
        raise ValueError("no data root: pass --data-root PATH (or data_root=PATH)")
    root = Path(config.data_root)
    if not root.is_dir():
        raise ValueError(f"data root {root}: no such folder")
    return root, config.data_source


def scene_source(config: TrainConfig, root: Path, source: str, split: str) -> InteractionDataset:
    """The scenes of one split of ``data_root`` (files listed, nothing read yet)."""
    return InteractionDataset(
        root, split, source=source, stride=config.stride, train_fraction=config.train_fraction
    )


def extra_train_sources(config: TrainConfig) -> list[InteractionDataset]:
    """The scenes of every ``train_roots`` folder: all frames of its recordings, or its train
    case files (files listed, nothing read yet).

    Raises:
        ValueError: a folder that does not exist or holds no data.
        InteractionDataError: a scenario of such a root without its map.
    """
    sources = []
    for text in config.train_roots:
        root = resolve_path(text)
        if not root.is_dir():
            raise ValueError(f"train_roots: {root}: no such folder")
        source = config.data_source if config.data_source != "quickstart" else "auto"
        sources.append(
            InteractionDataset(
                root, "train", source=source, stride=config.stride, train_fraction=1.0
            )
        )
    return sources


def check_disjoint(roots: Sequence[Sequence[InteractionDataset]]) -> None:
    """No recording or case file is read by two roots: not the same path, not the same content.

    Args:
        roots: per data root, its scene sources (the splits of one root share recordings).

    Raises:
        ValueError: naming both paths.
    """
    seen: dict[Path, Path] = {}
    by_content: dict[tuple[int, str], Path] = {}
    for sources in roots:
        files = {
            path.resolve(): path
            for scenes in sources
            for unit in scenes.units
            for path in unit.files
        }
        contents = {real: (real.stat().st_size, file_digest(real)) for real in files}
        for real, path in files.items():
            if real in seen:
                raise ValueError(
                    f"{path}: read twice (also as {seen[real]}); the data roots overlap"
                )
            if contents[real] in by_content:
                raise ValueError(
                    f"{path}: the same content as {by_content[contents[real]]}; "
                    f"the data roots overlap (the same recording twice)"
                )
        for real, path in files.items():
            seen[real] = path
            by_content[contents[real]] = path


def scene_dataset(
    config: TrainConfig, scenes: InteractionDataset, split_name: str, dist: DistInfo
) -> Dataset:
    """The cached sample dataset of a scene source (rank 0 builds the cache, the others wait)."""
    cache = cache_folder(config)
    try:
        if dist.is_main:
            dataset = SceneDataset(scenes, cache, split_name=split_name)
        barrier()
        if not dist.is_main:
            dataset = SceneDataset(scenes, cache, split_name=split_name)
    except OSError as error:
        raise ValueError(
            f"cache_dir: cannot write the cache in {cache}: {error.strerror or error}"
        ) from None
    if len(dataset) == 0:
        raise ValueError(f"data root {scenes.root}: the {scenes.split} split holds no scenes")
    return dataset


def limited(dataset: Dataset, limit: int) -> Dataset:
    """The first ``limit`` scenes of ``dataset`` (all of them for 0)."""
    return Subset(dataset, range(limit)) if limit and limit < len(dataset) else dataset


def training_and_validation_sets(config: TrainConfig, dist: DistInfo) -> tuple[Dataset, Dataset]:
    """The training set (``data_root``'s train split and every ``train_roots`` folder) and the
    validation set (``data_root``'s val split); every root is checked before a cache is made."""
    root, source = data_root_of(config, dist)
    train_sources = [scene_source(config, root, source, "train"), *extra_train_sources(config)]
    val_source = scene_source(config, root, source, "val")
    check_disjoint([[train_sources[0], val_source], *([extra] for extra in train_sources[1:])])
    parts = [
        scene_dataset(config, scenes, "train" if i == 0 else f"train_root{i}", dist)
        for i, scenes in enumerate(train_sources)
    ]
    train_set = parts[0] if len(parts) == 1 else ConcatDataset(parts)
    val_set = scene_dataset(config, val_source, "val", dist)
    return limited(train_set, config.max_train_scenes), limited(val_set, config.max_val_scenes)


def shard(dataset: Dataset, dist: DistInfo) -> Dataset:
    """This rank's share of an evaluation set: every ``world_size``-th scene, no repeats."""
    if not dist.distributed:
        return dataset
    if len(dataset) < dist.world_size:
        raise ValueError(
            f"{len(dataset)} evaluation scenes cannot be shared by "
            f"{dist.world_size} processes; use fewer processes"
        )
    return Subset(dataset, range(dist.rank, len(dataset), dist.world_size))


def eval_loader(dataset: Dataset, config: TrainConfig) -> DataLoader:
    return DataLoader(
        dataset,
        batch_size=config.eval_batch_size,
        shuffle=False,
        num_workers=config.num_workers,
        collate_fn=collate_scenes,
    )


def cache_folder(config: TrainConfig) -> Path:
    """The preprocessing cache's folder: ``cache_dir``, else ``<output>/cache``."""
    return Path(config.cache_dir) if config.cache_dir else Path(config.output) / "cache"


class SkipSampler(Sampler[int]):
    """``sampler``'s indices after the first ``skip``: the rest of an epoch a resumed run owes."""

    def __init__(self, sampler: Sampler[int], skip: int) -> None:
        self.sampler = sampler
        self.skip = skip

    def __iter__(self) -> Iterator[int]:
        return itertools.islice(iter(self.sampler), self.skip, None)

    def __len__(self) -> int:
        return max(0, len(self.sampler) - self.skip)
