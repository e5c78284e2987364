"""Several streams in one model call (prediction.streaming.step_streams): each stream's forecast
and cache as if it were stepped alone, with streams on different maps, at different times, with
different and changing track sets."""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pytest
import torch

from envs.scene import Scene
from prediction import HPNet, HPNetConfig
from prediction.streaming import StreamFrame, StreamingHPNet, largest_difference, step_streams
from prediction.synthetic import random_lane_graph, random_scene, stream_case, two_map_scenes

FRAMES = 15
TOLERANCE = 1e-5
"""Largest allowed difference (metres, logits, probabilities, cached keys) between a stream in
a batch and alone, relative to the tensor's largest value where that is above 1
(:func:`_difference`): the batched matmuls may round the last bits differently (seen: 1e-4 m on
trajectories of up to 116 m, on an AMD EPYC)."""


def _difference(value: torch.Tensor, expected: torch.Tensor) -> float:
    """``max |value - expected| / max(1, max |expected|)``."""
    return ((value - expected).abs().max() / expected.abs().max().clamp(min=1.0)).item()


def _churning(scene: Scene, rng: np.random.Generator) -> Scene:
    """``scene`` with each agent present over one random span of frames (some the whole
    scene), so tracks appear and leave; at least one agent present at every frame."""
    count, frames = scene.agents.valid.shape
    start = rng.integers(0, frames // 2, count)
    stop = rng.integers(frames // 2 + 1, frames + 1, count)
    start[0], stop[0] = 0, frames
    valid = (np.arange(frames) >= start[:, None]) & (np.arange(frames) < stop[:, None])
    return dataclasses.replace(scene, agents=dataclasses.replace(scene.agents, valid=valid))


def _scenes() -> list[Scene]:
    """Three streams' scenes: 8 and 5 agents on one 12-lane road, 11 on another 6-lane road."""
    rng = np.random.default_rng(11)
    road = random_lane_graph(rng)
    other = random_lane_graph(rng, num_lanes=2, num_segments=3, curvature=0.01)
    return [
        _churning(random_scene(rng, agents, FRAMES, lane_graph=graph), rng)
        for agents, graph in ((8, road), (5, road), (11, other))
    ]


def _schedule(frame: int) -> tuple[list[int], list[int]]:
    """Which streams are reset before ``frame`` and which are stepped at it: stream 2 starts
    at frame 3, stream 1 is reset at frame 7, stream 0 skips frame 10."""
    reset = [1] if frame == 7 else []
    stepped = [b for b in range(3) if not (b == 2 and frame < 3) and not (b == 0 and frame == 10)]
    return reset, stepped


def _streams(model: HPNet, scenes: list[Scene]) -> list[StreamingHPNet]:
    streams = []
    for scene in scenes:
        stream = StreamingHPNet(model)
        stream.set_map(scene.lane_graph)
        streams.append(stream)
    return streams


def _assert_same_caches(together: StreamingHPNet, single: StreamingHPNet) -> None:
    """Each track's cached rows: the same validity, and where valid the same track state and
    (to float rounding) the same keys and values."""
    caches, expected = together.cached(), single.cached()
    assert caches.keys() == expected.keys()
    for track, rows in caches.items():
        valid = rows["track.valid"]
        assert rows.keys() == expected[track].keys()
        assert torch.equal(valid, expected[track]["track.valid"]), track
        for name, tensor in rows.items():
            other = expected[track][name]
            assert tensor.shape == other.shape, name
            if name.startswith("track."):  # the frames' own values, copied
                assert torch.equal(tensor[valid], other[valid]), name
            elif valid.any():
                assert _difference(tensor[valid], other[valid]) <= TOLERANCE, name


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"refine_frame": "midpoint"},
        {"temporal_span": 3, "hp_span": 6},
        {"temporal_span": 0},
        {"use_hp_attention": False, "output_mode": "marginal"},
    ],
)
def test_batched_streams_equal_each_stream_alone(
    tiny_config: HPNetConfig, changes: dict[str, object]
) -> None:
    torch.manual_seed(3)
    model = HPNet(dataclasses.replace(tiny_config, **changes)).eval()
    scenes = _scenes()
    batched, alone = _streams(model, scenes), _streams(model, scenes)
    worst = 0.0
    for t in range(FRAMES):
        reset, stepped = _schedule(t)
        for b in reset:
            batched[b].reset()
            alone[b].reset()
        frames = [StreamFrame.at(scenes[b], t) for b in stepped]
        together = step_streams([batched[b] for b in stepped], frames)
        for b, frame, out in zip(stepped, frames, together, strict=True):
            expected = alone[b].step(frame)
            assert out.track_ids == expected.track_ids == tuple(frame.track_ids)
            assert out.trajectory.shape == expected.trajectory.shape
            for name in ("trajectory", "proposal", "logits", "probs"):
                worst = max(worst, _difference(getattr(out, name), getattr(expected, name)))
    assert worst <= TOLERANCE
    for together, single in zip(batched, alone, strict=True):
        assert together.time == single.time
        _assert_same_caches(together, single)


