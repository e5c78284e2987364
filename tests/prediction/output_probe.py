"""The output probe that pins a model's forward pass to figures recorded from it earlier."""

from __future__ import annotations

import torch
from tensordict import TensorDict


def assert_output_probe(
    out: TensorDict,
    *,
    logits: list[float],
    trajectory: list[list[float]],
    proposal: list[list[float]],
) -> None:
    """Compare three slices of an :class:`prediction.HPNet` output with recorded values.

    Args:
        out: the model's output for the tests' fixed ``batch``.
        logits: ``[K]``, scene 1's mode logits at the last step.
        trajectory: ``[A, 2]`` metres, scene 1's refined trajectories at the last step, mode 0,
            last future frame (padded agents are zeros).
        proposal: ``[4, 2]`` metres, scene 0's proposal of agent 4, mode 3, the first four
            future frames, at step 14.
    """
    # 1e-5: float rounding of other kernels (the compiled layer norm and attention of
    # prediction.native) moves logits of about 3 by a few 1e-6; a changed model moves them far
    # more
    torch.testing.assert_close(out["logits"][1, -1], torch.tensor(logits), atol=1e-5, rtol=0)
    torch.testing.assert_close(
        out["trajectory"][1, -1, 0, :, -1], torch.tensor(trajectory), atol=1e-5, rtol=0
    )
    torch.testing.assert_close(
        out["proposal"][0, 4, 3, :4, 14], torch.tensor(proposal), atol=1e-5, rtol=0
    )
