"""Streaming inference: exactly the batched forward's last-step output at every frame, with
agents entering, leaving and coming back; bounded caches; input checks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from envs.scene import Scene
from prediction import HPNet, HPNetConfig
from prediction.data import collate_scenes, scene_to_sample
from prediction.streaming import StreamFrame, StreamingHPNet
from prediction.synthetic import random_scene

FRAMES = 32


def _churning_scene(seed: int) -> Scene:
    """8 agents over 32 frames: some leave, enter, pause briefly, or come back after longer
    than the cache window (their slot is reused by a newcomer meanwhile)."""
    scene = random_scene(np.random.default_rng(seed), 8, FRAMES, partial_fraction=0.0)
    valid = np.zeros((8, FRAMES), dtype=bool)
    valid[0] = True
    valid[1, :12] = True
    valid[2, 5:] = True
    valid[3, 3:9] = True
    valid[3, 24:] = True
    valid[4, 20:] = True
    valid[5, 10:15] = True
    valid[5, 17:] = True
    valid[6] = True
    valid[7, 1:] = True
    a = scene.agents
    agents = dataclasses.replace(
        a,
        valid=valid,
        position=np.where(valid[..., None], a.position, 0.0),
        velocity=np.where(valid[..., None], a.velocity, 0.0),
        heading=np.where(valid, a.heading, 0.0),
    )
    return dataclasses.replace(scene, agents=agents)


def _frame(scene: Scene, t: int) -> tuple[np.ndarray, StreamFrame]:
    """The scene's agent indices observed at frame ``t`` and that frame."""
    return np.flatnonzero(scene.agents.valid[:, t]), StreamFrame.at(scene, t)


def _stream_for(model: HPNet, sample: TensorDict) -> StreamingHPNet:
    """A stream on the sample's lanes, in the sample's scene frame."""
    origin = sample["origin"]
    lanes = sample["lane"].clone()
    for key in ("position", "points", "left_bound", "right_bound"):
        lanes[key] = lanes[key].double() + origin
    stream = StreamingHPNet(model)
    stream.set_map(lanes, origin=origin.numpy())
    return stream


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"temporal_span": 3, "hp_span": 6},
        {"temporal_span": 7, "hp_span": 2, "use_mode_attention": False},
        {"use_hp_attention": False, "output_mode": "marginal"},
        {"refine_frame": "midpoint"},
        {"refine_frame": "midpoint", "temporal_span": 3, "hp_span": 6},
        {"refine_frame": "midpoint", "temporal_span": 7, "hp_span": 2, "use_mode_attention": False},
        {"refine_frame": "midpoint", "use_hp_attention": False, "output_mode": "marginal"},
        {"refine_frame": "midpoint", "use_agent_attention": False, "temporal_span": 0},
        {"lane_boundaries": True, "lane_hops": 3},
        {"lane_boundaries": True, "lane_hops": 3, "refine_frame": "midpoint"},
        {"trajectory_prior": "constant_velocity", "refine_frame": "midpoint"},
        {"trajectory_prior": "constant_velocity_modes"},
    ],
)
def test_stream_equals_batched_forward_every_frame(
    tiny_config: HPNetConfig, changes: dict[str, object]
) -> None:
    torch.manual_seed(1)
    model = HPNet(dataclasses.replace(tiny_config, **changes)).eval()
    scene = _churning_scene(seed=3)
    sample = scene_to_sample(scene, with_future=False)
    with torch.no_grad():
        batched = model(collate_scenes([sample]))
    stream = _stream_for(model, sample)
    origin = sample["origin"]
    worst = 0.0
    for t in range(FRAMES):
        idx, frame = _frame(scene, t)
        out = stream.step(frame)
        assert out.track_ids == tuple(frame.track_ids)
        expected = batched["trajectory"][0, t][:, idx].double() + origin
        worst = max(worst, (out.trajectory - expected).abs().max().item())
        expected = batched["proposal"][0, t][:, idx].double() + origin
        worst = max(worst, (out.proposal - expected).abs().max().item())
        logits = batched["logits"][0, t]
        logits = logits[idx] if logits.dim() == 2 else logits
        worst = max(worst, (out.logits - logits).abs().max().item())
        assert torch.allclose(out.probs.sum(-1), torch.ones(()), atol=1e-6)
    assert worst <= 1e-4


