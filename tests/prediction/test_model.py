"""HPNet forward: shapes, masking, ablation switches, parameter count, gradients, overfitting,
and the configuration's YAML round trip."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from prediction import HPNet, HPNetConfig
from prediction.baselines import constant_velocity
from prediction.losses import joint_loss, marginal_loss
from prediction.synthetic import random_batch
from tests.prediction.output_probe import assert_output_probe


def test_joint_output_shapes_and_finite(small_config: HPNetConfig, batch: TensorDict) -> None:
    torch.manual_seed(0)
    model = HPNet(small_config).eval()
    with torch.no_grad():
        out = model(batch)
    b, n = batch["agent"].batch_size
    k, f = small_config.num_modes, small_config.future_steps
    assert out.batch_size == torch.Size([b])
    assert out["proposal"].shape == (b, 10, k, n, f, 2)
    assert out["trajectory"].shape == (b, 10, k, n, f, 2)
    assert out["logits"].shape == (b, 10, k)
    for key in ("proposal", "trajectory", "logits"):
        assert torch.isfinite(out[key]).all(), key
    # unobserved (or padding) agents at a step predict exact zeros
    observed = batch["agent", "valid"][:, :, :10].transpose(1, 2) & batch["agent", "mask"][:, None]
    assert torch.equal(out["valid"], observed)
    hidden = ~observed[:, :, None, :, None, None].expand_as(out["trajectory"])
    assert out["trajectory"][hidden].abs().max() == 0
    assert (~observed).any()  # the batch has padding, so the check above is not vacuous


def test_marginal_output_shapes(small_config: HPNetConfig, batch: TensorDict) -> None:
    config = dataclasses.replace(small_config, output_mode="marginal", num_modes=3)
    model = HPNet(config).eval()
    with torch.no_grad():
        out = model(batch)
    b, n = batch["agent"].batch_size
    assert out["logits"].shape == (b, 10, n, 3)
    assert out["trajectory"].shape == (b, 10, 3, n, 30, 2)
    assert torch.isfinite(marginal_loss(out, batch)["loss"])


def test_any_number_of_frames(tiny_model: HPNet) -> None:
    history = random_batch(np.random.default_rng(3), batch_size=1, num_agents=3, num_frames=4)
    with torch.no_grad():
        out = tiny_model(history)  # no targets: every frame is a prediction step
        one = tiny_model(history, num_steps=1)
    assert out["trajectory"].shape[1] == 4
    assert one["trajectory"].shape[1] == 1
    # causal: the first step does not depend on how many later steps are computed
    assert torch.allclose(one["trajectory"][:, 0], out["trajectory"][:, 0], atol=1e-5)
    with pytest.raises(ValueError, match="num_steps"):
        tiny_model(history, num_steps=5)


def _pad_with_garbage(batch: TensorDict, agents: int, lanes: int) -> TensorDict:
    """The batch with extra padding agents / lanes whose fields hold random values (mask False)."""
    gen = torch.Generator().manual_seed(0)

    def grow(td: TensorDict, extra: int, relation: bool) -> TensorDict:
        out = {}
        for key, value in td.items():
            shape = (value.shape[0], extra, *value.shape[2:])
            if value.dtype == torch.bool:
                pad = torch.rand(shape, generator=gen) < 0.5
            elif value.dtype == torch.int64:
                pad = torch.randint(0, 2, shape, generator=gen)
            else:
                pad = 50 * torch.randn(shape, generator=gen)
            grown = torch.cat([value, pad], dim=1)
            if relation and key == "relation":
                cols = torch.randint(0, 5, (*grown.shape[:2], extra), generator=gen)
                grown = torch.cat([grown, cols], dim=2)
            out[key] = grown
        out["mask"][:, -extra:] = False
        return TensorDict(out, batch_size=[td.batch_size[0], td.batch_size[1] + extra])

    padded = batch.clone()
    padded["agent"] = grow(batch["agent"], agents, relation=False)
    padded["lane"] = grow(batch["lane"], lanes, relation=True)
    return padded


def test_padding_changes_nothing(tiny_model: HPNet) -> None:
    alone = random_batch(np.random.default_rng(11), batch_size=1, num_agents=4)
    padded = _pad_with_garbage(alone, agents=3, lanes=5)
    with torch.no_grad():
        a, p = tiny_model(alone), tiny_model(padded)
    n = alone["agent"].batch_size[1]
    assert torch.allclose(a["trajectory"], p["trajectory"][:, :, :, :n], atol=1e-4)
    assert torch.allclose(a["proposal"], p["proposal"][:, :, :, :n], atol=1e-4)
    assert torch.allclose(a["logits"], p["logits"], atol=1e-5)
    assert p["trajectory"][:, :, :, n:].abs().max() == 0


def _param_names(config: HPNetConfig) -> set[str]:
    return {name for name, _ in HPNet(config).named_parameters()}


@pytest.mark.parametrize(
    ("switch", "fragment"),
    [
        ("use_agent_attention", "agent"),
        ("use_hp_attention", "history"),
        ("use_mode_attention", "mode."),
    ],
)
@pytest.mark.parametrize("refine_frame", ["current", "midpoint"])
def test_ablation_switch_removes_exactly_its_blocks(
    tiny_config: HPNetConfig, switch: str, fragment: str, refine_frame: str
) -> None:
    config = dataclasses.replace(tiny_config, refine_frame=refine_frame)
    full = _param_names(config)
    ablated = _param_names(dataclasses.replace(config, **{switch: False}))
    removed = full - ablated
    assert ablated < full  # nothing new appears
    layer_blocks = {n for n in full if f".{fragment}" in n and ".layers." in n}
    assert layer_blocks and layer_blocks <= removed
    extra = removed - layer_blocks  # the edge MLPs of that attention, if it has edges
    kind = fragment.rstrip(".")
    allowed = (f"{kind}_edges.", f"refine_{kind}_edges.")
    assert all(n.startswith(allowed) for n in extra), extra


def test_midpoint_frame_adds_only_new_modules(tiny_config: HPNetConfig) -> None:
    """The midpoint frame adds stage-2 edge MLPs and the Mode blocks' edge projections of
    stage 2; every parameter of the current-frame model keeps its name and shape."""
    current = dict(HPNet(tiny_config).named_parameters())
    config = dataclasses.replace(tiny_config, refine_frame="midpoint")
    midpoint = dict(HPNet(config).named_parameters())
    assert {n: p.shape for n, p in current.items()} == {n: midpoint[n].shape for n in current}
    new = set(midpoint) - set(current)
    prefixes = ("refine_spatial_edges.", "refine_temporal_edges.", "refine_agent_edges.")
    prefixes += ("refine_history_edges.", "refine_mode_edges.")
    mode_edges = {n for n in new if n.startswith("refine_stage.layers.") and ".mode." in n}
    parts = {n.split(".mode.")[1].split(".")[0] for n in mode_edges}
    assert parts == {"norm_edge", "to_kv_edge"}
    assert all(n.startswith(prefixes) for n in new - mode_edges)


def test_interaction_config_parameter_count(model_config_dir: Path) -> None:
    config = HPNetConfig.from_yaml(model_config_dir / "interaction.yaml")
    assert (config.hidden_dim, config.num_heads, config.num_tfa_layers) == (128, 8, 3)
    assert (config.spatial_radius, config.agent_radius) == (80.0, 80.0)
    assert (config.temporal_span, config.hp_span, config.num_modes) == (10, 10, 6)
    count = sum(p.numel() for p in HPNet(config).parameters())
    assert 0.85 * 5.3e6 <= count <= 1.15 * 5.3e6, count


@pytest.mark.parametrize(
    ("mode", "refine_frame"), [("joint", "current"), ("marginal", "current"), ("joint", "midpoint")]
)
def test_every_parameter_gets_a_gradient(
    tiny_config: HPNetConfig, mode: str, refine_frame: str
) -> None:
    torch.manual_seed(0)
    config = dataclasses.replace(
        tiny_config, output_mode=mode, dropout=0.1, refine_frame=refine_frame
    )
    model = HPNet(config).train()
    batch = random_batch(
        np.random.default_rng(5), batch_size=2, num_agents=(3, 5), pedestrian_fraction=0.5
    )
    loss = (joint_loss if mode == "joint" else marginal_loss)(model(batch), batch)["loss"]
    loss.backward()
    for name, param in model.named_parameters():
        assert param.grad is not None, name
        assert torch.isfinite(param.grad).all(), name
        assert param.grad.abs().sum() > 0, name


def _overfit(config: HPNetConfig, steps: int, lr: float) -> tuple[float, float]:
    torch.manual_seed(0)
    model = HPNet(config).train()
    batch = random_batch(np.random.default_rng(2), batch_size=2, num_agents=3)
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.0)
    losses = []
    for _ in range(steps):
        loss = joint_loss(model(batch), batch)["loss"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    return losses[0], min(losses[-5:])


def test_tiny_model_overfits_a_little(tiny_config: HPNetConfig) -> None:
    first, last = _overfit(tiny_config, steps=40, lr=1e-2)
    assert last < 0.5 * first, (first, last)


@pytest.mark.slow
def test_small_model_overfits_a_handful_of_scenes(small_config: HPNetConfig) -> None:
    config = dataclasses.replace(small_config, dropout=0.0)
    first, last = _overfit(config, steps=300, lr=3e-3)
    assert last < 0.1 * first, (first, last)


def test_config_yaml_round_trip(tmp_path: Path, small_config: HPNetConfig) -> None:
    path = tmp_path / "model.yaml"
    changed = dataclasses.replace(small_config, output_mode="marginal", use_hp_attention=False)
    changed.to_yaml(path)
    assert HPNetConfig.from_yaml(path) == changed
    assert HPNetConfig.from_dict(changed.to_dict()) == changed


def test_config_unknown_key_lists_valid_keys(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"unknown key.*'hidden'.*hidden_dim"):
        HPNetConfig.from_dict({"hidden": 64})
    path = tmp_path / "bad.yaml"
    path.write_text("num_heads: 4\nradius: 3\n")
    with pytest.raises(ValueError, match=r"bad\.yaml.*'radius'"):
        HPNetConfig.from_yaml(path)
    with pytest.raises(ValueError, match="num_heads"):
        HPNetConfig(hidden_dim=30, num_heads=4)
    with pytest.raises(ValueError, match="output_mode"):
        HPNetConfig(output_mode="both")  # type: ignore[arg-type]


def test_outputs_match_the_reference_computation(batch: TensorDict) -> None:
    """Fixed seed, LayerNorm affines moved off their (1, 0) init so that every folded norm is
    exercised: the values printed by the model when it was pinned, to 1e-5 m / 1e-6. First pinned
    before the speed reorganisation (commit 34cbdde); re-pinned from the model's own output when
    the mode queries became unit-scale and were added again before the decoders (issue 3)."""
    config = HPNetConfig(hidden_dim=16, num_heads=2, num_tfa_layers=1, ff_multiplier=2, dropout=0.0)
    torch.manual_seed(0)
    model = HPNet(config).eval()
    generator = torch.Generator().manual_seed(5)
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, torch.nn.LayerNorm):
                module.weight.add_(0.5 * torch.randn(module.weight.shape, generator=generator))
                module.bias.add_(0.5 * torch.randn(module.bias.shape, generator=generator))
        out = model(batch)
    logits = [-0.327901, -0.840524, 0.017083, -0.457354, -0.600839, -0.651202]
    trajectory = [
        [5.11898, 28.68024],
        [0.22944, -2.13761],
        [0.0, 0.0],
        [3.46808, -4.48186],
        [0.0, 0.0],
        [-5.69785, -20.62693],
        [0.0, 0.0],
    ]
    proposal = [
        [-11.25566, 11.9501],
        [15.4798, -23.43904],
        [-6.51391, 5.8112],
        [12.05882, -8.35971],
    ]
    assert_output_probe(out, logits=logits, trajectory=trajectory, proposal=proposal)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_modes_are_distinct_at_initialisation(
    small_config: HPNetConfig, batch: TensorDict, seed: int
) -> None:
    """Winner-takes-all can only separate modes that start apart: with unit-scale mode queries
    (re-added before the decoders) a fresh model's K proposal endpoints spread by >= 0.2 m
    (std over modes, mean over observed agents) and its scene scores differ; the former
    0.02-scale queries gave <= 0.05 m and a logit std <= 0.04 on these seeds."""
    torch.manual_seed(seed)
    model = HPNet(small_config).eval()
    with torch.no_grad():
        out = model(batch)
    endpoint = out["proposal"][..., -1, :]  # [B, T, K, N, 2]
    spread = endpoint.std(dim=2).norm(dim=-1)[out["valid"]].mean()
    assert spread >= 0.2
    assert out["logits"].std(dim=-1).mean() >= 0.1


def _shifted_proposal(model: HPNet, agent: int, mode: int, shift: tuple[float, float]):
    """A forward hook that moves one agent's stage-1 proposal of one mode by ``shift`` metres
    (every point, in the agent's frame) before stage 2 reads it."""

    def hook(module: torch.nn.Module, args: tuple, output: torch.Tensor) -> torch.Tensor:
        output = output.clone()
        moved = output[..., agent, mode, :].unflatten(-1, (-1, 2)) + torch.tensor(shift)
        output[..., agent, mode, :] = moved.flatten(-2)
        return output

    return model.proposal_stage.decoder.register_forward_hook(hook)


@pytest.mark.parametrize("refine_frame", ["current", "midpoint"])
def test_agents_see_each_others_proposals_in_the_midpoint_frame(
    tiny_config: HPNetConfig, refine_frame: str
) -> None:
    """Moving agent 0's proposal of mode 2 changes the other agents' refinement of mode 2 (and
    of no other mode) in the midpoint frame, where agent edges join the modes' midpoints; in
    the current frame stage 2's edges do not depend on the proposals. Mode attention is off (it
    would pass the change to the other modes) and the proposal encoder's output layer is
    zeroed, so agent 0's proposal reaches the others through the edges only."""
    config = dataclasses.replace(tiny_config, refine_frame=refine_frame, use_mode_attention=False)
    torch.manual_seed(0)
    model = HPNet(config).eval()
    with torch.no_grad():
        last = model.proposal_encoder.net[-1]
        last.weight.zero_()
        last.bias.zero_()
    batch = random_batch(np.random.default_rng(3), batch_size=1, num_agents=3, num_frames=4)
    with torch.no_grad():
        before = model(batch)
        handle = _shifted_proposal(model, agent=0, mode=2, shift=(4.0, -3.0))
        after = model(batch)
        handle.remove()
    refinement = [out["trajectory"] - out["proposal"] for out in (before, after)]
    change = (refinement[1] - refinement[0]).abs().amax(dim=(0, 1, 4, 5))  # [K, N]
    others = [k for k in range(config.num_modes) if k != 2]
    if refine_frame == "midpoint":
        assert change[2, 1:].max() > 1e-3, change
        assert change[others, 1:].max() < 1e-6, change
    else:
        assert change[:, 1:].max() < 1e-6, change


def test_checkpoint_without_refine_frame_loads_in_the_old_mode(tiny_config: HPNetConfig) -> None:
    """A config saved before ``refine_frame`` existed gives the current-frame model, which takes
    that model's state dict strictly and computes the same outputs."""
    torch.manual_seed(0)
    old = HPNet(tiny_config).eval()
    saved = tiny_config.to_dict()
    del saved["refine_frame"]
    config = HPNetConfig.from_dict(saved)
    assert config.refine_frame == "current"
    loaded = HPNet(config).eval()
    loaded.load_state_dict(old.state_dict(), strict=True)
    batch = random_batch(np.random.default_rng(1), batch_size=1, num_agents=3, num_frames=4)
    with torch.no_grad():
        a, b = old(batch), loaded(batch)
    assert torch.equal(a["trajectory"], b["trajectory"])
    assert torch.equal(a["logits"], b["logits"])
    with pytest.raises(ValueError, match="refine_frame"):
        HPNetConfig(refine_frame="proposal")  # type: ignore[arg-type]


def _silent_proposal_decoder(
    config: HPNetConfig, seed: int
) -> tuple[HPNet, TensorDict, TensorDict]:
    """A seeded model whose proposal decoder outputs zeros (its last layer zeroed), a random
    batch, and the model's output on it: the proposals are then the prior alone."""
    torch.manual_seed(seed)
    model = HPNet(config).eval()
    last = model.proposal_stage.decoder.net[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
        batch = random_batch(np.random.default_rng(seed), batch_size=2, num_agents=(3, 5))
        return model, batch, model(batch)


def test_constant_velocity_prior_is_where_a_silent_decoder_ends(tiny_config: HPNetConfig) -> None:
    """With ``trajectory_prior="constant_velocity"`` a proposal decoder that outputs zeros gives
    each agent's constant-velocity path: position at t plus velocity times the time ahead."""
    config = dataclasses.replace(tiny_config, trajectory_prior="constant_velocity")
    model, batch, out = _silent_proposal_decoder(config, seed=2)
    agent = batch["agent"]
    steps = out["proposal"].shape[1]
    position = agent["position"][:, :, :steps].transpose(1, 2)  # [B, T, N, 2]
    velocity = agent["velocity"][:, :, :steps].transpose(1, 2)
    ahead = torch.arange(1, config.future_steps + 1) * 0.1  # seconds, [F]
    expected = position[..., None, :] + velocity[..., None, :] * ahead[:, None]  # [B,T,N,F,2]
    expected = expected * out["valid"][..., None, None]
    for k in range(config.num_modes):
        torch.testing.assert_close(out["proposal"][:, :, k], expected, atol=1e-4, rtol=0)
    assert (expected.abs() > 1.0).any()  # the agents move: the check is not vacuous
    # without the prior the same silent decoder predicts standing agents
    plain = HPNet(tiny_config).eval()
    plain.load_state_dict(model.state_dict())
    with torch.no_grad():
        standing = plain(batch)["proposal"][:, :, 0]
    torch.testing.assert_close(
        standing,
        position[..., None, :].expand_as(expected) * out["valid"][..., None, None],
        atol=1e-4,
        rtol=0,
    )


def test_constant_velocity_modes_prior_is_the_baseline_of_a_silent_decoder(
    tiny_config: HPNetConfig,
) -> None:
    """With ``trajectory_prior="constant_velocity_modes"`` a silent proposal decoder gives, mode
    by mode, the constant-velocity baseline's forecasts (its six speed / turn modes)."""
    config = dataclasses.replace(tiny_config, trajectory_prior="constant_velocity_modes")
    _, batch, out = _silent_proposal_decoder(config, seed=3)
    baseline = constant_velocity(batch, num_modes=config.num_modes)["trajectory"]
    valid = out["valid"][:, :, None, :, None, None]
    torch.testing.assert_close(out["proposal"], baseline * valid, atol=1e-3, rtol=0)
    endpoints = out["proposal"][..., -1, :]
    assert (endpoints[:, :, 0] - endpoints[:, :, 5]).abs().max() > 1.0  # the modes differ
    with pytest.raises(ValueError, match="6 modes"):
        dataclasses.replace(config, num_modes=8)
