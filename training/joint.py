"""Train and evaluate HPNet on INTERACTION's joint (multi-agent) metrics.

Usage::

    python training/joint.py --config configs/interaction.yaml --data-root PATH [key=value ...]
    python training/joint.py --config configs/quickstart.yaml            # no download needed
    python training/joint.py ... --resume                                 # continue a killed run
    python training/joint.py ... --eval-only --checkpoint RUN/best.pt     # validation table
    python training/joint.py ... --test --checkpoint RUN/best.pt          # submission zip
    torchrun --nproc_per_node 2 training/joint.py ...                     # DDP (gloo on CPU)

Read top to bottom: configuration, data, model and optimiser, the epoch loop (train, validate,
checkpoint, log), then the final evaluation table (HPNet beside the constant-velocity baseline on
the same cases), plots, and the optional submission. Every file the run writes lies in the
output folder:

- ``last.pt`` / ``best.pt`` checkpoints (:mod:`training.checkpoint`; best by validation
  minJointFDE), ``metrics.csv`` (one row per epoch), ``train_steps.csv`` (one row per step),
- ``metrics_table.json`` (the final table), ``plots/*.png``, ``submission.zip`` (``--test``),
- ``cache/`` (the preprocessing cache) and, for the quickstart, ``data/`` (generated cases).

Inputs are all checked before anything is written: a bad config, data root, or checkpoint
stops the run with a one-line error (exit status 2) and leaves the output folder as it was.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import json
import math
import os
import random
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from tensordict import TensorDict
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import (
    ConcatDataset,
    DataLoader,
    Dataset,
    DistributedSampler,
    Sampler,
    Subset,
)
from tqdm import tqdm

if __package__ in (None, ""):  # run as a script: make the project importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.datasets import InteractionDataset
from envs.errors import InteractionDataError
from prediction import HPNet, HPNetConfig
from prediction.augment import horizontal_flip, lane_occlusion
from prediction.baselines import constant_velocity
from prediction.checkpoint_file import check_finite_weights
from prediction.data import collate_scenes
from prediction.dataset import SceneDataset, file_digest
from prediction.evaluation import MetricAccumulator, scene_metrics, summarize
from prediction.losses import joint_loss
from training import checkpoint as ckpt
from training.config import TrainConfig
from training.distributed import DistInfo, all_reduce_sum, barrier, init_distributed, shutdown
from training.logging_utils import MetricsLogger
from training.optim import build_optimizer, build_scheduler
from training.plots import plot_scene
from training.quickstart_data import ensure_quickstart_data
from training.submission import cases_from_batch, last_observed_frames, write_submission
from training.validation import (
    NonFiniteError,
    OutputGuard,
    check_finite_gradient,
    check_finite_loss,
    check_paths,
    fresh_subfolder,
    refuse_run_folder,
)

PROJECT_ROOT = Path(__file__).resolve().parents[1]

METRIC_NAMES: dict[str, str] = {
    "min_joint_ade": "minJointADE",
    "min_joint_fde": "minJointFDE",
    "min_joint_mr": "minJointMR",
    "cross_collision_rate": "CrossCollisionRate",
    "consistent_min_joint_mr": "ConsistentMinJointMR",
    "min_ade": "minADE",
    "min_fde": "minFDE",
    "miss_rate": "MR",
    "brier_min_fde": "brier-minFDE",
    "stability": "stability",
    "mode_spread": "modeSpread",
    "top_probability": "topModeProb",
    "top_accuracy": "topModeAccuracy",
    "calibration_error": "ECE",
}
"""Keys of :func:`prediction.evaluation.scene_metrics` (after
:func:`prediction.evaluation.summarize`) -> the table's names."""

RESUME_MAY_CHANGE = frozenset(
    {"output", "data_root", "cache_dir", "num_workers", "device", "time_budget_min",
     "num_plots", "eval_batch_size", "checkpoint_every"}
)  # fmt: skip
"""Config fields a resumed run may set differently from the checkpoint's (none of them changes
the optimisation)."""

BASELINE = "constant velocity"


