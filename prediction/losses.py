"""Training objectives of HPNet: :func:`joint_loss` (INTERACTION) and :func:`marginal_loss`.

Both follow the paper (winner-takes-all): the mode to train is the one whose *proposal* has the
least endpoint error; Huber losses pull the proposal and the refined trajectory of that mode to
the ground truth; cross-entropy trains the scores to pick it. Each agent's Huber term is the mean
over its observed target frames of the per-frame Huber loss summed over x and y (metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict

from envs.scene import AgentType

WINNER_RULES = ("endpoint", "trajectory")
SCORE_TARGETS = ("proposal", "refined")


@dataclass(frozen=True)
class JointObjective:
    """Choices of :func:`joint_loss` (the defaults are the paper's rule as first built here).

    Attributes:
        winner: how the mode to regress is chosen per scene and step: ``"endpoint"`` (the
            paper: least summed endpoint error of the proposal over the agents) or
            ``"trajectory"`` (least summed mean displacement over each agent's observed target
            frames).
        score_target: the mode the cross-entropy labels: ``"proposal"`` (the regressed one) or
            ``"refined"`` (least summed endpoint error of the refined trajectories: the mode
            minJointFDE would pick from what is reported).
        min_history: an agent is supervised at step ``t`` only when it is observed at the
            ``min_history`` frames ``t - min_history + 1 .. t`` (1: whenever observed at t).
        vehicles_only: supervise cars only (pedestrians and bicycles still feed the context).
    """

    winner: str = "endpoint"
    score_target: str = "proposal"
    min_history: int = 1
    vehicles_only: bool = False

    def __post_init__(self) -> None:
        if self.winner not in WINNER_RULES:
            raise ValueError(f"winner: expected one of {WINNER_RULES}, got {self.winner!r}")
        if self.score_target not in SCORE_TARGETS:
            raise ValueError(
                f"score_target: expected one of {SCORE_TARGETS}, got {self.score_target!r}"
            )
        if isinstance(self.min_history, bool) or not 1 <= self.min_history <= 10:
            raise ValueError(f"min_history: expected an integer in 1..10, got {self.min_history}")

    @property
    def selects_agents(self) -> bool:
        """Whether some agents observed at a step go unsupervised there."""
        return self.min_history > 1 or self.vehicles_only


def _targets(
    output: TensorDict, batch: TensorDict, objective: JointObjective | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Ground truth ``[B, T, N, F, 2]`` and its mask ``[B, T, N, F]`` (observed target frames
    of the agents supervised at the prediction step: observed there, and as ``objective``
    asks) for the output's ``T`` steps."""
    agent = batch["agent"]
    steps = output["proposal"].shape[1]
    if agent["target"].shape[2] < steps:
        raise ValueError(
            f"loss: the output has {steps} prediction steps, agent.target only "
            f"{agent['target'].shape[2]}"
        )
    target = agent["target"][:, :, :steps].transpose(1, 2)
    valid = agent["target_valid"][:, :, :steps].transpose(1, 2)
    valid = valid & output["valid"].unsqueeze(-1) & agent["mask"][:, None, :, None]
    if objective is not None and objective.selects_agents:
        valid = valid & _supervised_agents(agent, steps, objective).unsqueeze(-1)
    return target, valid


def _supervised_agents(agent: TensorDict, steps: int, objective: JointObjective) -> torch.Tensor:
    """``[B, T, N]`` bool: the agents ``objective`` supervises at each of the ``T`` steps."""
    observed = agent["valid"][:, :, :steps].transpose(1, 2)  # [B, T, N]
    keep = observed.clone()
    for lag in range(1, objective.min_history):
        earlier = torch.zeros_like(observed)
        earlier[:, lag:] = observed[:, :-lag]
        keep &= earlier
    if objective.vehicles_only:
        keep &= (agent["type"] == int(AgentType.CAR)).unsqueeze(1)
    return keep


def _huber(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Per-trajectory Huber loss ``[...]``: mean over valid frames of the summed x/y Huber.

    Args:
        pred, target: ``[..., F, 2]`` metres.
        valid: ``[..., F]`` bool.
    """
    per_frame = F.huber_loss(pred, target, reduction="none", delta=1.0).sum(-1)
    weight = valid.to(per_frame.dtype)
    return (per_frame * weight).sum(-1) / weight.sum(-1).clamp_min(1.0)


def joint_loss(
    output: TensorDict, batch: TensorDict, objective: JointObjective | None = None
) -> dict[str, torch.Tensor]:
    """The joint objective: one mode per scene and prediction step.

    With the default objective, for scene b and step t,
    ``k_t = argmin_k sum_n |L¹[t, k, n, F] - g[t, n, F]|`` over the agents with an observed
    target endpoint; ``reg_proposal`` / ``reg_refine`` sum the agents' Huber terms of mode
    ``k_t`` (every agent observed at t, target frames masked); ``cls`` is the cross-entropy of
    the scene logits ``[B, T, K]`` against ``k_t``. Each is averaged over the supervised (b, t)
    (at least one agent with an observed endpoint); ``loss`` is their sum.
    :class:`JointObjective` changes the winner rule, the score label and which agents are
    supervised.

    Args:
        output: :meth:`prediction.HPNet.forward` in joint mode.
        batch: the scene batch with ``agent.target`` / ``agent.target_valid``.
        objective: the choices (default: ``JointObjective()``).

    Returns:
        ``loss``, ``reg_proposal``, ``reg_refine``, ``cls``: scalars.
    """
    if output["logits"].dim() != 3:
        raise ValueError(
            f"joint_loss needs joint logits [B, T, K], got {tuple(output['logits'].shape)}"
        )
    objective = JointObjective() if objective is None else objective
    target, valid = _targets(output, batch, objective)
    proposal = output["proposal"]  # [B, T, K, N, F, 2]
    refined = output["trajectory"]
    endpoint_valid = valid[..., -1]  # [B, T, N]
    if objective.winner == "endpoint":
        best = _joint_endpoint_error(proposal, target, endpoint_valid).argmin(-1)  # [B, T]
    else:
        best = _joint_displacement_error(proposal, target, valid).argmin(-1)
    if objective.score_target == "proposal":
        label = best
    else:
        label = _joint_endpoint_error(refined.detach(), target, endpoint_valid).argmin(-1)
    supervised = endpoint_valid.any(-1)  # [B, T]
    index = best[:, :, None, None, None, None].expand(-1, -1, 1, *proposal.shape[3:])
    best_proposal = proposal.gather(2, index).squeeze(2)  # [B, T, N, F, 2]
    best_refined = refined.gather(2, index).squeeze(2)
    reg_proposal = _huber(best_proposal, target, valid).sum(-1)  # [B, T]
    reg_refine = _huber(best_refined, target, valid).sum(-1)
    cls = F.cross_entropy(output["logits"].transpose(1, 2), label, reduction="none")  # [B, T]
    return _average(supervised, reg_proposal, reg_refine, cls)


def _joint_endpoint_error(
    trajectory: torch.Tensor, target: torch.Tensor, endpoint_valid: torch.Tensor
) -> torch.Tensor:
    """``[B, T, K]`` metres: per mode, the endpoint errors summed over the agents with an
    observed target endpoint (``trajectory [B, T, K, N, F, 2]``, ``target [B, T, N, F, 2]``,
    ``endpoint_valid [B, T, N]``)."""
    error = (trajectory[..., -1, :] - target[:, :, None, :, -1]).norm(dim=-1)  # [B, T, K, N]
    return (error * endpoint_valid.unsqueeze(2)).sum(-1)


def _joint_displacement_error(
    trajectory: torch.Tensor, target: torch.Tensor, valid: torch.Tensor
) -> torch.Tensor:
    """``[B, T, K]`` metres: per mode, each agent's mean displacement over its observed target
    frames, summed over the agents (``valid [B, T, N, F]``)."""
    error = (trajectory - target.unsqueeze(2)).norm(dim=-1)  # [B, T, K, N, F]
    weight = valid.unsqueeze(2).to(error.dtype)
    return ((error * weight).sum(-1) / weight.sum(-1).clamp_min(1.0)).sum(-1)


def marginal_loss(output: TensorDict, batch: TensorDict) -> dict[str, torch.Tensor]:
    """The marginal objective: one mode per agent and prediction step.

    ``k_{t,n} = argmin_k |L¹[t, k, n, F] - g[t, n, F]|``; Huber terms of that mode, and the
    cross-entropy of the agent logits ``[B, T, N, K]``, averaged over the supervised
    (b, t, n) (observed at t with an observed target endpoint).

    Returns:
        ``loss``, ``reg_proposal``, ``reg_refine``, ``cls``: scalars.
    """
    if output["logits"].dim() != 4:
        raise ValueError(
            f"marginal_loss needs marginal logits [B, T, N, K], got {tuple(output['logits'].shape)}"
        )
    target, valid = _targets(output, batch)
    proposal = output["proposal"].transpose(2, 3)  # [B, T, N, K, F, 2]
    refined = output["trajectory"].transpose(2, 3)
    error = (proposal[..., -1, :] - target[:, :, :, None, -1]).norm(dim=-1)  # [B, T, N, K]
    best = error.argmin(-1)  # [B, T, N]
    supervised = valid[..., -1]  # [B, T, N]
    index = best[..., None, None, None].expand(-1, -1, -1, 1, *proposal.shape[4:])
    best_proposal = proposal.gather(3, index).squeeze(3)  # [B, T, N, F, 2]
    best_refined = refined.gather(3, index).squeeze(3)
    reg_proposal = _huber(best_proposal, target, valid)
    reg_refine = _huber(best_refined, target, valid)
    logits = output["logits"]
    cls = F.cross_entropy(logits.flatten(0, 2), best.flatten(), reduction="none").view_as(best)
    return _average(supervised, reg_proposal, reg_refine, cls)


def _average(
    supervised: torch.Tensor,
    reg_proposal: torch.Tensor,
    reg_refine: torch.Tensor,
    cls: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """Means over the supervised entries (0 when there is none, still differentiable)."""
    weight = supervised.to(reg_proposal.dtype)
    count = weight.sum().clamp_min(1.0)
    terms = {
        "reg_proposal": (reg_proposal * weight).sum() / count,
        "reg_refine": (reg_refine * weight).sum() / count,
        "cls": (cls * weight).sum() / count,
    }
    terms["loss"] = terms["reg_proposal"] + terms["reg_refine"] + terms["cls"]
    return terms
