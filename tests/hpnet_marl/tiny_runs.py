"""The flags of MAPPO runs small enough for a test."""

from __future__ import annotations


def tiny_marl_args(*, total_frames: int = 20, hidden: int | None = 32) -> list[str]:
    """``training/marl.py`` flags of a run of a second or two: 2 agents, 12-step episodes, batches
    of 20 frames in minibatches of 10, one epoch each; ``hidden=None`` keeps the default width."""
    width = [] if hidden is None else ["--hidden", str(hidden)]
    return [
        *["--num-agents", "2", "--max-cycles", "12", "--total-frames", str(total_frames)],
        *width,
        *["--frames-per-batch", "20", "--minibatch-size", "10", "--epochs", "1"],
    ]