# --------------------------------------------------------------------------- configuration


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Train / evaluate HPNet on INTERACTION joint metrics.",
        epilog="Any config field can be overridden as key=value, model fields as model.key=value.",
    )
    parser.add_argument(
        "--config",
        default=str(PROJECT_ROOT / "configs" / "quickstart.yaml"),
        help="YAML config (default: the quickstart)",
    )
    parser.add_argument("--data-root", help="INTERACTION root (overrides data_root)")
    parser.add_argument("--output", help="run folder (overrides output)")
    parser.add_argument("--resume", action="store_true", help="continue from <output>/last.pt")
    parser.add_argument(
        "--eval-only", action="store_true", help="evaluate --checkpoint on the validation split"
    )
    parser.add_argument(
        "--test",
        action="store_true",
        help="write the challenge submission of --checkpoint on the test split",
    )
    parser.add_argument("--checkpoint", help="checkpoint for --eval-only / --test")
    parser.add_argument("overrides", nargs="*", metavar="key=value")
    args = parser.parse_intermixed_args(argv)
    if (args.eval_only or args.test) and not args.checkpoint:
        parser.error("--eval-only and --test need --checkpoint")
    if args.resume and (args.eval_only or args.test):
        parser.error("--resume trains; it does not combine with --eval-only / --test")
    return args


def load_config(args: argparse.Namespace) -> TrainConfig:
    """The config file, then ``key=value`` overrides, then ``--data-root`` / ``--output``."""
    config = TrainConfig.from_yaml(args.config).with_overrides(list(args.overrides))
    flags = {}
    if args.data_root is not None:
        flags["data_root"] = args.data_root
    if args.output is not None:
        flags["output"] = args.output
    return dataclasses.replace(config, **flags)


def resolve_path(path: str) -> Path:
    """A relative path from the current folder if it exists there, else from the project root."""
    candidate = Path(path)
    if candidate.is_absolute() or candidate.exists():
        return candidate
    return PROJECT_ROOT / candidate


def model_config_of(config: TrainConfig) -> HPNetConfig:
    """The model YAML of ``config.model_config`` with ``config.model`` applied on top.

    Raises:
        ValueError: naming ``model_config`` (an unreadable or invalid file) or ``model``.
    """
    path = resolve_path(config.model_config)
    try:
        base = HPNetConfig.from_yaml(path)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        raise ValueError(
            f"model_config: cannot read {path}: {getattr(error, 'strerror', None) or error}"
        ) from None
    except (TypeError, ValueError) as error:
        raise ValueError(f"model_config: {error}") from None
    try:
        return HPNetConfig.from_dict({**base.to_dict(), **config.model})
    except (TypeError, ValueError) as error:
        raise ValueError(f"model: {error}") from None


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


# --------------------------------------------------------------------------- data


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


# --------------------------------------------------------------------------- model


def autocast(config: TrainConfig, device: torch.device) -> contextlib.AbstractContextManager:
    """bf16 / fp16 autocast on CUDA when ``config.amp`` asks for it; nothing on CPU."""
    if device.type != "cuda" or config.amp == "none":
        return contextlib.nullcontext()
    dtype = torch.bfloat16 if config.amp == "bf16" else torch.float16
    return torch.autocast(device_type="cuda", dtype=dtype)


