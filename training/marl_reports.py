"""Reports over MAPPO runs' CSVs (:mod:`training.mappo`): the summary table over seeds, with a
Welch t-test of each forecast setting against ``off``, and the learning curves.

Only the ``frames`` and :data:`SUMMARY_KEYS` columns are read, so CSVs of every version of the
trainer (those before the PPO health columns included) are read alike.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from training.significance import welch_t_test

SUMMARY_KEYS = ("episode_return", "collision_rate", "goal_rate", "offroad_rate")
BASELINE = "off"
"""The setting the others are tested against."""


def read_runs(csv_paths: Sequence[str | Path]) -> dict[str, list[dict[str, np.ndarray]]]:
    """The CSVs grouped by forecasts setting (the ``<setting>`` of ``marl_<setting>_seed<s>``),
    each run as ``column -> [batches]`` float arrays (NaN where a batch had no value)."""
    runs: dict[str, list[dict[str, np.ndarray]]] = {}
    for path in csv_paths:
        with open(path, encoding="utf-8") as handle:
            rows = list(csv.DictReader(handle))
        columns = {
            key: np.array([float(r[key]) if r[key] not in ("", "nan") else np.nan for r in rows])
            for key in ("frames", *SUMMARY_KEYS)
        }
        runs.setdefault(Path(path).stem.split("_")[1], []).append(columns)
    return runs


def per_seed_means(
    csv_paths: Sequence[str | Path], batches: int, from_start: bool = False
) -> dict[str, dict[str, np.ndarray]]:
    """Per setting and :data:`SUMMARY_KEYS` column, each run's mean over its last ``batches``
    batches (its first ``batches`` with ``from_start``), NaN batches skipped: ``[runs]``."""
    part = slice(None, batches) if from_start else slice(-batches, None)
    return {
        setting: {
            key: np.array([np.nanmean(run[key][part]) for run in runs]) for key in SUMMARY_KEYS
        }
        for setting, runs in read_runs(csv_paths).items()
    }


def summarise(
    csv_paths: Sequence[str | Path], batches: int, from_start: bool = False
) -> dict[str, dict[str, tuple]]:
    """Per setting and :data:`SUMMARY_KEYS` column: ``(mean, std, seeds)`` over the runs of
    :func:`per_seed_means` (std with ``ddof=0``)."""
    return {
        setting: {key: (float(v.mean()), float(v.std()), len(v)) for key, v in means.items()}
        for setting, means in per_seed_means(csv_paths, batches, from_start).items()
    }


def short_runs(csv_paths: Sequence[str | Path]) -> tuple[list[tuple[Path, int]], int]:
    """The runs with fewer batches than the longest of ``csv_paths`` (a run still going, or
    stopped early), as ``(path, batches)``, and the longest run's batch count."""
    counts = []
    for path in csv_paths:
        with open(path, encoding="utf-8") as handle:
            counts.append((Path(path), sum(1 for _ in csv.DictReader(handle))))
    longest = max((n for _, n in counts), default=0)
    return [(path, n) for path, n in counts if n < longest], longest


def short_run_notes(csv_paths: Sequence[str | Path], consequence: str) -> list[str]:
    """One ``note:`` line per run of :func:`short_runs`, ending with ``consequence``."""
    short, longest = short_runs(csv_paths)
    return [
        f"note: {path} has {n} batches, the longest run {longest}: {consequence}"
        for path, n in short
    ]


def summary_table(csv_paths: Sequence[str | Path], batches: int, from_start: bool = False) -> str:
    """:func:`summarise` as a markdown table, mean ± std over the seeds; then, where there are
    ``off`` runs, a row per other setting with the two-sided Welch t-test of its per-seed means
    against ``off``'s (:func:`training.significance.welch_t_test`): ``t``, the Welch-Satterthwaite
    degrees of freedom and ``p``; then a ``note:`` line for each run shorter than the longest
    (:func:`short_runs`), whose last batches come from earlier in training."""
    means = per_seed_means(csv_paths, batches, from_start)
    lines = [
        "| forecasts | seeds | " + " | ".join(k.replace("_", " ") for k in SUMMARY_KEYS) + " |",
        "|---|---|" + "---|" * len(SUMMARY_KEYS),
    ]
    for setting, stats in summarise(csv_paths, batches, from_start).items():
        seeds = next(iter(stats.values()))[2]
        cells = [f"{m:.2f} ± {sd:.2f}" for m, sd, _ in stats.values()]
        lines.append(f"| {setting} | {seeds} | " + " | ".join(cells) + " |")
    if BASELINE in means:
        base = means[BASELINE]
        for setting, values in means.items():
            if setting == BASELINE:
                continue
            tests = [welch_t_test(values[key], base[key]) for key in SUMMARY_KEYS]
            cells = [f"t {w.t:.2f}, df {w.df:.1f}, p {w.p:.3f}" for w in tests]
            seeds = f"{len(values[SUMMARY_KEYS[0]])} vs {len(base[SUMMARY_KEYS[0]])}"
            lines.append(
                f"| {setting} vs {BASELINE} (Welch) | {seeds} | " + " | ".join(cells) + " |"
            )
    consequence = "its batches are averaged as they are, from earlier in training"
    return "\n".join(lines + short_run_notes(csv_paths, consequence))


def plot_runs(csv_paths: Sequence[str | Path], png: str | Path, smooth: int = 3) -> None:
    """Episode return and the collision, goal and off-road rates against environment steps: per
    forecasts setting the mean over its runs (line) and mean ± the standard deviation over them
    (band; rates not below 0), each run first smoothed by a moving mean over ``smooth``
    batches."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SUMMARY_KEYS), figsize=(18, 4))
    for i, (setting, runs) in enumerate(read_runs(csv_paths).items()):
        length = min(len(run["frames"]) for run in runs)
        frames = runs[0]["frames"][:length]
        for ax, key in zip(axes, SUMMARY_KEYS, strict=True):
            curves = np.stack([_moving_mean(run[key][:length], smooth) for run in runs])
            mean, std = np.nanmean(curves, 0), np.nanstd(curves, 0)
            ax.plot(frames, mean, color=f"C{i}", label=f"{setting} ({len(runs)} runs)")
            low = mean - std if key == "episode_return" else np.maximum(mean - std, 0.0)
            ax.fill_between(frames, low, mean + std, color=f"C{i}", alpha=0.2)
            ax.set_xlabel("environment steps")
            ax.set_title(key.replace("_", " "))
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)


def _moving_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean of ``[N]`` values over up to ``window`` entries, NaNs skipped."""
    out = np.full(len(values), np.nan)
    for i in range(len(values)):
        part = values[max(0, i - window + 1) : i + 1]
        if np.isfinite(part).any():
            out[i] = np.nanmean(part)
    return out