@pytest.mark.parametrize("refine_frame", ["current", "midpoint"])
def test_small_config_stream_equals_batched(small_config: HPNetConfig, refine_frame: str) -> None:
    torch.manual_seed(2)
    model = HPNet(dataclasses.replace(small_config, refine_frame=refine_frame)).eval()
    scene = _churning_scene(seed=5)
    sample = scene_to_sample(scene, with_future=False)
    with torch.no_grad():
        batched = model(collate_scenes([sample]))
    stream = _stream_for(model, sample)
    for t in range(FRAMES):
        idx, frame = _frame(scene, t)
        out = stream.step(frame)
        expected = batched["trajectory"][0, t][:, idx].double() + sample["origin"]
        assert (out.trajectory - expected).abs().max() <= 1e-4, t
        assert (out.logits - batched["logits"][0, t]).abs().max() <= 1e-4, t


def test_caches_stay_bounded_on_a_long_stream(tiny_model: HPNet) -> None:
    scene = random_scene(np.random.default_rng(9), 1, 2)
    stream = StreamingHPNet(tiny_model)
    stream.set_map(scene.lane_graph)
    rng = np.random.default_rng(0)
    window = stream.window
    shapes_at_40 = None
    for t in range(90):
        # a new agent every frame, each observed for 6 frames: ids never repeat
        ids = [f"{i}" for i in range(max(0, t - 5), t + 1)]
        count = len(ids)
        frame = StreamFrame(
            track_ids=ids,
            position=rng.normal(0.0, 20.0, (count, 2)),
            velocity=rng.normal(0.0, 5.0, (count, 2)),
            heading=rng.uniform(-3.0, 3.0, count),
            length=np.full(count, 4.5),
            width=np.full(count, 1.8),
            agent_type=np.zeros(count, dtype=np.int64),
        )
        out = stream.step(frame)
        assert torch.isfinite(out.trajectory).all()
        sizes = stream.cache_sizes()
        assert sizes and all(shape[0] == window + 1 for shape in sizes.values())
        # tracks seen in the last window + 1 frames: at most window + 6
        assert all(shape[1] <= window + 6 for shape in sizes.values())
        # the store's slots (the padding slot and free ones too) double from 8
        store = stream.store.sizes()
        assert all(shape[1] <= 2 * (window + 7) for shape in store.values())
        if t == 40:
            shapes_at_40 = sizes, store
    assert (stream.cache_sizes(), stream.store.sizes()) == shapes_at_40
    assert stream.time == 90


def test_reset_and_lane_graph_map(tiny_model: HPNet) -> None:
    scene = _churning_scene(seed=4)
    stream = StreamingHPNet(tiny_model)
    stream.set_map(scene.lane_graph)
    first = [stream.step(_frame(scene, t)[1]) for t in range(12)]
    stream.reset()
    again = [stream.step(_frame(scene, t)[1]) for t in range(12)]
    for a, b in zip(first, again, strict=True):
        assert torch.equal(a.trajectory, b.trajectory)
        assert torch.equal(a.probs, b.probs)
    k, f = tiny_model.config.num_modes, tiny_model.config.future_steps
    assert first[-1].trajectory.shape == (k, len(first[-1].track_ids), f, 2)
    assert first[-1].probs.shape == (k,)
    # predictions start near the agents (map metres, not the internal frame)
    _, frame = _frame(scene, 11)
    start = first[-1].trajectory[:, :, 0]
    assert (start - torch.from_numpy(frame.position)).norm(dim=-1).max() < 50.0


def test_stream_input_errors(tiny_model: HPNet) -> None:
    scene = _churning_scene(seed=4)
    stream = StreamingHPNet(tiny_model)
    _, frame = _frame(scene, 0)
    with pytest.raises(ValueError, match="set_map"):
        stream.step(frame)
    stream.set_map(scene.lane_graph)
    with pytest.raises(ValueError, match="duplicate"):
        stream.step(dataclasses.replace(frame, track_ids=["1"] * len(frame.track_ids)))
    with pytest.raises(ValueError, match="length has"):
        stream.step(dataclasses.replace(frame, length=np.ones(1)))
    with pytest.raises(ValueError, match="lack"):
        stream.set_map({"position": torch.zeros(3, 2)})


def test_map_of_a_model_with_lane_bounds_needs_them(tiny_config: HPNetConfig) -> None:
    model = HPNet(dataclasses.replace(tiny_config, lane_boundaries=True)).eval()
    scene = _churning_scene(seed=4)
    lanes = scene_to_sample(scene, with_future=False)["lane"]
    del lanes["left_bound"]
    with pytest.raises(ValueError, match=r"lack \['left_bound'\]"):
        StreamingHPNet(model).set_map(lanes)
    stream = StreamingHPNet(model)
    stream.set_map(scene.lane_graph)  # a LaneGraph gives the bounds
    assert torch.isfinite(stream.step(_frame(scene, 0)[1]).trajectory).all()