def forward_all(
    model: torch.nn.Module, batch: TensorDict, config: TrainConfig, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """The model's output on ``batch`` with trajectories and logits in float32."""
    with autocast(config, device):
        output = model(batch)
    return output["trajectory"].float(), output["logits"].float()


@torch.no_grad()
def evaluate(
    model: torch.nn.Module,
    loader: DataLoader,
    config: TrainConfig,
    dist: DistInfo,
    *,
    with_baseline: bool,
    desc: str = "validate",
) -> dict[str, dict[str, float]]:
    """Mean joint metrics (at the last history step) and stability over the loader's scenes,
    summed across ranks: ``{"HPNet": {...}, "constant velocity": {...}}``."""
    model.eval()
    results = {"HPNet": MetricAccumulator(reduce=all_reduce_sum)}
    if with_baseline:
        results[BASELINE] = MetricAccumulator(reduce=all_reduce_sum)
    for batch in tqdm(loader, desc=desc, disable=not dist.is_main, leave=False):
        batch = batch.to(dist.device)
        trajectory, logits = forward_all(model, batch, config, dist.device)
        num_modes = trajectory.shape[2]
        results["HPNet"].update(scene_metrics(trajectory, logits, batch))
        if with_baseline:
            cv = constant_velocity(batch, num_modes=num_modes)
            results[BASELINE].update(scene_metrics(cv["trajectory"], cv["logits"], batch))
    out = {}
    for name, accumulator in results.items():
        values = summarize(accumulator.compute())
        ordered = [k for k in METRIC_NAMES if k in values] + sorted(set(values) - set(METRIC_NAMES))
        out[name] = {METRIC_NAMES.get(k, k): values[k] for k in ordered}
    return out


# --------------------------------------------------------------------------- checkpoints


def check_resumable(path: Path, state: dict[str, Any], config: TrainConfig) -> None:
    """A resumed run must optimise as the checkpoint's run did (fields outside
    :data:`RESUME_MAY_CHANGE` equal)."""
    stored = state.get("train_config", {})
    current = config.to_dict()
    differ = [
        f"{k}: checkpoint {stored.get(k)!r} vs run {current[k]!r}"
        for k in current
        if k not in RESUME_MAY_CHANGE and stored.get(k) != current[k]
    ]
    if differ:
        raise ckpt.CheckpointError(
            f"{path}: cannot resume a run made with another config; "
            f"differences: {'; '.join(differ)}"
        )


def load_weights(model: torch.nn.Module, path: Path, state: dict[str, Any]) -> None:
    """Load ``state["model"]`` into ``model``; refuse weights that do not fit or are not finite."""
    weights = state.get("model")
    if not isinstance(weights, dict):
        raise ckpt.CheckpointError(
            f"{path}: field 'model': expected a state_dict, got {type(weights).__name__}"
        )
    try:
        model.load_state_dict(weights)
    except (RuntimeError, KeyError, TypeError, AttributeError) as error:
        detail = " ".join(str(error).split())
        raise ckpt.CheckpointError(
            f"{path}: field 'model': the weights do not fit this model: {detail[:600]}"
        ) from None
    check_finite_weights(path, weights)


def load_resume_state(path: Path, config: TrainConfig, model_config: HPNetConfig) -> dict[str, Any]:
    """``last.pt`` of a run to resume, every field checked, and the weights, optimiser and
    scheduler states tried on a model of ``model_config`` (so a bad one fails now, before
    anything is written)."""
    state = ckpt.load_checkpoint(path)
    ckpt.check_model_config(path, state, model_config.to_dict())
    ckpt.check_training_state(path, state)
    check_resumable(path, state, config)
    trial = HPNet(model_config)
    load_weights(trial, path, state)
    optimizer = build_optimizer(trial, config.lr, config.weight_decay)
    for field, target in (
        ("optimizer", optimizer),
        ("scheduler", build_scheduler(optimizer, 0, 1, config.min_lr_ratio)),
    ):
        try:
            target.load_state_dict(state[field])
        except (ValueError, KeyError, TypeError, RuntimeError, IndexError) as error:
            detail = " ".join(str(error).split())
            raise ckpt.CheckpointError(
                f"{path}: field {field!r}: does not fit this run's {field}: {detail[:300]}"
            ) from None
    return state


def cache_folder(config: TrainConfig) -> Path:
    """The preprocessing cache's folder: ``cache_dir``, else ``<output>/cache``."""
    return Path(config.cache_dir) if config.cache_dir else Path(config.output) / "cache"


# --------------------------------------------------------------------------- outputs


def format_table(results: dict[str, dict[str, float]]) -> str:
    """The metrics table: one row per metric, one column per method."""
    methods = list(results)
    names = list(dict.fromkeys(n for r in results.values() for n in r))
    width = max(len(n) for n in names) + 2
    lines = [" " * width + "".join(f"{m:>20}" for m in methods)]
    for name in names:
        cells = "".join(f"{results[m].get(name, math.nan):>20.4f}" for m in methods)
        lines.append(f"{name:<{width}}{cells}")
    return "\n".join(lines)


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write JSON atomically (temporary file, then rename)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2, allow_nan=True) + "\n")
    os.replace(tmp, path)


