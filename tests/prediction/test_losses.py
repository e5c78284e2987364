"""Joint and marginal objectives on hand-made outputs: the chosen mode, the Huber terms, the
cross-entropy and every mask."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from prediction.losses import joint_loss, marginal_loss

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
