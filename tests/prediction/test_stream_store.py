"""The store the streams of one model share (prediction.stream_store): slots given back and
taken again without one track seeing another's past, the padding slot never valid, and the
refusals."""

from __future__ import annotations

import gc

import numpy as np
import pytest
import torch

from prediction import HPNet
from prediction.stream_store import PADDING_SLOT, StreamStore
from prediction.streaming import StreamFrame, StreamingHPNet, step_streams
from prediction.synthetic import random_scene


def _stream(model: HPNet, scene, store: StreamStore | None = None) -> StreamingHPNet:
    stream = StreamingHPNet(model, store)
    stream.set_map(scene.lane_graph)
    return stream


def test_streams_of_a_model_share_its_store(tiny_model: HPNet) -> None:
    scene = random_scene(np.random.default_rng(0), 3, 4)
    first, second = _stream(tiny_model, scene), _stream(tiny_model, scene)
    assert first.store is second.store
    own = _stream(tiny_model, scene, StreamStore(first.window))
    assert own.store is not first.store
    frame = StreamFrame.at(scene, 0)
    with pytest.raises(ValueError, match="share one store"):
        step_streams([first, own], [frame, frame])
    assert first.time == own.time == 0  # refused before anything changed
    with pytest.raises(ValueError, match="keeps 3 steps"):
        StreamingHPNet(tiny_model, StreamStore(3))


def test_a_taken_slot_carries_no_past_of_another_stream(tiny_model: HPNet) -> None:
    """Stream A's slots, given back by its reset, are taken by stream B's new tracks: B's
    forecast is that of a stream on a store of its own."""
    rng = np.random.default_rng(1)
    scene, other = random_scene(rng, 5, 8), random_scene(rng, 4, 3)
    first = _stream(tiny_model, scene)
    for t in range(8):
        first.step(StreamFrame.at(scene, t))
    held = set(first._slots.values())
    first.reset()
    second = _stream(tiny_model, other)
    fresh = _stream(tiny_model, other, StreamStore(first.window))
    for t in range(3):
        out, expected = second.step(StreamFrame.at(other, t)), fresh.step(StreamFrame.at(other, t))
        assert (out.trajectory - expected.trajectory).abs().max().item() <= 1e-5
        assert (out.logits - expected.logits).abs().max().item() <= 1e-5
    assert set(second._slots.values()) <= held  # it did take the given-back slots


def test_padding_slot_is_never_valid_and_collected_streams_give_slots_back(
    tiny_model: HPNet,
) -> None:
    rng = np.random.default_rng(2)
    scenes = [random_scene(rng, count, 6) for count in (2, 7, 4)]
    streams = [_stream(tiny_model, scene) for scene in scenes]
    store = streams[0].store
    for t in range(6):
        step_streams(streams, [StreamFrame.at(scene, t) for scene in scenes])
    assert store.tracks["valid"].any()
    assert not store.tracks["valid"][:, PADDING_SLOT].any()
    held = set(streams[1]._slots.values())
    assert len(held) == 7 and PADDING_SLOT not in held
    del streams[1]
    gc.collect()
    assert held <= set(store.free)
    assert not set(store.free) & {s for st in streams for s in st._slots.values()}
    assert torch.isfinite(store.tracks["position"]).all()
