"""The compiled inference library (prediction.native): built once and cached, the PyTorch paths
where it cannot be built, and streamed forecasts that do not depend on it."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from prediction import HPNet, HPNetConfig, native, native_attention
from prediction.streaming import StreamFrame, StreamingHPNet, step_streams
from prediction.synthetic import random_lane_graph, random_scene
from tests.prediction.native_support import require_library

require_library()

ROOT = Path(__file__).resolve().parents[2]


def test_build_is_cached_and_leaves_no_partial_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(native.CACHE, str(tmp_path))
    built = native.build()
    assert built.parent == tmp_path and built.is_file()
    assert [p.name for p in tmp_path.iterdir()] == [built.name]  # no temporary left behind
    stamp = built.stat().st_mtime_ns
    assert native.build() == built and built.stat().st_mtime_ns == stamp  # not rebuilt


def test_unbuildable_kernel_warns_once_and_falls_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(native.CACHE, str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    native.library.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="no-such-compiler"):
            assert not native.available()
        q, key = torch.randn(2, 3, 4), torch.randn(2, 5, 3, 4)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # warned once: not again
            assert native_attention.attend(q, [("os", (key, key))], None, "o", "") is None
        with pytest.raises(RuntimeError, match="building the native library failed"):
            native.build()
    finally:
        native.library.cache_clear()


def test_streamed_forecasts_do_not_depend_on_the_kernel() -> None:
    """Two batched streams stepped through the same frames with and without the kernel give
    the same forecasts to float rounding, frame after frame (the caches filled by each)."""
    torch.manual_seed(0)
    config = HPNetConfig.from_yaml(ROOT / "configs/model/small.yaml")
    model = HPNet(config).eval().requires_grad_(False)
    rng = np.random.default_rng(1)
    graph = random_lane_graph(rng)
    scenes = [random_scene(rng, 6, 16, lane_graph=graph) for _ in range(2)]
    sets = {on: [StreamingHPNet(model) for _ in scenes] for on in (True, False)}
    for streams in sets.values():
        for stream, scene in zip(streams, scenes, strict=True):
            stream.set_map(scene.lane_graph)
    for t in range(16):
        frames = [StreamFrame.at(scene, t) for scene in scenes]
        out = {}
        for on, streams in sets.items():
            with native.switched(on):
                out[on] = step_streams(streams, frames)
        for with_kernel, without in zip(out[True], out[False], strict=True):
            assert with_kernel.track_ids == without.track_ids
            torch.testing.assert_close(
                with_kernel.trajectory, without.trajectory, atol=1e-4, rtol=0
            )
            torch.testing.assert_close(with_kernel.logits, without.logits, atol=1e-4, rtol=0)
