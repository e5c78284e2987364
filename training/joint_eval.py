"""Evaluation and outputs of ``training/joint.py``: the joint metrics on a loader (beside the
constant-velocity baseline), the final table (printed and ``metrics_table.json``), the example
plots and the challenge submission.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from prediction.baselines import constant_velocity
from prediction.data import collate_scenes
from prediction.evaluation import MetricAccumulator, scene_metrics, summarize
from training.config import TrainConfig
from training.distributed import DistInfo, all_reduce_sum
from training.joint_data import eval_loader, scene_source, shard
from training.plots import plot_scene
from training.submission import cases_from_batch, last_observed_frames, write_submission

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

BASELINE = "constant velocity"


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