def final_report(
    model: torch.nn.Module,
    val_set: Dataset,
    config: TrainConfig,
    dist: DistInfo,
    extra: dict[str, Any],
) -> dict[str, dict[str, float]]:
    """Evaluate on the validation set beside the baseline; print and write the table; plot."""
    results = evaluate(
        model,
        eval_loader(shard(val_set, dist), config),
        config,
        dist,
        with_baseline=True,
        desc="final evaluation",
    )
    if dist.is_main:
        output = Path(config.output)
        print(f"\nvalidation ({len(val_set)} scenes), history step 10:\n{format_table(results)}")
        hp, cv = results["HPNet"]["minJointFDE"], results[BASELINE]["minJointFDE"]
        if cv > 0:
            print(f"minJointFDE, HPNet against the baseline: {100 * (hp / cv - 1):+.1f} %")
        write_json(
            output / "metrics_table.json",
            {"split": "val", "scenes": len(val_set), **extra, "results": results},
        )
        plot_examples(model, val_set, config, dist.device, output / "plots")
    return results


@torch.no_grad()
def plot_examples(
    model: torch.nn.Module,
    dataset: Dataset,
    config: TrainConfig,
    device: torch.device,
    folder: Path,
) -> None:
    """PNGs of the first ``num_plots`` validation scenes with HPNet's joint modes."""
    count = min(config.num_plots, len(dataset))
    if count == 0:
        return
    batch = collate_scenes([dataset[i] for i in range(count)]).to(device)
    model.eval()
    trajectory, logits = forward_all(model, batch, config, device)
    probs = torch.softmax(logits[:, -1], dim=-1)
    for b in range(count):
        plot_scene(batch[b], trajectory[b, -1], probs[b], folder / f"scene_{b:02d}.png")


def write_test_submission(
    model: torch.nn.Module,
    config: TrainConfig,
    root: Path,
    source: str,
    dist: DistInfo,
    test_set: Dataset,
) -> Path:
    """Forecast every test case and write ``<output>/submission.zip`` (rank 0 only); frame ids
    continue each case's own last observed frame (read from the test case files)."""
    frames = last_observed_frames(scene_source(config, root, source, "test"))
    cases = []
    model.eval()
    with torch.no_grad():
        for batch in tqdm(eval_loader(test_set, config), desc="test", disable=not dist.is_main):
            batch = batch.to(dist.device)
            trajectory, logits = forward_all(model, batch, config, dist.device)
            keys = zip(batch["scenario"], batch["case_id"].tolist(), strict=True)
            last = torch.tensor([frames[(str(name), int(case))] for name, case in keys])
            cases += cases_from_batch(batch, trajectory[:, -1], logits[:, -1], last_frame=last)
    path = Path(config.output) / "submission.zip"
    if dist.is_main:
        names = write_submission(path, cases)
        print(f"wrote {path}: {', '.join(names)} ({len(cases)} cases)")
    return path


# --------------------------------------------------------------------------- training


def out_of_time(deadline: float) -> bool:
    """Whether any rank is past ``deadline`` (agreed by all-reduce, so all ranks stop together)."""
    if math.isinf(deadline):
        return False
    late = torch.tensor([float(time.monotonic() > deadline)])
    return bool(all_reduce_sum(late).item() > 0)


def train_epoch(
    model: torch.nn.Module,
    batches: Iterator[TensorDict],
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    scaler: torch.amp.GradScaler | None,
    config: TrainConfig,
    dist: DistInfo,
    progress: tqdm,
    deadline: float,
) -> Iterator[dict[str, float]]:
    """Optimise on every batch of ``batches``; yield each step's losses (this rank's)."""
    model.train()
    objective = config.objective()
    for batch in batches:
        batch = batch.to(dist.device)
        with autocast(config, dist.device):
            losses = joint_loss(model(batch), batch, objective)
        check_finite_loss(losses, all_reduce_sum)
        optimizer.zero_grad(set_to_none=True)
        loss = losses["loss"]
        if scaler is not None:
            scaler.scale(loss).backward()
            scaler.unscale_(optimizer)
        else:
            loss.backward()
        max_norm = config.grad_clip if config.grad_clip > 0 else math.inf
        grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), max_norm)
        if scaler is None:  # fp16's scaler skips steps with inf gradients by design
            check_finite_gradient(grad_norm)
        if scaler is not None:
            scaler.step(optimizer)
            scaler.update()
        else:
            optimizer.step()
        scheduler.step()
        values = {k: float(v.detach()) for k, v in losses.items()}
        values["lr"] = scheduler.get_last_lr()[0]
        progress.update(1)
        progress.set_postfix(loss=f"{values['loss']:.3f}", lr=f"{values['lr']:.2e}")
        yield values
        if out_of_time(deadline):
            return


