"""Joint and marginal objectives on hand-made outputs: the chosen mode, the Huber terms, the
cross-entropy and every mask."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from envs.scene import AgentType
from prediction.losses import JointObjective, joint_loss, marginal_loss

# B = 1, T = 3, K = 2, N = 2, F = 2; all targets are the origin.
T, K, N, F = 3, 2, 2, 2


def _case(logits: torch.Tensor) -> tuple[TensorDict, TensorDict]:
    proposal = torch.zeros(1, T, K, N, F, 2)
    # step 0: mode 0 endpoints (1, 0) and (3, 0) -> joint error 4; mode 1: (2, 0), (0, 1) -> 3.
    proposal[0, 0, 0, 0, 1] = torch.tensor([1.0, 0.0])
    proposal[0, 0, 0, 1, 1] = torch.tensor([3.0, 0.0])
    proposal[0, 0, 1, 0, 1] = torch.tensor([2.0, 0.0])
    proposal[0, 0, 1, 1, 1] = torch.tensor([0.0, 1.0])
    # step 1: agent 1's endpoint is unobserved; mode 0: agent 0 at (0.5, 0), agent 1 at
    # (-10, 0) (ignored for the choice); mode 1: agent 0 at (1, 0), agent 1 at (0, 0).
    proposal[0, 1, 0, 0, 1] = torch.tensor([0.5, 0.0])
    proposal[0, 1, 0, 1, 1] = torch.tensor([-10.0, 0.0])
    proposal[0, 1, 0, 1, 0] = torch.tensor([0.4, 0.0])  # agent 1's only observed frame
    proposal[0, 1, 1, 0, 1] = torch.tensor([1.0, 0.0])
    # step 2: no target observed at all: anything here must not count.
    proposal[0, 2] = 100.0
    # refined trajectories: exact on the modes the joint loss must pick, far off elsewhere.
    trajectory = torch.full_like(proposal, 50.0)
    trajectory[0, 0, 1] = 0.0
    trajectory[0, 1, 0] = 0.0
    output = TensorDict(
        {
            "proposal": proposal,
            "trajectory": trajectory,
            "logits": logits,
            "valid": torch.ones(1, T, N, dtype=torch.bool),
        },
        batch_size=[1],
    )
    target_valid = torch.ones(1, N, T, F, dtype=torch.bool)
    target_valid[0, 1, 1, 1] = False
    target_valid[0, :, 2] = False
    agent = TensorDict(
        {
            "target": torch.zeros(1, N, T, F, 2),
            "target_valid": target_valid,
            "mask": torch.ones(1, N, dtype=torch.bool),
        },
        batch_size=[1, N],
    )
    return output, TensorDict({"agent": agent}, batch_size=[1])


def test_joint_loss_hand_computed() -> None:
    logits = torch.zeros(1, T, K)
    logits[0, 1] = torch.tensor([2.0, 0.0])
    logits[0, 2] = torch.tensor([-30.0, 30.0])
    output, batch = _case(logits)
    terms = joint_loss(output, batch)
    # step 0 picks mode 1 (joint error 3 < 4, although agent 0 alone prefers mode 0):
    # agent 0: Huber(2) = 1.5 at frame 1, 0 at frame 0 -> mean 0.75; agent 1: 0.5 / 2 = 0.25.
    # step 1 picks mode 0 (agent 0 alone decides): agent 0: 0.5 * 0.5**2 / 2 = 0.0625;
    # agent 1: one observed frame, 0.5 * 0.4**2 = 0.08.
    expected_reg = (1.0 + 0.0625 + 0.08) / 2
    expected_cls = (math.log(2.0) + math.log1p(math.exp(-2.0))) / 2
    assert terms["reg_proposal"].item() == pytest.approx(expected_reg, abs=1e-6)
    assert terms["reg_refine"].item() == pytest.approx(0.0, abs=1e-7)  # the picked modes
    assert terms["cls"].item() == pytest.approx(expected_cls, abs=1e-6)
    assert terms["loss"].item() == pytest.approx(expected_reg + expected_cls, abs=1e-6)


def test_joint_loss_ignores_unobserved_agents_and_padding() -> None:
    output, batch = _case(torch.zeros(1, T, K))
    base = joint_loss(output, batch)["reg_proposal"]
    # agent 1 not observed at step 0: its terms vanish and step 0 then picks mode 0 (1 < 2)
    output["valid"][0, 0, 1] = False
    expected = (0.25 + 0.0625 + 0.08) / 2
    assert joint_loss(output, batch)["reg_proposal"].item() == pytest.approx(expected, abs=1e-6)
    # the same agent as padding instead
    output["valid"][0, 0, 1] = True
    batch["agent", "mask"][0, 1] = False
    only_agent0 = (0.25 + 0.0625) / 2
    assert joint_loss(output, batch)["reg_proposal"].item() == pytest.approx(only_agent0, abs=1e-6)
    assert base.item() != pytest.approx(only_agent0)


def test_marginal_loss_picks_per_agent() -> None:
    logits = torch.zeros(1, T, N, K)
    logits[0, 0, 0] = torch.tensor([1.0, 0.0])
    output, batch = _case(logits)
    terms = marginal_loss(output, batch)
    # step 0: agent 0 picks mode 0 (1 < 2): 0.5 / 2; agent 1 picks mode 1 (1 < 3): 0.5 / 2.
    # step 1: agent 0 picks mode 0: 0.0625; agent 1 has no observed endpoint: unsupervised.
    assert terms["reg_proposal"].item() == pytest.approx((0.25 + 0.25 + 0.0625) / 3, abs=1e-6)
    ce = [math.log1p(math.exp(-1.0)), math.log(2.0), math.log(2.0)]
    assert terms["cls"].item() == pytest.approx(sum(ce) / 3, abs=1e-6)


def test_no_supervised_step_gives_zero_and_wrong_logits_raise() -> None:
    output, batch = _case(torch.zeros(1, T, K))
    batch["agent", "target_valid"][:] = False
    terms = joint_loss(output, batch)
    assert terms["loss"].item() == 0.0
    with pytest.raises(ValueError, match="joint logits"):
        joint_loss(output.set("logits", torch.zeros(1, T, N, K)), batch)
    with pytest.raises(ValueError, match="marginal logits"):
        marginal_loss(output.set("logits", torch.zeros(1, T, K)), batch)


def _label(terms: dict[str, torch.Tensor], logits: torch.Tensor, step: int) -> int:
    """Which mode the cross-entropy of a one-step case labelled: the mode whose log-softmax
    gives ``cls``."""
    log_probs = torch.log_softmax(logits[0, step], dim=-1)
    matches = [
        k for k in range(K) if math.isclose(float(-log_probs[k]), float(terms["cls"]), rel_tol=1e-5)
    ]
    assert len(matches) == 1
    return matches[0]


def _one_step(output: TensorDict, batch: TensorDict, step: int) -> tuple[TensorDict, TensorDict]:
    """Step ``step`` of the hand-made case alone (so ``cls`` is that step's cross-entropy)."""
    out = TensorDict({k: v[:, step : step + 1] for k, v in output.items()}, batch_size=[1])
    agent = batch["agent"].clone()
    agent["target"] = agent["target"][:, :, step : step + 1]
    agent["target_valid"] = agent["target_valid"][:, :, step : step + 1]
    return out, TensorDict({"agent": agent}, batch_size=[1])


def test_refined_score_label_follows_the_refined_trajectories() -> None:
    # Step 0: the proposal picks mode 1; the refined trajectories are exact on mode 1 and 50 m
    # off on mode 0, so both labels are 1. Make mode 0's refinement exact instead: the proposal
    # label stays 1, the refined label becomes 0, and the regression terms do not change.
    logits = torch.tensor([[[0.3, -0.2]]])
    output, batch = _one_step(*_case(torch.zeros(1, T, K)), step=0)
    output["logits"] = logits
    output["trajectory"][0, 0, 0] = 0.0
    output["trajectory"][0, 0, 1] = 5.0
    by_proposal = joint_loss(output, batch, JointObjective(score_target="proposal"))
    by_refined = joint_loss(output, batch, JointObjective(score_target="refined"))
    assert _label(by_proposal, logits, 0) == 1
    assert _label(by_refined, logits, 0) == 0
    torch.testing.assert_close(by_proposal["reg_refine"], by_refined["reg_refine"])


def test_trajectory_winner_reads_every_frame() -> None:
    # Step 0: by endpoints mode 1 wins (3 < 4). Over both frames (mean per agent, summed):
    # mode 0: agent 0 (0 + 1) / 2, agent 1 (0 + 3) / 2 -> 2; mode 1: (0 + 2) / 2 + (0 + 1) / 2
    # -> 1.5: mode 1 too. Move mode 1's first frames 10 m off: mode 1 -> 1.5 + 10 = 11.5, so
    # the trajectory rule picks mode 0 while the endpoint rule still picks mode 1.
    logits = torch.tensor([[[0.0, 1.0]]])
    output, batch = _one_step(*_case(torch.zeros(1, T, K)), step=0)
    output["logits"] = logits
    output["proposal"][0, 0, 1, :, 0] = torch.tensor([10.0, 0.0])
    endpoint = joint_loss(output, batch, JointObjective(winner="endpoint"))
    trajectory = joint_loss(output, batch, JointObjective(winner="trajectory"))
    assert _label(endpoint, logits, 0) == 1
    assert _label(trajectory, logits, 0) == 0
    # mode 0's proposal: agent 0 Huber(1) / 2 = 0.25, agent 1 Huber(3) / 2 = 1.25
    assert math.isclose(float(trajectory["reg_proposal"]), 1.5, rel_tol=1e-6)


def test_supervision_needs_history_frames_and_vehicles() -> None:
    output, batch = _case(torch.zeros(1, T, K))
    agent = batch["agent"]
    agent["valid"] = torch.ones(1, N, T, dtype=torch.bool)
    agent["valid"][0, 1, 0] = False  # agent 1 first seen at step 1
    agent["type"] = torch.tensor([[int(AgentType.CAR), int(AgentType.PEDESTRIAN_BICYCLE)]])
    everyone = joint_loss(output, batch)
    # min_history 2: step 0 has no earlier frame, so only step 1 is supervised, and agent 1
    # (not seen at step 0) drops out there: agent 0 alone, mode 0: 0.0625.
    two_frames = joint_loss(output, batch, JointObjective(min_history=2))
    assert math.isclose(float(two_frames["reg_proposal"]), 0.0625, rel_tol=1e-6)
    # vehicles only: agent 1 (a pedestrian) never supervised; step 0 then picks mode 0 (agent
    # 0's endpoint error 1 < 2): Huber(1) / 2 = 0.25; step 1 mode 0: 0.0625.
    cars = joint_loss(output, batch, JointObjective(vehicles_only=True))
    assert math.isclose(float(cars["reg_proposal"]), (0.25 + 0.0625) / 2, rel_tol=1e-6)
    assert not math.isclose(float(cars["reg_proposal"]), float(everyone["reg_proposal"]))


def test_objective_rejects_unknown_choices() -> None:
    with pytest.raises(ValueError, match="winner"):
        JointObjective(winner="nearest")
    with pytest.raises(ValueError, match="score_target"):
        JointObjective(score_target="best")
    with pytest.raises(ValueError, match="min_history"):
        JointObjective(min_history=0)
