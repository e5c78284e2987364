"""Trajectory forecasting metrics: pure functions on torch tensors, one value per scene.

Every function takes predictions of ``K`` modes for the ``N`` (padded) agents of ``B`` scenes over
``F`` future frames and a boolean ``mask [B, N]`` of the agents to score, and returns a ``[B]``
tensor in the dtype of ``pred`` (float32 and float64 both work). Callers average over scenes,
e.g. with :class:`prediction.evaluation.MetricAccumulator`. A scene with no scored agent gives
NaN, so callers can filter it (``torch.nanmean`` or the accumulator skip it). Values of unscored
agents (padding) are never read, so they may hold anything, NaN included. A NaN or inf prediction
of a scored agent is never a hit: its errors are ``inf``, it is missed, and its mode collides.

Positions are metres in any common frame (the scene frame of :mod:`prediction.batch`); speeds are
m/s; headings radians, counter-clockwise from the x axis.

Joint metrics (the INTERACTION multi-agent track, ``K`` joint modes: mode ``k`` of every agent
belongs to the same joint future):

- :func:`min_joint_ade`, :func:`min_joint_fde`: the minimum over modes of the error averaged over
  the scored agents (and frames).
- :func:`min_joint_mr`: the minimum over modes of the fraction of scored agents missed at the last
  frame, with the official heading-frame thresholds (:func:`miss_thresholds`).
- :func:`cross_collision_rate`: the fraction of modes in which two scored agents collide, vehicles
  drawn as circles (:func:`mode_collisions`).
- :func:`consistent_min_joint_mr`: :func:`min_joint_mr` over the non-colliding modes only, 1 when
  every mode collides (the challenge's ranking metric).

Marginal metrics (each agent picks its own best mode): :func:`min_ade`, :func:`min_fde`,
:func:`miss_rate`, :func:`brier_min_fde`.

Stability (the HPNet paper's ablation): :func:`prediction_stability`.

Mode diversity and score calibration: :func:`mode_spread` (mean pairwise endpoint distance of the
modes), :func:`top_mode_calibration` (top-mode probability and whether that mode is the one
minJointFDE picks) and :func:`expected_calibration_error` over many scenes.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor

LATERAL_MISS_THRESHOLD = 1.0
"""Metres: an endpoint further than this across the ground-truth heading is missed."""

LONGITUDINAL_MISS_LOW, LONGITUDINAL_MISS_HIGH = 1.0, 2.0
"""Metres: the longitudinal miss threshold below :data:`MISS_SPEED_LOW` and above
:data:`MISS_SPEED_HIGH`; linear in the speed between."""

MISS_SPEED_LOW, MISS_SPEED_HIGH = 1.4, 11.0
"""m/s: the ground-truth speeds at which the longitudinal threshold starts and stops rising."""

MARGINAL_MISS_THRESHOLD = 2.0
"""Metres: endpoint distance above which a marginal prediction is missed."""

COLLISION_DIVISOR = math.sqrt(3.8)
"""Two circles of vehicles of widths ``w1, w2`` collide when their centres are closer than
``(w1 + w2) / COLLISION_DIVISOR``."""

MAX_CIRCLES = 5
STATIONARY_STEP = 0.05
"""Metres: a predicted step shorter than this keeps the previous heading (0.5 m/s at 10 Hz)."""


CALIBRATION_BINS = 10
"""Equal-width confidence bins of :func:`expected_calibration_error`."""


def _check_pred_mask(pred: Tensor, mask: Tensor) -> tuple[int, int, int, int]:
    """Validate ``pred [B, K, N, F, 2]`` and ``mask [B, N]``; return ``(B, K, N, F)``."""
    if pred.ndim != 5 or pred.shape[-1] != 2:
        raise ValueError(f"pred: expected shape [B, K, N, F, 2], got {list(pred.shape)}")
    b, k, n, f, _ = pred.shape
    if mask.shape != (b, n) or mask.dtype != torch.bool:
        raise ValueError(
            f"mask: expected a bool tensor of shape [B, N] = {[b, n]}, "
            f"got {mask.dtype} {list(mask.shape)}"
        )
    return b, k, n, f


def _check_gt(pred: Tensor, gt: Tensor, mask: Tensor) -> None:
    """Validate ``pred [B, K, N, F, 2]``, ``gt [B, N, F, 2]`` and ``mask [B, N]``."""
    b, _, n, f = _check_pred_mask(pred, mask)
    if gt.shape != (b, n, f, 2):
        raise ValueError(f"gt: expected shape [B, N, F, 2] = {[b, n, f, 2]}, got {list(gt.shape)}")


def _check_per_agent(name: str, value: Tensor, mask: Tensor) -> None:
    if value.shape != mask.shape:
        raise ValueError(
            f"{name}: expected shape [B, N] = {list(mask.shape)}, got {list(value.shape)}"
        )


def _masked_agent_mean(values: Tensor, mask: Tensor) -> Tensor:
    """Mean over the last (agent) dim of the scored agents.

    Args:
        values: ``[B, ..., N]``.
        mask: ``[B, N]`` bool.

    Returns:
        ``[B, ...]``; NaN where a scene has no scored agent.
    """
    shape = (mask.shape[0],) + (1,) * (values.ndim - 2) + (mask.shape[1],)
    m = mask.reshape(shape)
    total = torch.where(m, values, torch.zeros((), dtype=values.dtype)).sum(-1)
    count = m.sum(-1).to(values.dtype)
    return torch.where(count > 0, total / count.clamp(min=1), torch.full_like(total, math.nan))


def _as_miss(errors: Tensor) -> Tensor:
    """``errors`` with every non-finite value (a NaN or inf prediction) made ``inf``: such a
    prediction is as far off as can be, never a hit."""
    return torch.where(torch.isfinite(errors), errors, torch.full_like(errors, math.inf))


def _errors(pred: Tensor, gt: Tensor) -> Tensor:
    """L2 errors ``[B, K, N, F]``, metres, of ``pred [B, K, N, F, 2]`` to ``gt [B, N, F, 2]``
    (``inf`` where the prediction is not finite)."""
    return _as_miss(torch.linalg.vector_norm(pred - gt.unsqueeze(1).to(pred.dtype), dim=-1))


def min_joint_ade(pred: Tensor, gt: Tensor, mask: Tensor) -> Tensor:
    """minJointADE: min over modes of the L2 error averaged over scored agents and frames.

    Args:
        pred: ``[B, K, N, F, 2]`` predicted positions, metres.
        gt: ``[B, N, F, 2]`` ground-truth positions, metres.
        mask: ``[B, N]`` bool, the scored agents.

    Returns:
        ``[B]`` metres; NaN for a scene with no scored agent.
    """
    _check_gt(pred, gt, mask)
    per_mode = _masked_agent_mean(_errors(pred, gt).mean(-1), mask)  # [B, K]
    return per_mode.min(-1).values


def min_joint_fde(pred: Tensor, gt: Tensor, mask: Tensor) -> Tensor:
    """minJointFDE: min over modes of the last-frame L2 error averaged over scored agents.

    Args and returns as :func:`min_joint_ade`.
    """
    _check_gt(pred, gt, mask)
    per_mode = _masked_agent_mean(_errors(pred[..., -1:, :], gt[..., -1:, :])[..., 0], mask)
    return per_mode.min(-1).values


def miss_thresholds(speed: Tensor) -> tuple[Tensor, Tensor]:
    """The official INTERACTION miss thresholds for ground-truth speeds.

    Args:
        speed: ``[...]`` ground-truth speed at the last frame, m/s.

    Returns:
        ``(lateral, longitudinal)``, each ``[...]`` metres: lateral 1 m; longitudinal 1 m below
        1.4 m/s, 2 m above 11 m/s, linear in the speed between (1.5 m at 6.2 m/s).
    """
    fraction = ((speed - MISS_SPEED_LOW) / (MISS_SPEED_HIGH - MISS_SPEED_LOW)).clamp(0.0, 1.0)
    rise = LONGITUDINAL_MISS_HIGH - LONGITUDINAL_MISS_LOW
    longitudinal = LONGITUDINAL_MISS_LOW + rise * fraction
    return torch.full_like(longitudinal, LATERAL_MISS_THRESHOLD), longitudinal


def _joint_miss_fraction(
    pred: Tensor, gt: Tensor, gt_heading: Tensor, gt_speed: Tensor, mask: Tensor
) -> Tensor:
    """Per mode, the fraction of scored agents missed at the last frame: ``[B, K]``."""
    _check_gt(pred, gt, mask)
    _check_per_agent("gt_heading", gt_heading, mask)
    _check_per_agent("gt_speed", gt_speed, mask)
    heading = gt_heading.to(pred.dtype)
    cos, sin = torch.cos(heading).unsqueeze(1), torch.sin(heading).unsqueeze(1)  # [B, 1, N]
    delta = pred[..., -1, :] - gt[..., -1, :].unsqueeze(1).to(pred.dtype)  # [B, K, N, 2]
    longitudinal = delta[..., 0] * cos + delta[..., 1] * sin
    lateral = -delta[..., 0] * sin + delta[..., 1] * cos
    lat_max, lon_max = miss_thresholds(gt_speed.to(pred.dtype))
    missed = (lateral.abs() > lat_max.unsqueeze(1)) | (longitudinal.abs() > lon_max.unsqueeze(1))
    missed |= ~torch.isfinite(delta).all(-1)  # a NaN / inf endpoint is a miss
    return _masked_agent_mean(missed.to(pred.dtype), mask)


def min_joint_mr(
    pred: Tensor, gt: Tensor, gt_heading: Tensor, gt_speed: Tensor, mask: Tensor
) -> Tensor:
    """minJointMR: min over modes of the fraction of scored agents missed at the last frame.

    An agent is missed in a mode when its last predicted position is further from the last
    ground-truth position than the thresholds of :func:`miss_thresholds`, measured in the frame
    of the ground-truth heading at that last frame: ``|lateral| > 1 m`` or ``|longitudinal| >``
    the speed-dependent threshold.

    Args:
        pred: ``[B, K, N, F, 2]`` predicted positions, metres.
        gt: ``[B, N, F, 2]`` ground-truth positions, metres.
        gt_heading: ``[B, N]`` ground-truth heading at the last frame, radians.
        gt_speed: ``[B, N]`` ground-truth speed at the last frame, m/s.
        mask: ``[B, N]`` bool, the scored agents.

    Returns:
        ``[B]`` fraction in [0, 1]; NaN for a scene with no scored agent.
    """
    return _joint_miss_fraction(pred, gt, gt_heading, gt_speed, mask).min(-1).values


def travel_heading(
    pred: Tensor,
    start_position: Tensor | None = None,
    start_heading: Tensor | None = None,
    min_step: float = STATIONARY_STEP,
) -> Tensor:
    """Headings of predicted trajectories from their direction of travel.

    The heading at frame ``f`` is the direction of the step from frame ``f - 1`` to ``f`` (from
    ``start_position`` for ``f = 0``; without it, frame 0 takes the direction of the first step).
    A step shorter than ``min_step`` keeps the last heading; before the first such step the
    heading is ``start_heading`` or, without it, the direction of the first long enough step
    (0 if there is none).

    Args:
        pred: ``[B, K, N, F, 2]`` predicted positions, metres.
        start_position: ``[B, N, 2]`` positions at the prediction time (frame ``-1``), or None.
        start_heading: ``[B, N]`` headings at the prediction time, radians, or None.
        min_step: metres.

    Returns:
        ``[B, K, N, F]`` radians in (-pi, pi].
    """
    b, k, n, f, _ = pred.shape
    if start_position is not None:
        first = start_position.to(pred.dtype)[:, None, :, None, :].expand(b, k, n, 1, 2)
        step = pred - torch.cat([first, pred[..., :-1, :]], dim=-2)
    else:
        step = pred[..., 1:, :] - pred[..., :-1, :]
        step = torch.cat([step[..., :1, :], step], dim=-2) if f > 1 else torch.zeros_like(pred)
    raw = torch.atan2(step[..., 1], step[..., 0])
    moving = torch.linalg.vector_norm(step, dim=-1) >= min_step
    frames = torch.arange(f, device=pred.device).expand_as(moving)
    last_moving = torch.where(moving, frames, torch.full_like(frames, -1)).cummax(-1).values
    held = raw.gather(-1, last_moving.clamp(min=0))
    if start_heading is not None:
        fallback = start_heading.to(pred.dtype)[:, None, :, None].expand_as(raw)
    else:
        first_moving = torch.where(moving, frames, torch.full_like(frames, f)).min(-1).values
        fallback = raw.gather(-1, first_moving.clamp(max=f - 1).unsqueeze(-1))
        fallback = torch.where(moving.any(-1, keepdim=True), fallback, torch.zeros_like(fallback))
        fallback = fallback.expand_as(raw)
    return torch.where(last_moving >= 0, held, fallback)


def vehicle_circles(length: Tensor) -> tuple[Tensor, Tensor]:
    """The number of circles of each vehicle and their places along its length.

    A vehicle shorter than 4 m is drawn as 2 circles, shorter than 8 m as 3, else 5; their
    centres are spread evenly along the heading over ``±(length - width) / 2`` (see
    :func:`mode_collisions`).

    Args:
        length: ``[B, N]`` metres.

    Returns:
        ``(fraction, valid)``, each ``[B, N, 5]``: the centre's place as a fraction in [-1/2, 1/2]
        of ``length - width``, and whether that circle exists.
    """
    count = torch.where(length < 4.0, 2, torch.where(length < 8.0, 3, MAX_CIRCLES))
    index = torch.arange(MAX_CIRCLES, device=length.device)
    valid = index < count.unsqueeze(-1)
    fraction = index.to(length.dtype) / (count.unsqueeze(-1) - 1).to(length.dtype) - 0.5
    return torch.where(valid, fraction, torch.zeros_like(fraction)), valid


def mode_collisions(
    pred: Tensor,
    length: Tensor,
    width: Tensor,
    mask: Tensor,
    start_position: Tensor | None = None,
    start_heading: Tensor | None = None,
) -> Tensor:
    """Whether any two scored agents collide at any frame of each joint mode.

    Each vehicle is a set of circles (:func:`vehicle_circles`) placed along its heading, taken
    from the direction of travel of its prediction (:func:`travel_heading`); two vehicles of
    widths ``w1, w2`` collide at a frame when any centre of one is closer than
    ``(w1 + w2) / sqrt(3.8)`` to any centre of the other.

    Args:
        pred: ``[B, K, N, F, 2]`` predicted positions, metres.
        length: ``[B, N]`` metres.
        width: ``[B, N]`` metres.
        mask: ``[B, N]`` bool, the agents that take part.
        start_position: ``[B, N, 2]`` positions at the prediction time, or None
            (see :func:`travel_heading`).
        start_heading: ``[B, N]`` headings at the prediction time, radians, or None.

    Returns:
        ``[B, K]`` bool.
    """
    _, _, n, _ = _check_pred_mask(pred, mask)
    _check_per_agent("length", length, mask)
    _check_per_agent("width", width, mask)
    length, width = length.to(pred.dtype), width.to(pred.dtype)
    fraction, circle_valid = vehicle_circles(length)
    offset = fraction * (length - width).unsqueeze(-1)  # [B, N, 5]
    threshold = (width.unsqueeze(-1) + width.unsqueeze(-2)) / COLLISION_DIVISOR  # [B, N, N]
    # Candidates: frames where two vehicles' reference points are close enough for any of their
    # circles to touch (triangle inequality), each unordered pair once.
    reach = offset.abs().amax(-1)  # [B, N]
    bound = threshold + reach.unsqueeze(-1) + reach.unsqueeze(-2)
    pair = mask.unsqueeze(-1) & mask.unsqueeze(-2)
    pair &= torch.ones(n, n, dtype=torch.bool, device=mask.device).triu(1)
    gap = torch.linalg.vector_norm(pred.unsqueeze(3) - pred.unsqueeze(2), dim=-1)  # [B,K,N,N,F]
    near = (gap < bound[:, None, :, :, None]) & pair[:, None, :, :, None]
    bi, ki, first, second, fi = near.nonzero(as_tuple=True)
    # A scored agent with a NaN / inf position at any frame makes its mode a collision.
    collides = (~torch.isfinite(pred).all(-1).all(-1) & mask.unsqueeze(1)).any(-1)  # [B, K]
    if bi.numel() == 0:
        return collides
    heading = travel_heading(pred, start_position, start_heading)  # [B, K, N, F]
    direction = torch.stack([torch.cos(heading), torch.sin(heading)], dim=-1)  # [B, K, N, F, 2]

    def centres(agent: Tensor) -> Tensor:
        """Circle centres ``[P, 5, 2]`` of ``agent`` at the candidate frames."""
        point = pred[bi, ki, agent, fi].unsqueeze(-2)
        return point + offset[bi, agent].unsqueeze(-1) * direction[bi, ki, agent, fi].unsqueeze(-2)

    distance = torch.linalg.vector_norm(
        centres(first).unsqueeze(-2) - centres(second).unsqueeze(-3), dim=-1
    )  # [P, 5, 5]
    both = circle_valid[bi, first].unsqueeze(-1) & circle_valid[bi, second].unsqueeze(-2)
    hit = ((distance < threshold[bi, first, second, None, None]) & both).flatten(1).any(-1)
    collides[bi[hit], ki[hit]] = True
    return collides


def cross_collision_rate(
    pred: Tensor,
    length: Tensor,
    width: Tensor,
    mask: Tensor,
    start_position: Tensor | None = None,
    start_heading: Tensor | None = None,
) -> Tensor:
    """CrossCollisionRate: the fraction of the ``K`` joint modes that hold a collision.

    Args as :func:`mode_collisions`.

    Returns:
        ``[B]`` in [0, 1] (0 with a single scored agent); NaN for a scene with no scored agent.
    """
    collides = mode_collisions(pred, length, width, mask, start_position, start_heading)
    rate = collides.to(pred.dtype).mean(-1)
    return torch.where(mask.any(-1), rate, torch.full_like(rate, math.nan))


def consistent_min_joint_mr(
    pred: Tensor,
    gt: Tensor,
    gt_heading: Tensor,
    gt_speed: Tensor,
    length: Tensor,
    width: Tensor,
    mask: Tensor,
    start_position: Tensor | None = None,
    start_heading: Tensor | None = None,
) -> Tensor:
    """Consistent minJointMR: :func:`min_joint_mr` over the modes without a collision.

    Args:
        pred, gt, gt_heading, gt_speed, mask: as :func:`min_joint_mr`.
        length, width, start_position, start_heading: as :func:`mode_collisions`.

    Returns:
        ``[B]`` in [0, 1]; 1 when every mode collides; NaN for a scene with no scored agent.
    """
    fraction = _joint_miss_fraction(pred, gt, gt_heading, gt_speed, mask)  # [B, K]
    collides = mode_collisions(pred, length, width, mask, start_position, start_heading)
    best = torch.where(collides, torch.ones_like(fraction), fraction).min(-1).values
    return torch.where(mask.any(-1), best, torch.full_like(best, math.nan))


def min_ade(pred: Tensor, gt: Tensor, mask: Tensor) -> Tensor:
    """Marginal minADE: per agent the min over modes of its mean L2 error, averaged over agents.

    Args and returns as :func:`min_joint_ade` (metres).
    """
    _check_gt(pred, gt, mask)
    return _masked_agent_mean(_errors(pred, gt).mean(-1).min(1).values, mask)


def _final_errors(pred: Tensor, gt: Tensor) -> Tensor:
    """Last-frame L2 errors ``[B, K, N]``, metres (``inf`` where the prediction is not finite)."""
    delta = pred[..., -1, :] - gt[:, None, :, -1, :].to(pred.dtype)
    return _as_miss(torch.linalg.vector_norm(delta, dim=-1))


def min_fde(pred: Tensor, gt: Tensor, mask: Tensor) -> Tensor:
    """Marginal minFDE: per agent the min over modes of its last-frame error, averaged.

    Args and returns as :func:`min_joint_ade` (metres).
    """
    _check_gt(pred, gt, mask)
    return _masked_agent_mean(_final_errors(pred, gt).min(1).values, mask)


def miss_rate(
    pred: Tensor, gt: Tensor, mask: Tensor, threshold: float = MARGINAL_MISS_THRESHOLD
) -> Tensor:
    """Marginal miss rate: the fraction of scored agents whose every mode ends further than
    ``threshold`` metres (2 m) from the last ground-truth position.

    Args as :func:`min_joint_ade`; returns ``[B]`` in [0, 1], NaN for no scored agent.
    """
    _check_gt(pred, gt, mask)
    missed = _final_errors(pred, gt).min(1).values > threshold
    return _masked_agent_mean(missed.to(pred.dtype), mask)


def brier_min_fde(pred: Tensor, gt: Tensor, probs: Tensor, mask: Tensor) -> Tensor:
    """Brier-minFDE: per agent ``minFDE + (1 - p)²`` with ``p`` the probability of the mode of
    least final error, averaged over scored agents.

    Args:
        pred, gt, mask: as :func:`min_joint_ade`.
        probs: mode probabilities, ``[B, K]`` (joint: one distribution per scene) or
            ``[B, N, K]`` (marginal: one per agent); each row sums to 1.

    Returns:
        ``[B]`` metres (+ the dimensionless Brier term); NaN for no scored agent.
    """
    _check_gt(pred, gt, mask)
    b, k, n, _, _ = pred.shape
    if probs.shape == (b, k):
        probs = probs.unsqueeze(1).expand(b, n, k)
    elif probs.shape != (b, n, k):
        raise ValueError(
            f"probs: expected shape [B, K] = {[b, k]} or [B, N, K] = {[b, n, k]}, "
            f"got {list(probs.shape)}"
        )
    best = _final_errors(pred, gt).min(1)  # values, indices: [B, N]
    chosen = probs.to(pred.dtype).gather(-1, best.indices.unsqueeze(-1)).squeeze(-1)
    chosen = torch.where(torch.isfinite(chosen), chosen, torch.zeros_like(chosen))  # NaN logits
    return _masked_agent_mean(best.values + (1.0 - chosen) ** 2, mask)


def prediction_stability(prev: Tensor, cur: Tensor, mask: Tensor) -> Tensor:
    """The HPNet paper's stability figure between two successive joint predictions.

    ``prev`` is predicted at frame ``t - 1`` and ``cur`` at frame ``t``, so ``prev[..., f + 1, :]``
    and ``cur[..., f, :]`` forecast the same frame; the overlap is ``F - 1`` frames. For each pair
    of joint modes ``(i, j)`` the cost is the ADE of the overlap: the L2 distance between
    ``prev[:, i, n, f + 1]`` and ``cur[:, j, n, f]`` averaged over the ``F - 1`` frames and the
    scored agents ``n``. The modes are matched one to one by the Hungarian algorithm
    (:func:`scipy.optimize.linear_sum_assignment`) on that cost, and the figure is the sum of
    the ``K`` matched costs (the paper's "summed ADE"). It is 0 when ``cur`` continues ``prev``
    exactly in any mode order; lower is more stable.

    Args:
        prev: ``[B, K, N, F, 2]`` predictions made one frame earlier, metres.
        cur: ``[B, K, N, F, 2]`` predictions made at the next frame, metres.
        mask: ``[B, N]`` bool, the agents compared.

    Returns:
        ``[B]`` metres; NaN for a scene with no scored agent (or ``F < 2``).
    """
    b, _, _, f = _check_pred_mask(prev, mask)
    if cur.shape != prev.shape:
        raise ValueError(
            f"cur: expected the shape of prev {list(prev.shape)}, got {list(cur.shape)}"
        )
    if f < 2:
        return torch.full((b,), math.nan, dtype=prev.dtype, device=prev.device)
    overlap_prev = prev[..., 1:, :].unsqueeze(2)  # [B, K, 1, N, F-1, 2]
    overlap_cur = cur[..., :-1, :].to(prev.dtype).unsqueeze(1)  # [B, 1, K, N, F-1, 2]
    ade = torch.linalg.vector_norm(overlap_prev - overlap_cur, dim=-1).mean(-1)  # [B, K, K, N]
    cost = _masked_agent_mean(ade, mask)  # [B, K, K]
    matrices = cost.detach().cpu().double().numpy()
    out = np.full(b, math.nan)
    scored = mask.any(-1).cpu().numpy()
    for scene in range(b):
        if not np.isfinite(matrices[scene]).all():
            # no compared agent (NaN, skipped by callers), or a NaN / inf prediction (inf)
            out[scene] = math.inf if scored[scene] else math.nan
            continue
        rows, cols = linear_sum_assignment(matrices[scene])
        out[scene] = matrices[scene][rows, cols].sum()
    return torch.as_tensor(out, dtype=prev.dtype, device=prev.device)


def mode_spread(pred: Tensor, mask: Tensor) -> Tensor:
    """How far apart the ``K`` modes end: per scored agent the mean distance between the
    endpoints of every pair of distinct modes, averaged over the scene's scored agents.

    A set of identical modes scores 0; a forecaster whose modes cover different futures scores
    metres. ``K = 1`` gives 0.

    Args:
        pred: ``[B, K, N, F, 2]`` metres.
        mask: ``[B, N]`` bool, the scored agents.

    Returns:
        ``[B]`` metres; NaN for a scene with no scored agent.
    """
    _, k, _, _ = _check_pred_mask(pred, mask)
    end = pred[..., -1, :].transpose(1, 2)  # [B, N, K, 2]
    distance = torch.linalg.vector_norm(end.unsqueeze(2) - end.unsqueeze(3), dim=-1)  # [B,N,K,K]
    pairs = max(k * (k - 1), 1)
    per_agent = distance.sum((-1, -2)) / pairs  # [B, N]
    return _masked_agent_mean(per_agent, mask)


def top_mode_calibration(pred: Tensor, gt: Tensor, probs: Tensor, mask: Tensor) -> Tensor:
    """The top-scored joint mode's probability and whether it is the mode minJointFDE picks.

    Args:
        pred, gt, mask: as :func:`min_joint_ade`.
        probs: ``[B, K]`` scene-level mode probabilities (each row sums to 1).

    Returns:
        ``[B, 2]``: column 0 the top probability ``max_k p_k``, column 1 is 1.0 when
        ``argmax_k p_k`` is the mode of least mean endpoint error over the scored agents (the
        mode minJointFDE scores), else 0.0; NaN rows for scenes with no scored agent.
    """
    _check_gt(pred, gt, mask)
    b, k = pred.shape[:2]
    if probs.shape != (b, k):
        raise ValueError(f"probs: expected shape [B, K] = {[b, k]}, got {list(probs.shape)}")
    joint_fde = _masked_agent_mean(_final_errors(pred, gt), mask)  # [B, K]
    top = probs.to(pred.dtype).max(-1)
    hit = (top.indices == joint_fde.argmin(-1)).to(pred.dtype)
    out = torch.stack([top.values, hit], dim=-1)
    return torch.where(joint_fde[:, :1].isnan(), torch.full_like(out, math.nan), out)


def expected_calibration_error(
    confidence: Tensor, correct: Tensor, num_bins: int = CALIBRATION_BINS
) -> Tensor:
    """Expected calibration error: ``sum_b (n_b / n) |acc_b - conf_b|`` over ``num_bins`` equal
    confidence bins of ``[0, 1]`` (a confidence of exactly 1 falls in the last bin).

    Args:
        confidence: ``[S]`` top-mode probabilities in ``[0, 1]``.
        correct: ``[S]`` 1.0 where the top mode was right, else 0.0.
        num_bins: number of bins.

    Returns:
        scalar, dimensionless in ``[0, 1]``; NaN for ``S = 0``.
    """
    if confidence.shape != correct.shape or confidence.ndim != 1:
        raise ValueError(
            f"confidence, correct: expected two [S] tensors, got "
            f"{list(confidence.shape)} and {list(correct.shape)}"
        )
    if confidence.numel() == 0:
        return torch.tensor(math.nan, dtype=torch.float64)
    bins = calibration_bins(confidence, num_bins)
    gap = torch.zeros(num_bins, dtype=torch.float64)
    gap.index_add_(0, bins, correct.double() - confidence.double())  # [bins] sum of acc - conf
    return gap.abs().sum() / confidence.numel()


def calibration_bins(confidence: Tensor, num_bins: int = CALIBRATION_BINS) -> Tensor:
    """The confidence bin ``0 .. num_bins - 1`` of each value in ``[0, 1]`` (int64, same shape)."""
    return (confidence * num_bins).long().clamp(0, num_bins - 1)