def stop_on_non_finite(
    steps: Iterator[dict[str, float]],
    first_step: int,
    epoch: int,
    last_path: Path,
    progress: tqdm,
) -> Iterator[dict[str, float]]:
    """``steps`` (numbered from ``first_step``), turning a :class:`NonFiniteError` into a
    ``ValueError`` that names the step, the epoch and the checkpoint left in place (the
    progress bar closed first, so the error is a line of its own)."""
    number = first_step
    try:
        for values in steps:
            yield values
            number += 1
    except NonFiniteError as error:
        progress.close()
        kept = (
            f"{last_path} holds the last checkpoint"
            if last_path.exists()
            else "no checkpoint was written"
        )
        raise ValueError(
            f"training stopped at step {number} (epoch {epoch}): {error}; "
            f"the step was not applied and {kept}"
        ) from None


class SkipSampler(Sampler[int]):
    """``sampler``'s indices after the first ``skip``: the rest of an epoch a resumed run owes."""

    def __init__(self, sampler: Sampler[int], skip: int) -> None:
        self.sampler = sampler
        self.skip = skip

    def __iter__(self) -> Iterator[int]:
        return itertools.islice(iter(self.sampler), self.skip, None)

    def __len__(self) -> int:
        return max(0, len(self.sampler) - self.skip)


