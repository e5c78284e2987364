"""The compiled inference attention (prediction.native_attention): the same attention as the
PyTorch path, where it applies; the PyTorch path where it does not or cannot be built."""

from __future__ import annotations

import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from prediction import HPNet, HPNetConfig, native_attention
from prediction.layers import _attend_without_grad
from prediction.stream_store import RingRows
from prediction.streaming import StreamFrame, StreamingHPNet, step_streams
from prediction.synthetic import random_lane_graph, random_scene

ROOT = Path(__file__).resolve().parents[2]

if not (os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")):
    pytest.skip("no C compiler to build the kernel with", allow_module_level=True)


@pytest.fixture(autouse=True)
def kernel_built() -> None:
    """Where a compiler exists the kernel must build and load (a failure is a failure)."""
    assert native_attention.available(), "the kernel did not build or load"


def _terms(shapes: dict[str, tuple[int, ...]], heads: int, head_dim: int) -> list:
    return [
        (pattern, (torch.randn(*shape, heads, head_dim), torch.randn(*shape, heads, head_dim)))
        for pattern, shape in shapes.items()
    ]


@pytest.mark.parametrize(
    ("query_pattern", "shapes", "mask_pattern"),
    [
        # spatial / temporal context: one dense edge term, the mode queries broadcast
        ("btnk", {"btns": (2, 1, 5, 7)}, "btns"),
        # agent attention: edges per agent pair plus node keys per source agent and mode
        ("btnk", {"btns": (2, 1, 5, 5), "btsk": (2, 1, 5, 6)}, "btns"),
        # historical prediction: edges per step plus node keys per past step and mode
        ("btnk", {"btns": (2, 1, 5, 4), "bsnk": (2, 4, 5, 6)}, "btns"),
        # mode attention without edges or mask
        ("btnk", {"btns": (2, 1, 5, 6)}, ""),
        # lane segments, a head dim the kernel does not specialise
        ("bm", {"bms": (2, 4, 9)}, "bms"),
    ],
)
@pytest.mark.parametrize("head_dim", [8, 5])
def test_kernel_matches_the_pytorch_attention(
    query_pattern: str, shapes: dict[str, tuple[int, ...]], mask_pattern: str, head_dim: int
) -> None:
    torch.manual_seed(0)
    sizes = {"b": 2, "t": 1, "n": 5, "k": 6, "m": 4}
    heads = 3
    q = torch.randn(*(sizes[letter] for letter in query_pattern), heads, head_dim)
    if query_pattern == "btnk":  # the stage-1 queries: shared by every (b, t, n)
        q = q[:1, :1, :1].expand_as(q)
    terms = _terms(shapes, heads, head_dim)
    mask = None
    if mask_pattern:
        mask = torch.rand(shapes[mask_pattern]) < 0.6
        mask[0, 0, 1] = False  # a query without sources: zeros
    with native_attention.switched(False):
        expected = _attend_without_grad(q, terms, mask, query_pattern, mask_pattern)
    with native_attention.switched(True):
        got = _attend_without_grad(q, terms, mask, query_pattern, mask_pattern)
    assert got.is_contiguous()  # the kernel's own output, not the PyTorch path's view
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    if mask is not None and query_pattern == "btnk":
        assert torch.equal(got[0, 0, 1], torch.zeros_like(got[0, 0, 1]))


def _one_term(key: torch.Tensor, value: torch.Tensor | None = None) -> list:
    """One ``[O, S, H, d]`` key / value term in the letters of :func:`native_attention.attend`."""
    return [("os", (key, key if value is None else value))]


def test_kernel_declines_what_it_does_not_compute() -> None:
    """float64, a head dim that is not contiguous, too many terms, a tensor whose dims its
    pattern does not name: None, and the PyTorch path runs."""
    q = torch.randn(2, 3, 4, dtype=torch.float64)  # [O, H, d]
    key = torch.randn(2, 5, 3, 4, dtype=torch.float64)  # [O, S, H, d]
    assert native_attention.attend(q, _one_term(key), None, "o", "") is None
    q32, key32 = q.float(), key.float()
    strided = torch.randn(2, 5, 3, 8)[..., ::2]
    assert native_attention.attend(q32, _one_term(strided, key32), None, "o", "") is None
    assert native_attention.attend(q32, _one_term(key32), None, "o", "") is not None
    many = _one_term(key32) * 5  # > MAX_TERMS
    assert native_attention.attend(q32, many, None, "o", "") is None
    assert native_attention.attend(q32, [("s", (key32, key32))], None, "o", "") is None


def test_a_layout_seen_before_is_not_reused_for_other_strides_or_a_mask() -> None:
    """The sizes and strides of a layout are kept between calls: inputs of the same shapes but
    other strides (a key read through a transposed view), or with a mask, get their own."""
    torch.manual_seed(0)
    q = torch.randn(2, 3, 4)  # [O, H, d]
    key = torch.randn(2, 5, 3, 4)  # [O, S, H, d]
    transposed = torch.randn(5, 2, 3, 4).transpose(0, 1)  # same shape, other strides
    mask = torch.rand(2, 5) < 0.5
    mask[:, 0] = True
    for term, layout_mask in ((key, None), (transposed, None), (key, mask), (key, None)):
        with native_attention.switched(False):
            expected = _attend_without_grad(q, _one_term(term), layout_mask, "o", "os")
        got = native_attention.attend(q, _one_term(term), layout_mask, "o", "os")
        torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


def _ring_rows(cells: torch.Tensor) -> tuple[RingRows, RingRows]:
    """Key and value rows of two ``[W + 1 = 4, C = 7, K = 6, H = 3, d = 8]`` ring buffers."""
    key, value = torch.randn(2, 4, 7, 6, 3, 8).unbind(0)
    return RingRows(key.contiguous(), cells), RingRows(value.contiguous(), cells)


def test_ring_rows_are_read_through_their_cells() -> None:
    """The historical prediction attention's past keys / values read from the ring buffers
    equal the same rows gathered first, for two tables of cells of the same layout (the second
    call reuses the first's layout), padding cells and cells given twice included."""
    torch.manual_seed(0)
    q = torch.randn(2, 1, 5, 6, 3, 8)  # [B, T, N, K, H, d]
    edge = torch.randn(2, 1, 5, 4, 3, 8)  # [B, T, N, S, H, d]
    mask = torch.rand(2, 1, 5, 4) < 0.7
    for seed in (1, 2):
        generator = torch.Generator().manual_seed(seed)
        cells = torch.randint(0, 4 * 7, (2, 4, 5), generator=generator)  # [B, S, N]
        cells[1, :, 4] = 0  # a padded agent: the padding slot of every row
        cells[0, 0, 0] = cells[0, 1, 0]  # a cell read twice
        key, value = _ring_rows(cells)
        rows = [("btns", (edge, edge * 0.5)), ("bsnk", (key, value))]
        gathered = [("btns", (edge, edge * 0.5)), ("bsnk", (key.gathered(), value.gathered()))]
        got = native_attention.attend(q, rows, mask, "btnk", "btns")
        assert got is not None
        torch.testing.assert_close(
            got, native_attention.attend(q, gathered, mask, "btnk", "btns"), atol=1e-6, rtol=1e-6
        )
        with native_attention.switched(False):
            expected = _attend_without_grad(q, gathered, mask, "btnk", "btns")
            assert torch.equal(_attend_without_grad(q, rows, mask, "btnk", "btns"), expected)
        torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


def test_ring_rows_of_other_cells_or_beside_a_tensor_are_gathered() -> None:
    """A term whose key and value are read through different cells, or whose value is a tensor,
    is left to the PyTorch path, which gathers the rows: the same attention."""
    torch.manual_seed(0)
    q = torch.randn(2, 1, 5, 6, 3, 8)
    cells = torch.randint(0, 28, (2, 4, 5))
    key, value = _ring_rows(cells)
    other = RingRows(value.buffer, cells.clone())
    for pair in ((key, other), (key, value.gathered())):
        assert native_attention.attend(q, [("bsnk", pair)], None, "btnk", "") is None
        reference = [("bsnk", tuple(t.gathered() if isinstance(t, RingRows) else t for t in pair))]
        with native_attention.switched(False):
            expected = _attend_without_grad(q, reference, None, "btnk", "")
        torch.testing.assert_close(
            _attend_without_grad(q, [("bsnk", pair)], None, "btnk", ""), expected
        )


def test_kernel_refuses_patterns_it_cannot_place() -> None:
    q, key = torch.randn(2, 3, 4), torch.randn(2, 5, 3, 4)
    with pytest.raises(ValueError, match="neither the source"):
        native_attention.attend(q, [("xs", (key, key))], None, "o", "")
    with pytest.raises(ValueError, match="do not broadcast"):
        native_attention.attend(q, _one_term(torch.randn(3, 5, 3, 4)), None, "o", "")
    mask = torch.ones(2, 6, dtype=torch.bool)
    with pytest.raises(ValueError, match="the source dim 's' has sizes 5 and 6"):
        native_attention.attend(q, _one_term(key), mask, "o", "os")


def test_kernel_off_switch_gives_the_pytorch_path() -> None:
    q, key = torch.randn(2, 3, 4), torch.randn(2, 5, 3, 4)
    with native_attention.switched(False):
        assert not native_attention.available()
        assert native_attention.attend(q, _one_term(key), None, "o", "") is None
    assert native_attention.available()


def test_build_is_cached_and_leaves_no_partial_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(native_attention.CACHE, str(tmp_path))
    built = native_attention.build()
    assert built.parent == tmp_path and built.is_file()
    assert [p.name for p in tmp_path.iterdir()] == [built.name]  # no temporary left behind
    stamp = built.stat().st_mtime_ns
    assert native_attention.build() == built and built.stat().st_mtime_ns == stamp  # not rebuilt


def test_unbuildable_kernel_warns_once_and_falls_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(native_attention.CACHE, str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    native_attention._library.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="no-such-compiler"):
            assert not native_attention.available()
        q, key = torch.randn(2, 3, 4), torch.randn(2, 5, 3, 4)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # warned once: not again
            assert native_attention.attend(q, _one_term(key), None, "o", "") is None
        with pytest.raises(RuntimeError, match="building the kernel failed"):
            native_attention.build()
    finally:
        native_attention._library.cache_clear()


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
            with native_attention.switched(on):
                out[on] = step_streams(streams, frames)
        for with_kernel, without in zip(out[True], out[False], strict=True):
            assert with_kernel.track_ids == without.track_ids
            torch.testing.assert_close(
                with_kernel.trajectory, without.trajectory, atol=1e-4, rtol=0
            )
            torch.testing.assert_close(with_kernel.logits, without.logits, atol=1e-4, rtol=0)


@pytest.mark.parametrize("dim", [32, 128, 5])
@pytest.mark.parametrize("affine", [True, False])
def test_layer_norm_matches_pytorch(dim: int, affine: bool) -> None:
    torch.manual_seed(0)
    x = torch.randn(3, 7, dim) * 4 + 2
    weight, bias = (torch.randn(dim), torch.randn(dim)) if affine else (None, None)
    got = native_attention.layer_norm(x, weight, bias, 1e-5)
    assert got is not None and got.shape == x.shape
    expected = torch.nn.functional.layer_norm(x, (dim,), weight, bias, 1e-5)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


def test_layer_norm_declines_what_it_does_not_compute() -> None:
    """A row layout that is not contiguous, float64, an affine of another size or half an
    affine: None (the PyTorch path runs)."""
    x = torch.randn(4, 8)
    weight, bias = torch.ones(8), torch.zeros(8)
    assert native_attention.layer_norm(x.t().contiguous().t(), weight, bias, 1e-5) is None
    assert native_attention.layer_norm(x.double(), weight.double(), bias.double(), 1e-5) is None
    assert native_attention.layer_norm(x, torch.ones(4), torch.zeros(4), 1e-5) is None
    assert native_attention.layer_norm(x, weight, None, 1e-5) is None
    with native_attention.switched(False):
        assert native_attention.layer_norm(x, weight, bias, 1e-5) is None


def test_model_layer_norms_use_the_library_without_autograd_only(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """prediction.layers.layer_norm: the library's loop without autograd (the same values to
    float rounding), PyTorch's with autograd (gradients reach the affine)."""
    from prediction.layers import layer_norm

    computed = []
    library = native_attention.layer_norm

    def spy(*args: object) -> torch.Tensor | None:
        out = library(*args)
        computed.append(out is not None)
        return out

    monkeypatch.setattr(native_attention, "layer_norm", spy)
    torch.manual_seed(0)
    norm = torch.nn.LayerNorm(32)
    torch.nn.init.normal_(norm.weight)
    x = torch.randn(5, 32)
    with torch.no_grad():
        fast = layer_norm(norm, x)
        assert computed == [True]
        with native_attention.switched(False):
            slow = layer_norm(norm, x)
    torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)
    layer_norm(norm, x).sum().backward()
    assert computed == [True, False]  # with autograd it is not even asked
    assert norm.weight.grad is not None


def _geometry_features(*inputs: torch.Tensor | None) -> torch.Tensor:
    """prediction.geometry.edge_features by its PyTorch path."""
    from prediction.geometry import edge_features

    with native_attention.switched(False):
        return edge_features(*inputs)


@pytest.mark.parametrize("with_time", [False, True])
def test_edge_features_match_the_geometry_on_broadcast_inputs(with_time: bool) -> None:
    """The complete edge sets' layout (a lane per batch and source, an agent per batch, step
    and target, broadcast over [B, T, N, S]), a source at its target and one nearer than 1e-6 m
    (no direction), and a target heading read through a transposed view."""
    torch.manual_seed(0)
    src_position = torch.randn(2, 1, 1, 7, 2) * 20  # lanes "bs"
    src_heading = torch.randn(2, 1, 1, 7) * 3
    dst_position = torch.randn(2, 1, 5, 1, 2) * 20  # agents "btn"
    dst_heading = torch.randn(1, 2, 5).transpose(0, 1).unsqueeze(-1) * 3  # strided "btn"
    src_position[1, 0, 0, 2] = dst_position[1, 0, 3, 0]
    dst_position[0, 0, 1, 0] = torch.tensor([0.5, 0.5])
    src_position[0, 0, 0, 4] = torch.tensor([0.5 + 3e-7, 0.5])  # nearer than 1e-6 m
    time = -torch.arange(7.0) * 0.1 if with_time else None
    inputs = (src_position, src_heading, dst_position, dst_heading, time)
    with torch.no_grad():
        got = native_attention.edge_features(*inputs)
    assert got is not None and got.shape == (2, 1, 5, 7, 6 if with_time else 5)
    expected = _geometry_features(*inputs)
    torch.testing.assert_close(got, expected, atol=1e-4, rtol=1e-5)
    assert torch.equal(got[1, 0, 3, 2, 1:3], torch.zeros(2))
    assert 0 < got[0, 0, 1, 4, 0] < 1e-6 and torch.equal(got[0, 0, 1, 4, 1:3], torch.zeros(2))


def test_edge_features_match_the_geometry_on_gathered_edges() -> None:
    torch.manual_seed(1)
    inputs = (torch.randn(40, 2) * 30, torch.randn(40), torch.randn(40, 2) * 30, torch.randn(40))
    got = native_attention.edge_features(*inputs)
    torch.testing.assert_close(got, _geometry_features(*inputs), atol=1e-4, rtol=1e-5)


def test_edge_features_decline_what_they_do_not_compute() -> None:
    position, heading = torch.randn(4, 2), torch.randn(4)
    double = (position.double(), heading.double(), position.double(), heading.double())
    assert native_attention.edge_features(*double) is None
    three = torch.randn(4, 3)
    assert native_attention.edge_features(three, heading, three, heading) is None
    assert native_attention.edge_features(position, torch.randn(5), position, heading) is None
    with native_attention.switched(False):
        assert native_attention.edge_features(position, heading, position, heading) is None