def test_streams_at_different_frames_differ(tiny_model: HPNet) -> None:
    # the same scene in two streams, one a frame behind: its forecast is the alone one of its
    # own frame, not its neighbour's
    scene = _scenes()[0]
    first, second = _streams(tiny_model, [scene, scene])
    first.step(StreamFrame.at(scene, 0))
    late, early = step_streams([first, second], [StreamFrame.at(scene, 1)] * 2)
    (alone,) = _streams(tiny_model, [scene])
    reference = alone.step(StreamFrame.at(scene, 1))
    assert _difference(early.trajectory, reference.trajectory) <= TOLERANCE
    assert (late.trajectory - reference.trajectory).abs().max() > 1e-3


def test_step_streams_refuses_bad_batches(tiny_model: HPNet, tiny_config: HPNetConfig) -> None:
    scene = _scenes()[0]
    first, second = _streams(tiny_model, [scene, scene])
    frame = StreamFrame.at(scene, 0)
    with pytest.raises(ValueError, match="2 streams and 1 frames"):
        step_streams([first, second], [frame])
    with pytest.raises(ValueError, match="given twice"):
        step_streams([first, first], [frame, frame])
    (other,) = _streams(HPNet(tiny_config).eval(), [scene])
    with pytest.raises(ValueError, match="share one model"):
        step_streams([first, other], [frame, frame])
    empty = dataclasses.replace(
        frame,
        track_ids=[],
        **{name: getattr(frame, name)[:0] for name in ("position", "velocity", "heading")},
        **{name: getattr(frame, name)[:0] for name in ("length", "width", "agent_type")},
    )
    with pytest.raises(ValueError, match="no agent"):
        step_streams([first, second], [frame, empty])
    assert first.time == second.time == 0 and not first._slots  # a refused batch changes none


def test_largest_difference_is_the_worst_entry_over_outputs(tiny_model: HPNet) -> None:
    scenes = two_map_scenes(2, 3, 4)
    streams = [StreamingHPNet(tiny_model) for _ in scenes]
    for stream, scene in zip(streams, scenes, strict=True):
        stream.set_map(scene.lane_graph)
    outputs = step_streams(streams, [StreamFrame.at(scene, 0) for scene in scenes])
    assert largest_difference(outputs, outputs) == 0.0
    moved = [dataclasses.replace(out, trajectory=out.trajectory.clone()) for out in outputs]
    moved[1].trajectory[0, 0, 0, 0] += 0.25
    moved[0].trajectory[0, 0, 0, 1] -= 0.125
    assert largest_difference(outputs, moved) == pytest.approx(0.25)


def test_two_map_scenes_alternate_two_seeded_maps() -> None:
    scenes = two_map_scenes(3, 4, 5)
    assert [scene.agents.position.shape[:2] for scene in scenes] == [(4, 5)] * 3
    assert scenes[0].lane_graph is scenes[2].lane_graph
    assert scenes[0].lane_graph is not scenes[1].lane_graph
    again = two_map_scenes(3, 4, 5)
    for scene, repeat in zip(scenes, again, strict=True):
        assert np.array_equal(scene.agents.position, repeat.agents.position)
    assert bool(scenes[0].agents.valid.all())  # fully observed


def test_a_new_map_mid_stream_is_batched_anew(tiny_model: HPNet) -> None:
    """The lane batch of the last step is reused only while the same streams step on the same
    maps: a stream given another map is forecast on it, as alone."""
    road, other = _scenes()[0], _scenes()[2]  # different lane graphs
    first, second = _streams(tiny_model, [road, road])
    for t in range(3):
        step_streams([first, second], [StreamFrame.at(road, t)] * 2)
    second.set_map(other.lane_graph)
    (alone,) = _streams(tiny_model, [other])
    for t in range(3):
        _, together = step_streams(
            [first, second], [StreamFrame.at(road, 3 + t), StreamFrame.at(other, t)]
        )
        expected = alone.step(StreamFrame.at(other, t))
        assert _difference(together.trajectory, expected.trajectory) <= TOLERANCE
        assert _difference(together.logits, expected.logits) <= TOLERANCE
    swapped = step_streams([second, first], [StreamFrame.at(other, 3), StreamFrame.at(road, 6)])
    assert _difference(swapped[0].trajectory, alone.step(StreamFrame.at(other, 3)).trajectory) <= (
        TOLERANCE
    )


def test_stream_case_reads_bxn_and_refuses_the_rest() -> None:
    assert stream_case("8x16") == (8, 16) and stream_case("1X30") == (1, 30)
    for bad in ("8", "8x", "x16", "0x5", "2x-1", "8y16"):
        with pytest.raises(argparse.ArgumentTypeError, match="case"):
            stream_case(bad)