def train(config: TrainConfig, args: argparse.Namespace, dist: DistInfo) -> int:
    model_config = model_config_of(config)
    output = Path(config.output)
    check_paths(config, output)
    last_path = output / "last.pt"
    resume_state = None
    if args.resume:
        resume_state = load_resume_state(last_path, config, model_config)
    else:
        refuse_run_folder(
            output, "pass --resume to continue it (it needs last.pt), or choose another output=DIR"
        )
    if config.data_source != "quickstart":
        data_root_of(config, dist)  # checked before anything is written

    # Caches (and the quickstart's data) made here are removed again if reading fails.
    with OutputGuard(output, cache_folder(config)) if dist.is_main else contextlib.nullcontext():
        train_set, val_set = training_and_validation_sets(config, dist)

    seed_everything(config.seed)
    model = HPNet(model_config).to(dist.device)
    optimizer = build_optimizer(model, config.lr, config.weight_decay)
    augmented = AugmentedDataset(train_set, config.flip_prob, config.lane_occlusion, config.seed)
    sampler = DistributedSampler(
        augmented,
        num_replicas=dist.world_size,
        rank=dist.rank,
        shuffle=True,
        seed=config.seed,
        drop_last=False,
    )
    steps_per_epoch = math.ceil(len(sampler) / config.batch_size)
    total_steps = steps_per_epoch * config.epochs
    scheduler = build_scheduler(
        optimizer, round(config.warmup_epochs * steps_per_epoch), total_steps, config.min_lr_ratio
    )
    use_scaler = dist.device.type == "cuda" and config.amp == "fp16"
    scaler = torch.amp.GradScaler("cuda") if use_scaler else None

    # sums: loss, reg_proposal, reg_refine, cls, steps of the epoch in progress
    step, best, sums = 0, {"minJointFDE": math.inf, "epoch": 0}, torch.zeros(5, dtype=torch.float64)
    if resume_state is not None:
        load_weights(model, last_path, resume_state)
        optimizer.load_state_dict(resume_state["optimizer"])
        scheduler.load_state_dict(resume_state["scheduler"])
        if scaler is not None and resume_state.get("scaler") is not None:
            scaler.load_state_dict(resume_state["scaler"])
        step, best = resume_state["step"], resume_state["best"]
        if dist.is_main and step % steps_per_epoch:
            sums = resume_state["sums"].clone()
    start_epoch = step // steps_per_epoch
    net = model
    if dist.distributed:
        # static_graph: the model calls some modules more than once per step (shared heads),
        # which DDP's default bucketing rejects; the graph itself never changes between steps.
        device_ids = [dist.device] if dist.device.type == "cuda" else None
        net = DistributedDataParallel(model, device_ids=device_ids, static_graph=True)

    output.mkdir(parents=True, exist_ok=True)
    epoch_log = MetricsLogger(output, tensorboard=dist.is_main)
    step_log = MetricsLogger(output, tensorboard=False, filename="train_steps.csv", key="step")
    if dist.is_main:
        epoch_log.truncate_after(start_epoch)
        step_log.truncate_after(step)
        params = sum(p.numel() for p in model.parameters())
        print(
            f"HPNet: {params / 1e6:.2f} M parameters; {len(train_set)} training and "
            f"{len(val_set)} validation scenes; {dist.world_size} process(es) on {dist.device}; "
            f"{steps_per_epoch} steps per epoch"
        )

    def checkpoint(epochs_done: int) -> dict[str, Any]:
        return {
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "scaler": scaler.state_dict() if scaler is not None else None,
            "epoch": epochs_done,
            "step": step,
            "sums": all_reduce_sum(sums.clone()),
            "rng": ckpt.rng_state(),
            "train_config": config.to_dict(),
            "model_config": model_config.to_dict(),
            "best": best,
        }

    started = time.monotonic()
    deadline = started + config.time_budget_min * 60 if config.time_budget_min > 0 else math.inf
    val_loader = eval_loader(shard(val_set, dist), config)
    progress = tqdm(
        total=total_steps, initial=step, disable=not dist.is_main, desc="train", dynamic_ncols=True
    )
    for epoch in range(start_epoch, config.epochs):
        epoch_started = time.monotonic()
        sampler.set_epoch(epoch)
        augmented.set_epoch(epoch)
        skip = step - epoch * steps_per_epoch
        loader = DataLoader(
            augmented,
            batch_size=config.batch_size,
            sampler=SkipSampler(sampler, skip * config.batch_size),
            num_workers=config.num_workers,
            collate_fn=collate_scenes,
        )
        # The RNG states are those of the moment the checkpoint was written: before this
        # epoch's loader started (epoch end), or after (a checkpoint within the epoch).
        if resume_state is not None and skip == 0:
            ckpt.set_rng_state(resume_state["rng"])
        batches = iter(loader)
        if resume_state is not None and skip > 0:
            ckpt.set_rng_state(resume_state["rng"])
        resume_state = None
        for values in stop_on_non_finite(
            train_epoch(
                net, batches, optimizer, scheduler, scaler, config, dist, progress, deadline
            ),
            step + 1,
            epoch + 1,
            last_path,
            progress,
        ):
            step += 1
            sums += torch.tensor(
                [values["loss"], values["reg_proposal"], values["reg_refine"], values["cls"], 1.0],
                dtype=torch.float64,
            )
            if dist.is_main:
                step_log.log(step, {"epoch": epoch + 1, **values})
            within_epoch = step % steps_per_epoch != 0
            if config.checkpoint_every and step % config.checkpoint_every == 0 and within_epoch:
                state = checkpoint(epoch)
                if dist.is_main:
                    ckpt.save_checkpoint(last_path, state)
        train_seconds = time.monotonic() - epoch_started
        epoch_sums = all_reduce_sum(sums.clone())
        results = evaluate(model, val_loader, config, dist, with_baseline=False)["HPNet"]
        fde = results["minJointFDE"]
        improved = fde < best["minJointFDE"]
        if improved:
            best = {"minJointFDE": fde, "epoch": epoch + 1}
        state = checkpoint(epoch + 1)
        sums.zero_()
        if dist.is_main:
            ckpt.save_checkpoint(last_path, state)
            if improved:
                ckpt.save_checkpoint(output / "best.pt", state)
            mean = (epoch_sums[:4] / epoch_sums[4].clamp_min(1)).tolist()
            epoch_log.log(
                epoch + 1,
                {
                    "lr": scheduler.get_last_lr()[0],
                    "train_loss": mean[0],
                    "train_reg_proposal": mean[1],
                    "train_reg_refine": mean[2],
                    "train_cls": mean[3],
                    **{f"val_{k}": v for k, v in results.items()},
                    "train_seconds": train_seconds,
                    "train_scenes_per_s": epoch_sums[4].item()
                    * config.batch_size
                    / max(train_seconds, 1e-9),
                },
            )
            progress.write(
                f"epoch {epoch + 1}/{config.epochs}: loss {mean[0]:.4f}, "
                f"val minJointFDE {fde:.4f} (best {best['minJointFDE']:.4f} at epoch "
                f"{best['epoch']}), {train_seconds:.0f} s"
            )
        if out_of_time(deadline):
            if dist.is_main:
                progress.write(
                    f"time budget of {config.time_budget_min} min reached in "
                    f"epoch {epoch + 1}, at step {step} of {total_steps}"
                )
            break
    progress.close()
    epoch_log.close()
    barrier()

    best_path = output / "best.pt"
    if best_path.exists():
        load_weights(model, best_path, ckpt.load_checkpoint(best_path))
    final_report(
        model,
        val_set,
        config,
        dist,
        {
            # the table names only a file that was written (else it shows the last weights)
            "checkpoint": str(best_path) if best_path.exists() else None,
            "best_epoch": best["epoch"],
            "steps": step,
            "wall_seconds": time.monotonic() - started,
            "model_config": model_config.to_dict(),
            "train_config": config.to_dict(),
        },
    )
    return 0


