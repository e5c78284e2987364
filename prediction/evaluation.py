"""Every metric of :mod:`prediction.metrics` for a model's (or baseline's) output on a scene batch.

Forecast outputs (:class:`prediction.HPNet`, :func:`prediction.baselines.constant_velocity`):
``trajectory [B, T, K, N, F, 2]`` metres in the scene frame, one forecast per history step, and
``logits`` ``[B, T, K]`` (joint, one score per scene and mode) or ``[B, T, N, K]`` (marginal).

The **scored agents** of history step ``t`` are those with ``predict & ~interest & mask``, observed
at frame ``t`` and with a valid target over all ``F`` frames ``t+1 .. t+F`` (the official
definition: ``track_to_predict``, fully observed, the ``interesting_agent`` excluded).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping

import torch
from tensordict import TensorDict
from torch import Tensor
from tqdm import tqdm

from prediction import metrics

JOINT_METRICS: tuple[str, ...] = (
    "min_joint_ade",
    "min_joint_fde",
    "min_joint_mr",
    "cross_collision_rate",
    "consistent_min_joint_mr",
    "min_ade",
    "min_fde",
    "miss_rate",
    "brier_min_fde",
)
"""The keys of :func:`joint_metrics`, in order; :func:`evaluate` adds ``"stability"``."""

QUALITY_METRICS: tuple[str, ...] = (
    "mode_spread",
    "top_probability",
    "top_accuracy",
    "calibration_error",
)
"""The keys :func:`summarize` gives for :func:`forecast_quality`: mode spread (metres), mean
top-mode probability, top-mode accuracy and expected calibration error (joint logits only; NaN
for marginal ones)."""

_GAP_PREFIX = "_calibration_gap_"
"""Per-scene entries from which :func:`summarize` sums the expected calibration error."""


def _check_output(trajectory: Tensor, logits: Tensor, batch: TensorDict) -> tuple[int, int]:
    """Validate the output shapes against the batch; return ``(T, K)``."""
    mask = batch["agent", "mask"]
    b, n = mask.shape
    if trajectory.ndim != 6 or trajectory.shape[0] != b or trajectory.shape[3] != n:
        raise ValueError(
            f"trajectory: expected shape [B, T, K, N, F, 2] with B, N = {b}, {n} of the batch, "
            f"got {list(trajectory.shape)}"
        )
    _, t, k, _, _, _ = trajectory.shape
    if logits.shape not in ((b, t, k), (b, t, n, k)):
        raise ValueError(
            f"logits: expected shape [B, T, K] = {[b, t, k]} or [B, T, N, K] = {[b, t, n, k]}, "
            f"got {list(logits.shape)}"
        )
    return t, k


def _history_step(step: int, steps: int) -> int:
    if not -steps <= step < steps:
        raise ValueError(f"step: expected a history step in [{-steps}, {steps}), got {step}")
    return step % steps


def scored_agents(batch: TensorDict, step: int) -> Tensor:
    """The agents scored at history step ``step`` (``0 .. T-1``): ``[B, N]`` bool.

    ``predict & ~interest & mask``, observed at frame ``step`` and with every target frame of
    that step valid.
    """
    agent = batch["agent"]
    if "target_valid" not in agent:
        raise ValueError("batch: has no ('agent', 'target_valid'); metrics need ground truth")
    return (
        agent["predict"]
        & ~agent["interest"]
        & agent["mask"]
        & agent["valid"][:, :, step]
        & agent["target_valid"][:, :, step].all(-1)
    )


def joint_metrics(
    trajectory: Tensor, logits: Tensor, batch: TensorDict, step: int = -1
) -> dict[str, Tensor]:
    """Every metric of :data:`JOINT_METRICS` per scene for the forecast made at one history step.

    The ground truth is ``batch["agent", "target"][:, :, step]``; the miss-rate frame uses the
    logged heading and speed (norm of the velocity) at the last target frame ``step + F``; the
    collision headings start from the logged position and heading at frame ``step``. Brier-minFDE
    uses ``softmax(logits)`` of that step (scene-level with joint logits, per agent with
    marginal logits).

    Args:
        trajectory: ``[B, T, K, N, F, 2]`` metres, scene frame.
        logits: ``[B, T, K]`` or ``[B, T, N, K]``.
        batch: the scene batch with targets (:mod:`prediction.batch`).
        step: history step, ``-T .. T-1`` (default: the last).

    Returns:
        name -> ``[B]`` (metres or fractions, see :mod:`prediction.metrics`); NaN for a scene
        without scored agents at that step.
    """
    steps, _ = _check_output(trajectory, logits, batch)
    t = _history_step(step, steps)
    agent = batch["agent"]
    mask = scored_agents(batch, t)
    pred = trajectory[:, t]
    gt = agent["target"][:, :, t]
    if pred.shape[-2] != gt.shape[-2]:
        raise ValueError(
            f"trajectory: {pred.shape[-2]} future frames, the target has {gt.shape[-2]}"
        )
    last = t + gt.shape[-2]
    if last >= agent["valid"].shape[-1]:
        raise ValueError(
            f"batch: frame {last} (the last target of step {t}) is not in the "
            f"batch's {agent['valid'].shape[-1]} frames"
        )
    gt_heading = agent["heading"][:, :, last]
    gt_speed = torch.linalg.vector_norm(agent["velocity"][:, :, last], dim=-1)
    length, width = agent["length"], agent["width"]
    start = {
        "start_position": agent["position"][:, :, t],
        "start_heading": agent["heading"][:, :, t],
    }
    probs = torch.softmax(logits[:, t].to(pred.dtype), dim=-1)
    return {
        "min_joint_ade": metrics.min_joint_ade(pred, gt, mask),
        "min_joint_fde": metrics.min_joint_fde(pred, gt, mask),
        "min_joint_mr": metrics.min_joint_mr(pred, gt, gt_heading, gt_speed, mask),
        "cross_collision_rate": metrics.cross_collision_rate(pred, length, width, mask, **start),
        "consistent_min_joint_mr": metrics.consistent_min_joint_mr(
            pred, gt, gt_heading, gt_speed, length, width, mask, **start
        ),
        "min_ade": metrics.min_ade(pred, gt, mask),
        "min_fde": metrics.min_fde(pred, gt, mask),
        "miss_rate": metrics.miss_rate(pred, gt, mask),
        "brier_min_fde": metrics.brier_min_fde(pred, gt, probs, mask),
    }


def forecast_quality(
    trajectory: Tensor, logits: Tensor, batch: TensorDict, step: int = -1
) -> dict[str, Tensor]:
    """Per-scene mode spread and score calibration of the forecast made at one history step.

    ``mode_spread`` is :func:`prediction.metrics.mode_spread` over the scored agents;
    ``top_probability`` and ``top_accuracy`` are the columns of
    :func:`prediction.metrics.top_mode_calibration` (joint logits; NaN with marginal ones). The
    entries ``_calibration_gap_<b>`` hold ``correct - confidence`` for a scene whose top
    probability falls in bin ``b`` of :data:`prediction.metrics.CALIBRATION_BINS` and 0 for the
    others: the mean of one over all scenes is that bin's share of the expected calibration
    error, so the error survives averaging (and summing over processes); :func:`summarize`
    turns them into ``calibration_error``.

    Args:
        trajectory, logits, batch, step: as :func:`joint_metrics`.

    Returns:
        name -> ``[B]``; NaN for a scene without scored agents.
    """
    steps, _ = _check_output(trajectory, logits, batch)
    t = _history_step(step, steps)
    mask = scored_agents(batch, t)
    pred = trajectory[:, t]
    values = {"mode_spread": metrics.mode_spread(pred, mask)}
    nan = torch.full_like(values["mode_spread"], math.nan)
    if logits.ndim != 3:  # marginal scores: no scene-level mode to calibrate
        values.update(top_probability=nan, top_accuracy=nan)
        return values
    probs = torch.softmax(logits[:, t].to(pred.dtype), dim=-1)
    gt = batch["agent", "target"][:, :, t]
    calibration = metrics.top_mode_calibration(pred, gt, probs, mask)
    confidence, correct = calibration.unbind(-1)
    values.update(top_probability=confidence, top_accuracy=correct)
    scored = ~confidence.isnan()
    bins = metrics.calibration_bins(confidence.nan_to_num(0.0))
    for b in range(metrics.CALIBRATION_BINS):
        gap = torch.where(bins == b, correct - confidence, torch.zeros_like(confidence))
        values[f"{_GAP_PREFIX}{b}"] = torch.where(scored, gap, nan)
    return values


def scene_metrics(
    trajectory: Tensor, logits: Tensor, batch: TensorDict, step: int = -1
) -> dict[str, Tensor]:
    """:func:`joint_metrics`, ``stability`` (:func:`stability`) and :func:`forecast_quality`
    per scene: what :class:`MetricAccumulator` sums and :func:`summarize` finishes."""
    values = joint_metrics(trajectory, logits, batch, step)
    values["stability"] = stability(trajectory, batch)
    values.update(forecast_quality(trajectory, logits, batch, step))
    return values


def summarize(means: Mapping[str, float]) -> dict[str, float]:
    """Mean values of :func:`scene_metrics` -> the reported figures: the calibration-gap
    entries summed into ``calibration_error`` (NaN when there were none)."""
    out = {name: value for name, value in means.items() if not name.startswith(_GAP_PREFIX)}
    gaps = [value for name, value in means.items() if name.startswith(_GAP_PREFIX)]
    finite = [value for value in gaps if not math.isnan(value)]
    out["calibration_error"] = sum(abs(v) for v in finite) if finite else math.nan
    return out


def stability(trajectory: Tensor, batch: TensorDict) -> Tensor:
    """Per scene, the mean of :func:`prediction.metrics.prediction_stability` over successive
    history steps ``(t - 1, t)``, ``t = 1 .. T-1``.

    The agents compared at ``(t - 1, t)`` are ``predict & ~interest & mask`` observed at both
    frames (no ground truth is needed). Pairs without such an agent are left out of the mean.

    Args:
        trajectory: ``[B, T, K, N, F, 2]`` metres, scene frame.
        batch: the scene batch (:mod:`prediction.batch`).

    Returns:
        ``[B]`` metres (summed ADE of the matched modes); NaN for a scene with no comparable pair.
    """
    agent = batch["agent"]
    mask = agent["mask"]
    if (
        trajectory.ndim != 6
        or trajectory.shape[0] != mask.shape[0]
        or trajectory.shape[3] != (mask.shape[1])
    ):
        raise ValueError(
            f"trajectory: expected shape [B, T, K, N, F, 2] with B, N = "
            f"{list(mask.shape)} of the batch, got {list(trajectory.shape)}"
        )
    steps = trajectory.shape[1]
    base = agent["predict"] & ~agent["interest"] & mask
    valid = agent["valid"]
    per_pair = [
        metrics.prediction_stability(
            trajectory[:, t - 1], trajectory[:, t], base & valid[:, :, t - 1] & valid[:, :, t]
        )
        for t in range(1, steps)
    ]
    if not per_pair:
        return torch.full((mask.shape[0],), torch.nan, dtype=trajectory.dtype)
    return torch.stack(per_pair, dim=-1).nanmean(-1)


class MetricAccumulator:
    """Sums per-scene metric values over batches and returns their means.

    NaN values (scenes without scored agents) are skipped: each metric has its own count. For
    distributed evaluation give ``reduce``, a callable that receives a float64 tensor ``[2, M]``
    (row 0 the sums, row 1 the counts of the ``M`` metrics in sorted-name order) and returns it
    summed over processes, e.g. ``lambda t: (torch.distributed.all_reduce(t), t)[1]``, and
    ``device``, where that tensor is made (the process group's device: CUDA for NCCL). Every
    process must then have updated the same metric names.
    """

    def __init__(
        self,
        reduce: Callable[[Tensor], Tensor] | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        self.reduce = reduce
        self.device = torch.device(device)
        self._sums: dict[str, float] = {}
        self._counts: dict[str, float] = {}

    def update(self, values: Mapping[str, Tensor]) -> None:
        """Add the per-scene values ``name -> [B]`` of one batch."""
        for name, value in values.items():
            flat = value.detach().reshape(-1).double().cpu()
            finite = flat[~torch.isnan(flat)]
            self._sums[name] = self._sums.get(name, 0.0) + float(finite.sum())
            self._counts[name] = self._counts.get(name, 0.0) + float(finite.numel())

    def compute(self) -> dict[str, float]:
        """name -> mean over every non-NaN scene seen (NaN if none); calls ``reduce`` first."""
        names = sorted(self._sums)
        totals = torch.tensor(
            [[self._sums[n] for n in names], [self._counts[n] for n in names]],
            dtype=torch.float64,
            device=self.device,
        ).reshape(2, len(names))
        if self.reduce is not None:
            totals = self.reduce(totals)
        totals = totals.cpu()
        return {
            name: float(totals[0, i] / totals[1, i]) if totals[1, i] > 0 else float("nan")
            for i, name in enumerate(names)
        }

    def reset(self) -> None:
        """Forget every value."""
        self._sums.clear()
        self._counts.clear()


def evaluate(
    forecast: Callable[[TensorDict], TensorDict],
    batches: Iterable[TensorDict],
    *,
    step: int = -1,
    reduce: Callable[[Tensor], Tensor] | None = None,
    device: torch.device | str = "cpu",
    progress: bool = True,
) -> dict[str, float]:
    """Mean metrics of a forecaster over scene batches (with targets).

    Args:
        forecast: batch -> TensorDict with ``"trajectory"`` and ``"logits"`` (the model, or
            :func:`prediction.baselines.constant_velocity`); called under ``torch.no_grad``.
        batches: scene batches (:mod:`prediction.batch`), e.g. a DataLoader.
        step: the history step scored by :func:`joint_metrics`.
        reduce, device: passed to :class:`MetricAccumulator` (distributed evaluation).
        progress: show a tqdm progress bar.

    Returns:
        :data:`JOINT_METRICS`, ``"stability"`` (:func:`stability`) and
        :data:`QUALITY_METRICS` -> mean over the scenes that have scored agents (see
        :func:`summarize`).
    """
    accumulator = MetricAccumulator(reduce, device)
    with torch.no_grad():
        for batch in tqdm(batches, desc="evaluate", unit="batch", disable=not progress):
            out = forecast(batch)
            accumulator.update(scene_metrics(out["trajectory"], out["logits"], batch, step))
    return summarize(accumulator.compute())
