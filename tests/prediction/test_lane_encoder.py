"""The map encoder's switches (issue 11): lane bound polylines (``lane_boundaries``) and
multi-hop predecessor / successor relations (``lane_hops``), and that with both off the model is
the one every earlier checkpoint was made with."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from envs import LaneGraph, Lanelet
from hpnet_marl.checkpoint import load_hpnet
from prediction import HPNet, HPNetConfig
from prediction.batch import (
    LANE_POINTS,
    RELATION_LEFT,
    RELATION_NONE,
    RELATION_PREDECESSOR,
    RELATION_RIGHT,
    RELATION_SUCCESSOR,
)
from prediction.data import scene_to_sample
from prediction.encoders import LaneEncoder, lane_hop_relations
from prediction.geometry import rotate
from prediction.synthetic import random_batch, random_lane_graph, random_scene
from tests.prediction.output_probe import assert_output_probe

NONE, PRED, SUCC = RELATION_NONE, RELATION_PREDECESSOR, RELATION_SUCCESSOR


def _chain(count: int) -> torch.Tensor:
    """``[1, count, count]`` one-hop relations of a chain 0 -> 1 -> ... -> count - 1."""
    relation = torch.zeros(1, count, count, dtype=torch.long)
    for i in range(count - 1):
        relation[0, i, i + 1] = SUCC
        relation[0, i + 1, i] = PRED
    return relation


def test_hops_on_a_chain() -> None:
    """A -> B -> C -> D: A-C is 2 hops, A-D 3; with 2 hops A and D are unrelated."""
    relation = _chain(4)
    mask = torch.ones(1, 4, dtype=torch.bool)
    code, hop = lane_hop_relations(relation, mask, 3)
    a, b, c, d = range(4)
    assert code[0, a].tolist() == [NONE, SUCC, SUCC, SUCC]
    assert hop[0, a].tolist() == [0, 1, 2, 3]
    assert code[0, d].tolist() == [PRED, PRED, PRED, NONE]
    assert hop[0, d].tolist() == [3, 2, 1, 0]
    assert (code[0, b, c], hop[0, b, c], code[0, c, a], hop[0, c, a]) == (SUCC, 1, PRED, 2)
    code2, hop2 = lane_hop_relations(relation, mask, 2)
    assert (code2[0, a, d], hop2[0, a, d], code2[0, d, a]) == (NONE, 0, NONE)
    assert (code2[0, a, c], hop2[0, a, c]) == (SUCC, 2)
    assert torch.equal(code2, torch.where(hop <= 2, code, 0))
    # one hop: the relations unchanged
    code1, hop1 = lane_hop_relations(relation, mask, 1)
    assert torch.equal(code1, relation) and torch.equal(hop1, (relation > 0).long())


def test_hops_keep_neighbours_skip_masked_lanes_and_take_the_shortest_loop_way() -> None:
    relation = _chain(4)
    relation[0, 0, 2] = RELATION_LEFT  # a (made-up) neighbour relation wins over a 2-hop one
    relation[0, 2, 0] = RELATION_RIGHT
    code, hop = lane_hop_relations(relation, torch.ones(1, 4, dtype=torch.bool), 3)
    assert (code[0, 0, 2], hop[0, 0, 2], code[0, 2, 0]) == (RELATION_LEFT, 1, RELATION_RIGHT)
    assert (code[0, 0, 3], hop[0, 0, 3]) == (SUCC, 3)  # still reached through lane 1 and 2
    # an occluded (masked) lane breaks the chain
    mask = torch.tensor([[True, False, True, True]])
    code, hop = lane_hop_relations(_chain(4), mask, 3)
    assert code[0, 0, 2:].tolist() == [NONE, NONE] and code[0, 3, 0] == NONE
    # a loop of 5 lanes (a roundabout): each pair by its fewest hops, never a lane to itself
    ring = torch.zeros(1, 5, 5, dtype=torch.long)
    for i in range(5):
        ring[0, i, (i + 1) % 5] = SUCC
        ring[0, (i + 1) % 5, i] = PRED
    code, hop = lane_hop_relations(ring, torch.ones(1, 5, dtype=torch.bool), 4)
    assert code[0, 0].tolist() == [NONE, SUCC, SUCC, PRED, PRED]
    assert hop[0, 0].tolist() == [0, 1, 2, 2, 1]
    assert (torch.diagonal(code, dim1=1, dim2=2) == NONE).all()


def _straight_lanelet(lanelet_id: int, y: float, successors: tuple[int, ...] = ()) -> Lanelet:
    line = np.array([[0.0, y], [10.0, y]])
    return Lanelet(
        id=lanelet_id,
        centerline=line,
        left_bound=np.array([[0.0, y + 1.0], [4.0, y + 1.0], [10.0, y + 2.0]]),
        right_bound=line - np.array([0.0, 1.5]),
        length=10.0,
        type="lanelet",
        subtype="road",
        successors=successors,
        predecessors=(),
        left=None,
        right=None,
    )


def test_bound_points_are_resampled_in_the_scene_frame() -> None:
    graph = LaneGraph(name="bounds", lanelets={1: _straight_lanelet(1, 0.0)})
    rng = np.random.default_rng(0)
    scene = dataclasses.replace(random_scene(rng, 2, 12), lane_graph=graph)
    sample = scene_to_sample(scene, lane_radius=None)
    origin = sample["origin"].numpy()
    lane = sample["lane"]
    assert lane["left_bound"].shape == lane["right_bound"].shape == (1, LANE_POINTS, 2)
    assert lane["left_bound"].dtype == torch.float32
    # the left bound (length 4 + sqrt(37) m) at 11 equal arc-length steps
    total = 4.0 + np.sqrt(37.0)
    s = np.linspace(0.0, total, LANE_POINTS)
    along = np.where(s <= 4.0, s, 4.0 + (s - 4.0) * 6.0 / np.sqrt(37.0))
    lateral = np.where(s <= 4.0, 1.0, 1.0 + (s - 4.0) / np.sqrt(37.0))
    expected = np.stack([along, lateral], -1) - origin
    np.testing.assert_allclose(lane["left_bound"][0].numpy(), expected, atol=1e-4)
    right = np.stack([np.linspace(0.0, 10.0, LANE_POINTS), np.full(LANE_POINTS, -1.5)], -1)
    np.testing.assert_allclose(lane["right_bound"][0].numpy(), right - origin, atol=1e-4)


def test_left_bound_lies_left_of_the_lane_on_a_curved_road() -> None:
    rng = np.random.default_rng(3)
    graph = random_lane_graph(rng, num_lanes=2, num_segments=3, curvature=0.008)
    lane = scene_to_sample(random_scene(rng, 3, lane_graph=graph), lane_radius=None)["lane"]
    direction = torch.stack([torch.cos(lane["heading"]), torch.sin(lane["heading"])], -1)
    middle = LANE_POINTS // 2
    for key, sign in (("left_bound", 1.0), ("right_bound", -1.0)):
        offset = lane[key][:, middle] - lane["points"][:, middle]  # [M, 2]
        cross = direction[:, 0] * offset[:, 1] - direction[:, 1] * offset[:, 0]
        torch.testing.assert_close(cross, torch.full_like(cross, sign * 1.75), atol=2e-3, rtol=0)


def _encoder(boundaries: bool, hops: int) -> LaneEncoder:
    torch.manual_seed(0)
    return LaneEncoder(16, 2, 7, 5, 1, 0.0, 2, boundaries=boundaries, hops=hops).eval()


def _moved(lane: TensorDict, angle: float, shift: tuple[float, float]) -> TensorDict:
    out = lane.clone()
    a, c = torch.tensor(angle), torch.tensor(shift)
    for key in ("position", "points", "left_bound", "right_bound"):
        out[key] = rotate(lane[key], a) + c
    out["heading"] = lane["heading"] + a
    return out


def test_bounds_are_read_in_the_lanes_frame_and_only_when_switched_on() -> None:
    lane = random_batch(np.random.default_rng(2), batch_size=2, num_agents=3)["lane"]
    with torch.no_grad():
        on, off = _encoder(True, 1), _encoder(False, 1)
        embedding = on.encode(lane)
        # lane-frame features: a rigid motion of the map changes no lane embedding
        moved = on.encode(_moved(lane, 2.1, (-300.0, 45.0)))
        torch.testing.assert_close(moved, embedding, atol=1e-4, rtol=0)
        # a bound that moves within the lane's frame changes that lane's embedding
        wider = lane.clone()
        wider["left_bound"] = lane["left_bound"] + 0.5 * (lane["left_bound"] - lane["points"])
        assert (on.encode(wider) - embedding).abs().amax(-1)[lane["mask"]].min() > 1e-3
        # left and right are told apart (the polyline-kind embedding)
        swapped = lane.clone()
        swapped["left_bound"], swapped["right_bound"] = lane["right_bound"], lane["left_bound"]
        assert (on.encode(swapped) - embedding).abs().amax(-1)[lane["mask"]].min() > 1e-3
        # without the switch the bounds are not read
        assert torch.equal(off.encode(wider), off.encode(lane))
    with pytest.raises(ValueError, match="left_bound"):
        on(
            *(lane[k] for k in ("position", "heading", "length", "type", "points", "mask")),
            lane["relation"],
        )


def test_hops_reach_further_lanes() -> None:
    """On one lane of 4 lanelets, changing the last lanelet's geometry reaches the first only
    through a 3-hop relation (one lane -> lane layer)."""
    rng = np.random.default_rng(1)
    graph = random_lane_graph(rng, num_lanes=1, num_segments=4, curvature=0.0)
    lane = scene_to_sample(random_scene(rng, 2, lane_graph=graph), lane_radius=None)["lane"]
    lane = lane.unsqueeze(0)
    changed = lane.clone()
    changed["length"] = lane["length"].clone()
    changed["length"][0, 3] += 20.0
    with torch.no_grad():
        for hops, reached in ((1, False), (2, False), (3, True)):
            encoder = _encoder(False, hops)
            first = (encoder.encode(changed) - encoder.encode(lane))[0, 0]
            assert (first.abs().max() > 1e-4) == reached, hops


def test_defaults_create_no_new_parameter_and_ignore_the_bounds(tiny_config: HPNetConfig) -> None:
    names = {name for name, _ in HPNet(tiny_config).named_parameters()}
    both = dataclasses.replace(tiny_config, lane_boundaries=True, lane_hops=3)
    added = {name for name, _ in HPNet(both).named_parameters()} - names
    assert added == {"lane_encoder.polyline_embedding.weight", "lane_encoder.hop_embedding.weight"}
    batch = random_batch(np.random.default_rng(4), batch_size=2, num_agents=(2, 4))
    without = batch.clone()
    del without["lane", "left_bound"], without["lane", "right_bound"]
    torch.manual_seed(0)
    model = HPNet(tiny_config).eval()
    with torch.no_grad():
        a, b = model(batch), model(without)
    for key in ("proposal", "trajectory", "logits"):
        assert torch.equal(a[key], b[key]), key


OLD_PROCEDURAL_CHECKPOINT = Path(__file__).parent / "fixtures" / "procedural_2b373f8.pt"
"""The procedural checkpoint shipped from 2b373f8 until issue 14 (a weights-only export without
format or digest keys, made before the lane switches existed)."""


def test_old_procedural_checkpoint_gives_its_former_outputs(batch: TensorDict) -> None:
    """The procedural checkpoint shipped before issue 14 (made before the switches existed)
    loads with their defaults and gives the outputs that the code before them printed (commit
    39a7185; equal bit for bit on the project's machine, checked to 1e-5 m / 1e-6 here)."""
    model = load_hpnet(OLD_PROCEDURAL_CHECKPOINT)
    assert not model.config.lane_boundaries and model.config.lane_hops == 1
    with torch.no_grad():
        out = model(batch)
    logits = [1.943828, 2.308288, -3.140831, -2.7157, -3.14834, -2.561648]
    trajectory = [
        [12.38623, 51.6978],
        [4.11615, 22.15316],
        [0.0, 0.0],
        [6.94564, 20.36778],
        [0.0, 0.0],
        [-4.97081, 1.7679],
        [0.0, 0.0],
    ]
    proposal = [
        [-5.83386, 5.7425],
        [16.28427, -21.42113],
        [-2.00029, 1.20696],
        [21.02499, -15.76794],
    ]
    assert_output_probe(out, logits=logits, trajectory=trajectory, proposal=proposal)


def test_config_checks_lane_hops() -> None:
    with pytest.raises(ValueError, match="lane_hops"):
        HPNetConfig(lane_hops=0)