def evaluate_checkpoint(config: TrainConfig, args: argparse.Namespace, dist: DistInfo) -> int:
    """``--eval-only`` (validation table) and ``--test`` (submission) on a checkpoint.

    They write into ``--output`` when given (a folder without run outputs), else into a fresh
    ``eval-NNN`` / ``test-NNN`` subfolder of the config's ``output``; never over a run. Without
    ``cache_dir`` they read the run folder's preprocessing cache when it has one (the cache is
    keyed by its sources' content, so it is reused only when it fits) instead of building one.
    """
    model_config = model_config_of(config)
    path = Path(args.checkpoint)
    state = ckpt.load_checkpoint(path, allow_export=True)
    ckpt.check_model_config(path, state, model_config.to_dict())
    model = HPNet(model_config).to(dist.device)
    load_weights(model, path, state)
    run_folder = Path(
        TrainConfig.from_yaml(args.config).with_overrides(list(args.overrides)).output
    )
    if args.output is not None:
        output = Path(args.output)
        refuse_run_folder(
            output,
            "--eval-only / --test write only into a folder without one; "
            "leave out --output to get a fresh subfolder",
        )
    else:
        output = fresh_subfolder(run_folder, "eval" if args.eval_only else "test")
    data_config = dataclasses.replace(config, output=str(run_folder))  # quickstart data
    run_cache = run_folder / "cache"
    if config.cache_dir is None and run_cache.is_dir():  # the run's cache, keyed by content
        config = dataclasses.replace(config, cache_dir=str(run_cache))
    config = dataclasses.replace(config, output=str(output))
    check_paths(config, output)
    if config.data_source != "quickstart":
        data_root_of(config, dist)
    with OutputGuard(output, cache_folder(config)) if dist.is_main else contextlib.nullcontext():
        root, source = data_root_of(data_config, dist)
        test_set = (
            scene_dataset(config, scene_source(config, root, source, "test"), "test", dist)
            if args.test
            else None
        )
        val_set = (
            limited(
                scene_dataset(config, scene_source(config, root, source, "val"), "val", dist),
                config.max_val_scenes,
            )
            if args.eval_only
            else None
        )
    if dist.is_main:
        print(f"writing into {output}")
    if test_set is not None:
        write_test_submission(model, config, root, source, dist, test_set)
    if val_set is not None:
        output.mkdir(parents=True, exist_ok=True)
        final_report(
            model,
            val_set,
            config,
            dist,
            {
                "checkpoint": str(path),
                "epoch": state.get("epoch"),
                "model_config": model_config.to_dict(),
            },
        )
    return 0


def run(argv: Sequence[str] | None = None) -> int:
    """Parse the command line and run; errors propagate (see :func:`main`)."""
    args = parse_args(argv)
    config = load_config(args)
    dist = init_distributed(config.device)
    try:
        if args.eval_only or args.test:
            return evaluate_checkpoint(config, args, dist)
        return train(config, args, dist)
    finally:
        shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    """:func:`run`, with bad input reported as one ``error:`` line and exit status 2."""
    try:
        return run(argv)
    except (InteractionDataError, ckpt.CheckpointError, ValueError) as error:
        print(f"error: {' '.join(str(error).split())}", file=sys.stderr)  # one line
        return 2


if __name__ == "__main__":
    sys.exit(main())
