"""scene_to_sample and collate_scenes: keys, shapes, dtypes of prediction/batch.py, and values on a
hand-built scene."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from envs import Agents, AgentType, LaneGraph, Lanelet, Scene
from prediction.batch import (
    FUTURE_STEPS,
    HISTORY_STEPS,
    LANE_POINTS,
    LANE_SUBTYPES,
    RELATION_LEFT,
    RELATION_NONE,
    RELATION_PREDECESSOR,
    RELATION_RIGHT,
    RELATION_SUCCESSOR,
)
from prediction.data import collate_scenes, resample_polyline, scene_to_sample
from prediction.synthetic import random_scene

# key -> (dtype, shape after the batch dims, with N agents, M lanes, T_all frames)
AGENT_SPEC = {
    "position": (torch.float32, ("T_all", 2)),
    "velocity": (torch.float32, ("T_all", 2)),
    "heading": (torch.float32, ("T_all",)),
    "valid": (torch.bool, ("T_all",)),
    "length": (torch.float32, ()),
    "width": (torch.float32, ()),
    "type": (torch.int64, ()),
    "track_id": (torch.int64, ()),
    "mask": (torch.bool, ()),
    "predict": (torch.bool, ()),
    "interest": (torch.bool, ()),
    "target": (torch.float32, (HISTORY_STEPS, FUTURE_STEPS, 2)),
    "target_valid": (torch.bool, (HISTORY_STEPS, FUTURE_STEPS)),
}
LANE_SPEC = {
    "position": (torch.float32, (2,)),
    "heading": (torch.float32, ()),
    "length": (torch.float32, ()),
    "type": (torch.int64, ()),
    "points": (torch.float32, (LANE_POINTS, 2)),
    "left_bound": (torch.float32, (LANE_POINTS, 2)),
    "right_bound": (torch.float32, (LANE_POINTS, 2)),
    "mask": (torch.bool, ()),
    "relation": (torch.int64, ("M",)),
}


def _lanelet(
    lanelet_id: int, centerline: list[tuple[float, float]], subtype: str = "road", **relations
) -> Lanelet:
    line = np.array(centerline, dtype=float)
    return Lanelet(
        id=lanelet_id,
        centerline=line,
        left_bound=line + np.array([0.0, 1.5]),
        right_bound=line - np.array([0.0, 1.5]),
        length=float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum()),
        type="lanelet",
        subtype=subtype,
        successors=relations.get("successors", ()),
        predecessors=relations.get("predecessors", ()),
        left=relations.get("left"),
        right=relations.get("right"),
    )


def hand_scene(num_frames: int = 40) -> Scene:
    """Lanelets 1 (x 0..10 on y=0) -> 2 (an L: to (14, 0) then (14, 8)); 3 (y=3, crosswalk) left
    of 1; 4 far away. Agent "7" at (f, 0); pedestrian "P4" at (2f, 4), unseen at frames 0-2, 25."""
    graph = LaneGraph(
        name="hand",
        lanelets={
            1: _lanelet(1, [(0, 0), (10, 0)], successors=(2,), left=3),
            2: _lanelet(2, [(10, 0), (14, 0), (14, 8)]),  # predecessor given only by lanelet 1
            3: _lanelet(3, [(0, 3), (10, 3)], subtype="crosswalk", right=1),
            4: _lanelet(4, [(1000, 1000), (1010, 1000)], subtype="parking"),
        },
    )
    f = np.arange(num_frames, dtype=float)
    position = np.stack([np.stack([f, 0 * f], -1), np.stack([2 * f, 0 * f + 4], -1)])
    velocity = np.stack(
        [np.tile([10.0, 0.0], (num_frames, 1)), np.tile([20.0, 0.0], (num_frames, 1))]
    )
    heading = np.stack([np.full(num_frames, 0.3), np.full(num_frames, -0.2)])
    valid = np.ones((2, num_frames), dtype=bool)
    valid[1, :3] = False
    if num_frames > 25:
        valid[1, 25] = False
    position[~valid] = 0.0
    velocity[~valid] = 0.0
    heading[~valid] = 0.0
    agents = Agents(
        track_ids=("7", "P4"),
        agent_type=np.array([AgentType.CAR, AgentType.PEDESTRIAN_BICYCLE], dtype=np.int8),
        position=position,
        velocity=velocity,
        heading=heading,
        valid=valid,
        length=np.array([4.5, 1.0]),
        width=np.array([1.8, 1.0]),
        predict=np.array([True, False]),
        interest=np.array([False, True]),
    )
    return Scene(
        scenario="hand",
        lane_graph=graph,
        agents=agents,
        frame_ids=np.arange(num_frames, dtype=np.int64),
        case_id=17,
    )


def _check_spec(td, spec: dict, batch: tuple[int, ...], sizes: dict[str, int]) -> None:
    assert set(td.keys()) == set(spec)
    for key, (dtype, tail) in spec.items():
        shape = (*batch, *(sizes.get(d, d) for d in tail))
        assert td[key].dtype == dtype, key
        assert tuple(td[key].shape) == shape, key


def test_sample_keys_shapes_dtypes() -> None:
    sample = scene_to_sample(hand_scene())
    assert sample.batch_size == torch.Size([])
    assert set(sample.keys()) == {"origin", "case_id", "scenario", "agent", "lane"}
    assert sample["origin"].dtype == torch.float64 and sample["origin"].shape == (2,)
    assert sample["case_id"].dtype == torch.int64 and sample["case_id"].shape == ()
    assert sample["scenario"] == "hand"
    _check_spec(sample["agent"], AGENT_SPEC, (2,), {"T_all": 40})
    _check_spec(sample["lane"], LANE_SPEC, (3,), {"M": 3})


def test_hand_scene_agent_values() -> None:
    sample = scene_to_sample(hand_scene())
    origin = np.array([(9 + 18) / 2, (0 + 4) / 2])  # both observed at frame 9
    np.testing.assert_allclose(sample["origin"].numpy(), origin)
    assert int(sample["case_id"]) == 17
    agent = sample["agent"]
    f = np.arange(40)
    np.testing.assert_allclose(agent["position"][0].numpy(), np.stack([f - 13.5, 0 * f - 2], -1))
    np.testing.assert_allclose(agent["position"][1, 3].numpy(), [6 - 13.5, 2])
    assert agent["position"][1, :3].abs().sum() == 0 and agent["position"][1, 25].abs().sum() == 0
    np.testing.assert_allclose(agent["velocity"][1, 10].numpy(), [20, 0])
    np.testing.assert_allclose(agent["heading"][0].numpy(), 0.3, rtol=1e-6)
    assert agent["valid"][1].tolist() == [f not in (0, 1, 2, 25) for f in range(40)]
    assert agent["track_id"].tolist() == [7, -4]
    assert agent["type"].tolist() == [AgentType.CAR, AgentType.PEDESTRIAN_BICYCLE]
    np.testing.assert_allclose(agent["length"].numpy(), [4.5, 1.0])
    np.testing.assert_allclose(agent["width"].numpy(), [1.8, 1.0])
    assert agent["predict"].tolist() == [True, False]
    assert agent["interest"].tolist() == [False, True]
    assert agent["mask"].tolist() == [True, True]


def test_targets_are_the_next_thirty_frames() -> None:
    agent = scene_to_sample(hand_scene())["agent"]
    for t in (0, 4, 9):
        frames = np.arange(t + 1, t + 31)
        np.testing.assert_allclose(agent["target"][0, t, :, 0].numpy(), frames - 13.5)
        np.testing.assert_allclose(agent["target"][0, t, :, 1].numpy(), -2.0)
        np.testing.assert_allclose(
            agent["target"][1, t, :, 0].numpy(),
            np.where(np.isin(frames, [1, 2, 25]), 0.0, 2 * frames - 13.5),
        )
    assert agent["target_valid"][0].all()
    # agent 1 is unseen at frames 1, 2 and 25
    assert (~agent["target_valid"][1, 0]).nonzero().flatten().tolist() == [0, 1, 24]
    assert (~agent["target_valid"][1, 5]).nonzero().flatten().tolist() == [19]
    assert (~agent["target_valid"][1, 9]).nonzero().flatten().tolist() == [15]


def test_hand_scene_lane_values() -> None:
    lane = scene_to_sample(hand_scene())["lane"]  # lanelet 4 is >100 m from every agent
    origin = np.array([13.5, 2.0])
    np.testing.assert_allclose(
        lane["position"].numpy(), np.array([[5, 0], [14, 2], [5, 3]]) - origin, atol=1e-5
    )
    np.testing.assert_allclose(lane["heading"].numpy(), [0, math.pi / 2, 0], atol=1e-6)
    np.testing.assert_allclose(lane["length"].numpy(), [10, 12, 10])
    assert lane["type"].tolist() == [LANE_SUBTYPES.index(x) for x in ("road", "road", "crosswalk")]
    np.testing.assert_allclose(
        lane["points"][0].numpy(), np.stack([np.arange(11.0), np.zeros(11)], -1) - origin, atol=1e-5
    )
    # lanelet 2 (length 12) resampled every 1.2 m: 4 m along x, then up
    np.testing.assert_allclose(
        lane["points"][1, 3].numpy(), np.array([13.6, 0]) - origin, atol=1e-5
    )
    np.testing.assert_allclose(
        lane["points"][1, 4].numpy(), np.array([14, 0.8]) - origin, atol=1e-5
    )
    np.testing.assert_allclose(lane["points"][1, 10].numpy(), np.array([14, 8]) - origin, atol=1e-5)
    # bounds: the centerline shifted by +-1.5 m in y, resampled the same way
    for key, dy in (("left_bound", 1.5), ("right_bound", -1.5)):
        shift = np.array([0.0, dy])
        np.testing.assert_allclose(lane[key][0], lane["points"][0] + shift, atol=1e-5)
        np.testing.assert_allclose(lane[key][1, 0].numpy(), [10, dy] - origin, atol=1e-5)
        np.testing.assert_allclose(lane[key][1, 10].numpy(), [14, 8 + dy] - origin, atol=1e-5)
    expected = np.full((3, 3), RELATION_NONE)
    expected[0, 1] = RELATION_SUCCESSOR
    expected[1, 0] = RELATION_PREDECESSOR  # from lanelet 1's successor list
    expected[0, 2] = RELATION_LEFT
    expected[2, 0] = RELATION_RIGHT
    np.testing.assert_array_equal(lane["relation"].numpy(), expected)
    assert lane["mask"].all()


@pytest.mark.parametrize(
    ("radius", "kept"),
    [(0.5, [0]), (1.5, [0, 1, 2]), (None, [0, 1, 2, 3])],  # nearest vertices: 0, 1, 1, >900 m
)
def test_lane_radius_selects_by_centerline_vertex(radius: float | None, kept: list[int]) -> None:
    lane = scene_to_sample(hand_scene(), lane_radius=radius)["lane"]
    lengths = [10, 12, 10, 10]
    np.testing.assert_allclose(lane["length"].numpy(), [lengths[i] for i in kept])
    if radius is None:
        assert lane["type"][3] == LANE_SUBTYPES.index("other")  # "parking" is not in the list


def test_short_scene_has_no_targets_and_origin_at_last_frame() -> None:
    sample = scene_to_sample(hand_scene(num_frames=6))
    assert {"target", "target_valid"}.isdisjoint(sample["agent"].keys())
    np.testing.assert_allclose(sample["origin"].numpy(), [(5 + 10) / 2, 2])  # frame 5
    assert sample["agent", "position"].shape == (2, 6, 2)
    with pytest.raises(ValueError, match="40 frames"):
        scene_to_sample(hand_scene(num_frames=20), with_future=True)
    assert {"target"}.isdisjoint(scene_to_sample(hand_scene(), with_future=False)["agent"].keys())


def test_bad_track_id_names_the_scene() -> None:
    scene = hand_scene()
    agents = Agents(**{**scene.agents.__dict__, "track_ids": ("7", "x9")})
    bad = Scene(
        scenario="hand",
        lane_graph=scene.lane_graph,
        agents=agents,
        frame_ids=scene.frame_ids,
        case_id=3,
    )
    with pytest.raises(ValueError, match=r"'hand' case 3: track id 'x9'"):
        scene_to_sample(bad)


def test_resample_polyline_skips_repeated_vertices() -> None:
    points, direction = resample_polyline(
        np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 2.0], [2.0, 2.0]]), np.array([0.0, 0.25, 0.75, 1.0])
    )
    np.testing.assert_allclose(points, [[0, 0], [0, 1], [1, 2], [2, 2]])
    np.testing.assert_allclose(direction, [math.pi / 2, math.pi / 2, 0, 0])


def test_positions_plus_origin_are_map_positions() -> None:
    scene = random_scene(np.random.default_rng(3), 9)
    sample = scene_to_sample(scene)
    valid = scene.agents.valid
    back = sample["agent", "position"].double().numpy() + sample["origin"].numpy()
    np.testing.assert_allclose(back[valid], scene.agents.position[valid], atol=1e-3)


def test_collate_pads_agents_and_lanes() -> None:
    rng = np.random.default_rng(0)
    small = scene_to_sample(hand_scene())  # 2 agents, 3 lanes
    big = scene_to_sample(random_scene(rng, 5))
    n, m = 5, max(3, big["lane"].batch_size[0])
    batch = collate_scenes([small, big])
    assert batch.batch_size == torch.Size([2])
    assert batch["agent"].batch_size == torch.Size([2, n])
    assert batch["lane"].batch_size == torch.Size([2, m])
    _check_spec(batch["agent"], AGENT_SPEC, (2, n), {"T_all": 40})
    _check_spec(batch["lane"], LANE_SPEC, (2, m), {"M": m})
    assert batch["agent", "mask"].sum(1).tolist() == [2, 5]
    assert batch["lane", "mask"].sum(1).tolist() == [3, big["lane"].batch_size[0]]
    assert batch["scenario"] == ["hand", "synthetic"]
    assert batch["case_id"].tolist() == [17, 0]
    torch.testing.assert_close(batch["agent", "target"][0, :2], small["agent", "target"])
    assert batch["agent", "target"][0, 2:].abs().sum() == 0
    assert not batch["agent", "valid"][0, 2:].any()
    torch.testing.assert_close(batch["lane", "relation"][0, :3, :3], small["lane", "relation"])
    assert batch["lane", "relation"][0, 3:].abs().sum() == 0
    assert batch["lane", "relation"][0, :, 3:].abs().sum() == 0
    torch.testing.assert_close(batch[1]["agent"].exclude("mask"), big["agent"].exclude("mask"))


def test_collate_rejects_mixed_samples() -> None:
    with pytest.raises(ValueError, match="frame counts"):
        collate_scenes([scene_to_sample(hand_scene()), scene_to_sample(hand_scene(10))])
    with pytest.raises(ValueError, match="targets"):
        collate_scenes(
            [scene_to_sample(hand_scene()), scene_to_sample(hand_scene(), with_future=False)]
        )
    with pytest.raises(ValueError, match="no samples"):
        collate_scenes([])


def test_collate_as_dataloader_collate_fn() -> None:
    rng = np.random.default_rng(1)
    samples = [scene_to_sample(random_scene(rng, n)) for n in (3, 6, 4)]
    batches = list(DataLoader(samples, batch_size=2, collate_fn=collate_scenes))
    assert [b.batch_size[0] for b in batches] == [2, 1]
    assert batches[0]["agent", "mask"].sum(1).tolist() == [3, 6]


def test_scene_far_from_every_lane_has_no_lanes_and_collates() -> None:
    scene = hand_scene()
    moved = dataclasses.replace(
        scene.agents, position=scene.agents.position + np.array([0.0, 400.0])
    )
    far = scene_to_sample(dataclasses.replace(scene, agents=moved))  # >= 390 m from every lane
    assert far["lane"].batch_size == torch.Size([0])
    assert far["lane", "points"].shape == (0, LANE_POINTS, 2)
    assert far["lane", "relation"].shape == (0, 0)
    batch = collate_scenes([far, scene_to_sample(hand_scene())])
    assert batch["lane", "mask"].tolist() == [[False] * 3, [True] * 3]
    assert batch["lane", "relation"][0].abs().sum() == 0
    assert collate_scenes([far, far])["lane"].batch_size == torch.Size([2, 0])


def test_synthetic_relations_are_consistent() -> None:
    from prediction.synthetic import random_lane_graph

    graph = random_lane_graph(np.random.default_rng(2), num_lanes=3, num_segments=4)
    sample = scene_to_sample(
        random_scene(np.random.default_rng(2), 4, lane_graph=graph), lane_radius=None
    )
    rel = sample["lane", "relation"]
    assert torch.equal(rel == RELATION_SUCCESSOR, (rel == RELATION_PREDECESSOR).T)
    assert torch.equal(rel == RELATION_LEFT, (rel == RELATION_RIGHT).T)
    # 3 lanes x 3 links of 4 segments; 2 neighbour pairs x 4 segments
    assert int((rel == RELATION_SUCCESSOR).sum()) == 9
    assert int((rel == RELATION_LEFT).sum()) == 8
    # consecutive lanelets of one lane meet: last point of one is the first of the next
    points = sample["lane", "points"]
    torch.testing.assert_close(points[0, -1], points[1, 0])


def test_random_scene_is_seeded_and_plausible() -> None:
    a = random_scene(np.random.default_rng(11), 12, partial_fraction=0.5)
    b = random_scene(np.random.default_rng(11), 12, partial_fraction=0.5)
    np.testing.assert_array_equal(a.agents.position, b.agents.position)
    assert a.agents.valid[0].all() and a.agents.predict[0]
    np.testing.assert_array_equal(a.agents.predict, a.agents.valid.all(axis=1))
    assert (a.agents.valid.sum(axis=1) >= 2).all()
    invalid = ~a.agents.valid
    assert not a.agents.position[invalid].any() and not a.agents.heading[invalid].any()
    cars = a.agents.agent_type == 0
    speed = np.hypot(*np.moveaxis(a.agents.velocity, -1, 0))
    assert speed[cars][a.agents.valid[cars]].max() < 17.0
    # a moving car's heading is its direction of travel
    moving = a.agents.valid & (speed > 1.0)
    direction = np.arctan2(a.agents.velocity[..., 1], a.agents.velocity[..., 0])
    np.testing.assert_allclose(np.cos(a.agents.heading - direction)[moving], 1.0, atol=1e-9)
    # every car stays within a lane width of some lane centerline
    sample = scene_to_sample(a, lane_radius=None)
    points = sample["lane", "points"].reshape(-1, 2).double()
    car_points = sample["agent", "position"][torch.from_numpy(cars)].double()
    car_valid = sample["agent", "valid"][torch.from_numpy(cars)]
    nearest = torch.cdist(car_points[car_valid], points).min(dim=1).values
    assert nearest.max() < 3.5
