"""PNG plots of forecast scenes: lanes, histories, ground truth, the K joint modes by probability.

Rendered headless (a matplotlib ``Figure`` without pyplot, so no GUI backend is touched).
Everything is drawn in the scene frame (:mod:`prediction.batch`), metres.
"""

from __future__ import annotations

from pathlib import Path

import torch
from matplotlib.figure import Figure
from tensordict import TensorDict

from prediction.batch import HISTORY_STEPS

MODE_COLOURS = ("tab:red", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive")


def plot_scene(
    sample: TensorDict,
    trajectory: torch.Tensor,
    probs: torch.Tensor,
    path: str | Path,
    *,
    title: str = "",
) -> Path:
    """Save :func:`scene_figure` of the arguments as a PNG at ``path``; return ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scene_figure(sample, trajectory, probs, title=title).savefig(path)
    return path


def scene_figure(
    sample: TensorDict, trajectory: torch.Tensor, probs: torch.Tensor, *, title: str = ""
) -> Figure:
    """Draw one scene's forecast from the last history step.

    Args:
        sample: one scene of a batch (``batch_size=[]``, keys of :mod:`prediction.batch`).
        trajectory: ``[K, N, F, 2]`` scene-frame joint modes, metres.
        probs: ``[K]`` mode probabilities; a mode's line opacity is its probability relative to
            the most likely mode's (at least 0.15), and the legend gives the values.
        title: the figure title (default: scenario and case id).

    Lanes are grey centerlines, histories black, the ground truth (when the sample has targets)
    green dashed; forecasts are drawn for the real agents observed at the last history step.
    """
    steps = min(HISTORY_STEPS, int(sample["agent", "valid"].shape[-1]))
    figure = Figure(figsize=(7, 7), dpi=110)
    axes = figure.subplots()
    lane_mask = sample["lane", "mask"].cpu()
    for points in sample["lane", "points"].cpu()[lane_mask]:
        axes.plot(points[:, 0], points[:, 1], color="0.75", linewidth=1.0, zorder=1)
    agent_mask = sample["agent", "mask"].cpu()
    valid = sample["agent", "valid"].cpu()
    position = sample["agent", "position"].cpu()
    present = agent_mask & valid[:, steps - 1]
    trajectory = trajectory.detach().float().cpu()
    probs = probs.detach().float().cpu()
    alpha = (probs / probs.max().clamp_min(1e-9)).clamp(0.15, 1.0)
    shown = torch.nonzero(present).flatten().tolist()
    for n in shown:
        history = position[n, :steps][valid[n, :steps]]
        axes.plot(history[:, 0], history[:, 1], color="black", linewidth=1.5, zorder=3)
        for k in range(trajectory.shape[0]):
            colour = MODE_COLOURS[k % len(MODE_COLOURS)]
            line = torch.cat([position[n, steps - 1 : steps], trajectory[k, n]])
            label = f"mode {k + 1}: p={probs[k]:.2f}" if n == shown[0] else None
            axes.plot(
                line[:, 0],
                line[:, 1],
                color=colour,
                alpha=float(alpha[k]),
                linewidth=1.2,
                zorder=2,
                label=label,
            )
        if "target" in sample["agent"]:
            target_valid = sample["agent", "target_valid"].cpu()[n, steps - 1]
            target = sample["agent", "target"].cpu()[n, steps - 1][target_valid]
            axes.plot(
                target[:, 0],
                target[:, 1],
                color="tab:green",
                linestyle="--",
                linewidth=1.5,
                zorder=4,
            )
    extent = torch.cat(
        [position[present, :steps].reshape(-1, 2), trajectory[:, present].reshape(-1, 2)]
    )
    if len(extent):
        low, high = extent.min(0).values - 10.0, extent.max(0).values + 10.0
        centre, half = (low + high) / 2, float((high - low).max()) / 2
        axes.set_xlim(float(centre[0]) - half, float(centre[0]) + half)
        axes.set_ylim(float(centre[1]) - half, float(centre[1]) + half)
    axes.set_aspect("equal")
    axes.set_xlabel("x (m, scene frame)")
    axes.set_ylabel("y (m, scene frame)")
    axes.set_title(title or f"{sample['scenario']} case {int(sample['case_id'])}")
    axes.legend(loc="upper right", fontsize=7)
    return figure
