"""Train and evaluate HPNet on INTERACTION's joint (multi-agent) metrics.

Usage::

    python training/joint.py --config configs/interaction.yaml --data-root PATH [key=value ...]
    python training/joint.py --config configs/quickstart.yaml            # no download needed
    python training/joint.py ... --resume                                 # continue a killed run
    python training/joint.py ... --eval-only --checkpoint RUN/best.pt     # validation table
    python training/joint.py ... --test --checkpoint RUN/best.pt          # submission zip
    torchrun --nproc_per_node 2 training/joint.py ...                     # DDP (gloo on CPU)

Read top to bottom: the command line (every :class:`~training.config.TrainConfig` field also a
``--field-name`` flag, :mod:`training.cli`), then training: :func:`setup` (inputs checked, data,
model and optimiser), :func:`resume`, the epoch loop (:func:`train_steps_of_epoch`,
:func:`end_epoch`: validate, checkpoint, log), then the final evaluation table (HPNet beside the
constant-velocity baseline on the same cases, :mod:`training.joint_eval`), plots, and the
optional submission. The data lies in :mod:`training.joint_data`, a run's state between steps in
:mod:`training.joint_state`. Every file the run writes lies in the output folder:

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
import math
import random
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from tensordict import TensorDict
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset, DistributedSampler
from tqdm import tqdm

if __package__ in (None, ""):  # run as a script: make the project importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.errors import InteractionDataError
from prediction import HPNet, HPNetConfig
from prediction.data import collate_scenes
from prediction.losses import joint_loss
from training import checkpoint as ckpt
from training.cli import add_field_options, given_fields
from training.config import TrainConfig
from training.distributed import DistInfo, all_reduce_sum, barrier, init_distributed, shutdown
from training.joint_data import (
    PROJECT_ROOT,
    AugmentedDataset,
    SkipSampler,
    cache_folder,
    data_root_of,
    eval_loader,
    limited,
    resolve_path,
    scene_dataset,
    scene_source,
    shard,
    training_and_validation_sets,
)
from training.joint_eval import autocast, evaluate, final_report, write_test_submission
from training.joint_state import (
    Progress,
    RunningSums,
    load_resume_state,
    load_weights,
)
from training.logging_utils import MetricsLogger
from training.optim import build_optimizer, build_scheduler
from training.validation import (
    NonFiniteError,
    OutputGuard,
    check_finite_gradient,
    check_finite_loss,
    check_paths,
    fresh_subfolder,
    refuse_run_folder,
)

# --------------------------------------------------------------------------- configuration


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """The command line: the run's flags, every :class:`TrainConfig` field as ``--field-name``
    (:mod:`training.cli`, help from the field's docstring) and ``key=value`` overrides."""
    parser = argparse.ArgumentParser(
        prog="training/joint.py",
        description="Train / evaluate HPNet on INTERACTION joint metrics.",
        epilog="Any config field can be overridden as key=value, model fields as model.key=value; "
        "a --field-name flag wins over both the config file and a key=value. docs/training.md "
        "has the details.",
    )
    parser.add_argument(
        "--config",
        default=str(PROJECT_ROOT / "configs" / "quickstart.yaml"),
        help="YAML config (default: the quickstart)",
    )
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
    fields = parser.add_argument_group(
        "config fields (TrainConfig; the defaults shown are its own, a --config file sets others)"
    )
    add_field_options(fields, TrainConfig)
    args = parser.parse_intermixed_args(argv)
    if (args.eval_only or args.test) and not args.checkpoint:
        parser.error("--eval-only and --test need --checkpoint")
    if args.resume and (args.eval_only or args.test):
        parser.error("--resume trains; it does not combine with --eval-only / --test")
    return args


def load_config(args: argparse.Namespace) -> TrainConfig:
    """The config file, then ``key=value`` overrides, then ``--field-name`` flags."""
    config = TrainConfig.from_yaml(args.config).with_overrides(list(args.overrides))
    return dataclasses.replace(config, **given_fields(args, TrainConfig))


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


@dataclass
class TrainingRun:
    """What a training run is made of, built once by :func:`setup`.

    Attributes:
        config: the run's config.
        model_config: its model's.
        dist: this process's place in the run.
        output: the run folder; ``last_path`` its ``last.pt``.
        train_set: the training scenes (before augmentation); ``val_set`` the validation scenes.
        model: the model; ``net`` the module that trains (``model``, or its DDP wrapper).
        optimizer: AdamW; ``scheduler`` the warm-up and cosine schedule per step; ``scaler``
            fp16's gradient scaler (None otherwise).
        augmented: the augmented view of ``train_set``; ``sampler`` its (distributed) sampler.
        steps_per_epoch: optimiser steps per epoch and process; ``total_steps`` of the run.
    """

    config: TrainConfig
    model_config: HPNetConfig
    dist: DistInfo
    output: Path
    last_path: Path
    train_set: Dataset
    val_set: Dataset
    model: HPNet
    net: torch.nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    scaler: torch.amp.GradScaler | None
    augmented: AugmentedDataset
    sampler: DistributedSampler
    steps_per_epoch: int
    total_steps: int


def setup(
    config: TrainConfig, args: argparse.Namespace, dist: DistInfo
) -> tuple[TrainingRun, dict[str, Any] | None]:
    """Check every input (before anything is written), read the data, and build the model,
    optimiser, schedule and sampler (seeded); with ``--resume`` also the checked ``last.pt``
    state to :func:`resume` from (None otherwise)."""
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
    run = TrainingRun(
        config=config,
        model_config=model_config,
        dist=dist,
        output=output,
        last_path=last_path,
        train_set=train_set,
        val_set=val_set,
        model=model,
        net=model,
        optimizer=optimizer,
        scheduler=scheduler,
        scaler=scaler,
        augmented=augmented,
        sampler=sampler,
        steps_per_epoch=steps_per_epoch,
        total_steps=total_steps,
    )
    return run, resume_state


def resume(run: TrainingRun, state: dict[str, Any] | None) -> Progress:
    """The progress of a fresh run, or that of ``state`` (``last.pt``) with the model,
    optimiser, schedule and scaler restored from it. The running sums of an epoch in progress
    are the all-reduced ones of the checkpoint: only the main process takes them."""
    if state is None:
        return Progress()
    load_weights(run.model, run.last_path, state)
    run.optimizer.load_state_dict(state["optimizer"])
    run.scheduler.load_state_dict(state["scheduler"])
    if run.scaler is not None and state.get("scaler") is not None:
        run.scaler.load_state_dict(state["scaler"])
    progress = Progress(step=state["step"], best=state["best"])
    if run.dist.is_main and progress.step % run.steps_per_epoch:
        progress.sums = RunningSums.from_tensor(state["sums"])
    return progress


def distribute(run: TrainingRun) -> None:
    """Wrap the model in DDP when the run has several processes (after :func:`resume`, so every
    rank starts from the restored weights)."""
    if run.dist.distributed:
        # static_graph: the model calls some modules more than once per step (shared heads),
        # which DDP's default bucketing rejects; the graph itself never changes between steps.
        device_ids = [run.dist.device] if run.dist.device.type == "cuda" else None
        run.net = DistributedDataParallel(run.model, device_ids=device_ids, static_graph=True)


def checkpoint_state(run: TrainingRun, progress: Progress, epochs_done: int) -> dict[str, Any]:
    """What ``last.pt`` / ``best.pt`` hold (:func:`training.checkpoint.check_training_state`);
    the running sums all-reduced (every process takes part)."""
    return {
        "model": run.model.state_dict(),
        "optimizer": run.optimizer.state_dict(),
        "scheduler": run.scheduler.state_dict(),
        "scaler": run.scaler.state_dict() if run.scaler is not None else None,
        "epoch": epochs_done,
        "step": progress.step,
        "sums": progress.sums.all_reduced().as_tensor(),
        "rng": ckpt.rng_state(),
        "train_config": run.config.to_dict(),
        "model_config": run.model_config.to_dict(),
        "best": progress.best,
    }


@dataclass
class Logs:
    """The run's logs: ``metrics.csv`` (one row per epoch, with TensorBoard on the main
    process), ``train_steps.csv`` (one row per step) and the progress bar."""

    epochs: MetricsLogger
    steps: MetricsLogger
    bar: tqdm


def open_logs(run: TrainingRun, progress: Progress) -> Logs:
    """The logs, cut back to where ``progress`` is (a resumed run rewrites what came after)."""
    run.output.mkdir(parents=True, exist_ok=True)
    dist = run.dist
    epochs = MetricsLogger(run.output, tensorboard=dist.is_main)
    steps = MetricsLogger(run.output, tensorboard=False, filename="train_steps.csv", key="step")
    if dist.is_main:
        epochs.truncate_after(progress.step // run.steps_per_epoch)
        steps.truncate_after(progress.step)
        params = sum(p.numel() for p in run.model.parameters())
        print(
            f"HPNet: {params / 1e6:.2f} M parameters; {len(run.train_set)} training and "
            f"{len(run.val_set)} validation scenes; {dist.world_size} process(es) on "
            f"{dist.device}; {run.steps_per_epoch} steps per epoch"
        )
    bar = tqdm(
        total=run.total_steps,
        initial=progress.step,
        disable=not dist.is_main,
        desc="train",
        dynamic_ncols=True,
    )
    return Logs(epochs=epochs, steps=steps, bar=bar)


def train_steps_of_epoch(
    run: TrainingRun,
    progress: Progress,
    epoch: int,
    resume_state: dict[str, Any] | None,
    logs: Logs,
    deadline: float,
) -> None:
    """The optimiser steps of epoch ``epoch`` (0-based) still to do: each step counted in
    ``progress``, logged, and checkpointed every ``checkpoint_every`` steps within the epoch.

    A resumed run skips the steps its checkpoint had done and restores the RNG states as they
    were when the checkpoint was written: before this epoch's loader started (a checkpoint at
    an epoch's end) or after (one within the epoch).
    """
    config = run.config
    run.sampler.set_epoch(epoch)
    run.augmented.set_epoch(epoch)
    skip = progress.step - epoch * run.steps_per_epoch
    loader = DataLoader(
        run.augmented,
        batch_size=config.batch_size,
        sampler=SkipSampler(run.sampler, skip * config.batch_size),
        num_workers=config.num_workers,
        collate_fn=collate_scenes,
    )
    if resume_state is not None and skip == 0:
        ckpt.set_rng_state(resume_state["rng"])
    batches = iter(loader)
    if resume_state is not None and skip > 0:
        ckpt.set_rng_state(resume_state["rng"])
    steps = train_epoch(
        run.net,
        batches,
        run.optimizer,
        run.scheduler,
        run.scaler,
        config,
        run.dist,
        logs.bar,
        deadline,
    )
    for values in stop_on_non_finite(steps, progress.step + 1, epoch + 1, run.last_path, logs.bar):
        progress.step += 1
        progress.sums.add(values)
        if run.dist.is_main:
            logs.steps.log(progress.step, {"epoch": epoch + 1, **values})
        within_epoch = progress.step % run.steps_per_epoch != 0
        every = config.checkpoint_every
        if every and progress.step % every == 0 and within_epoch:
            state = checkpoint_state(run, progress, epoch)
            if run.dist.is_main:
                ckpt.save_checkpoint(run.last_path, state)


def end_epoch(
    run: TrainingRun,
    progress: Progress,
    epoch: int,
    val_loader: DataLoader,
    logs: Logs,
    train_seconds: float,
) -> None:
    """Validate after epoch ``epoch`` (0-based), keep the best, write ``last.pt`` (and
    ``best.pt`` when it improved), log the epoch's row, and start the next epoch's sums."""
    sums = progress.sums.all_reduced()
    results = evaluate(run.model, val_loader, run.config, run.dist, with_baseline=False)["HPNet"]
    fde = results["minJointFDE"]
    improved = fde < progress.best["minJointFDE"]
    if improved:
        progress.best = {"minJointFDE": fde, "epoch": epoch + 1}
    state = checkpoint_state(run, progress, epoch + 1)
    progress.sums = RunningSums()
    if not run.dist.is_main:
        return
    ckpt.save_checkpoint(run.last_path, state)
    if improved:
        ckpt.save_checkpoint(run.output / "best.pt", state)
    means = sums.means()
    logs.epochs.log(
        epoch + 1,
        {
            "lr": run.scheduler.get_last_lr()[0],
            **means,
            **{f"val_{k}": v for k, v in results.items()},
            "train_seconds": train_seconds,
            "train_scenes_per_s": sums.steps * run.config.batch_size / max(train_seconds, 1e-9),
        },
    )
    best = progress.best
    logs.bar.write(
        f"epoch {epoch + 1}/{run.config.epochs}: loss {means['train_loss']:.4f}, "
        f"val minJointFDE {fde:.4f} (best {best['minJointFDE']:.4f} at epoch "
        f"{best['epoch']}), {train_seconds:.0f} s"
    )


def train(config: TrainConfig, args: argparse.Namespace, dist: DistInfo) -> int:
    """Train (or, with ``--resume``, continue) a run, then evaluate its best checkpoint
    beside the baseline (:func:`training.joint_eval.final_report`)."""
    run, resume_state = setup(config, args, dist)
    progress = resume(run, resume_state)
    distribute(run)
    logs = open_logs(run, progress)
    started = time.monotonic()
    deadline = started + config.time_budget_min * 60 if config.time_budget_min > 0 else math.inf
    val_loader = eval_loader(shard(run.val_set, dist), config)
    for epoch in range(progress.step // run.steps_per_epoch, config.epochs):
        epoch_started = time.monotonic()
        train_steps_of_epoch(run, progress, epoch, resume_state, logs, deadline)
        resume_state = None
        end_epoch(run, progress, epoch, val_loader, logs, time.monotonic() - epoch_started)
        if out_of_time(deadline):
            if dist.is_main:
                logs.bar.write(
                    f"time budget of {config.time_budget_min} min reached in "
                    f"epoch {epoch + 1}, at step {progress.step} of {run.total_steps}"
                )
            break
    logs.bar.close()
    logs.epochs.close()
    barrier()

    best_path = run.output / "best.pt"
    if best_path.exists():
        load_weights(run.model, best_path, ckpt.load_checkpoint(best_path))
    final_report(
        run.model,
        run.val_set,
        config,
        dist,
        {
            # the table names only a file that was written (else it shows the last weights)
            "checkpoint": str(best_path) if best_path.exists() else None,
            "best_epoch": progress.best["epoch"],
            "steps": progress.step,
            "wall_seconds": time.monotonic() - started,
            "model_config": run.model_config.to_dict(),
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
    flagged_output = given_fields(args, TrainConfig).get("output")
    if flagged_output is not None:
        output = Path(flagged_output)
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
