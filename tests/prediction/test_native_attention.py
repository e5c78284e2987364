"""The compiled inference attention (prediction.native_attention): the same attention as the
PyTorch path, where it applies; the PyTorch path where it does not."""

from __future__ import annotations

import pytest
import torch

from prediction import native, native_attention
from prediction.layers import _attend_without_grad, gathered
from prediction.stream_store import RingRows
from tests.prediction.native_support import require_library

require_library()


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
    with native.switched(False):
        expected = _attend_without_grad(q, terms, mask, query_pattern, mask_pattern)
    with native.switched(True):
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
        with native.switched(False):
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
        with native.switched(False):
            expected = _attend_without_grad(q, gathered, mask, "btnk", "btns")
            assert torch.equal(_attend_without_grad(q, rows, mask, "btnk", "btns"), expected)
        torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


def test_ring_rows_of_other_cells_or_beside_a_tensor_are_gathered() -> None:
    """A term whose key and value are read through different cells, or whose key or value is
    a tensor, is left to the PyTorch path, which gathers the rows: the same attention."""
    torch.manual_seed(0)
    q = torch.randn(2, 1, 5, 6, 3, 8)
    cells = torch.randint(0, 28, (2, 4, 5))
    key, value = _ring_rows(cells)
    other = RingRows(value.buffer, cells.clone())
    for pair in ((key, other), (key, value.gathered()), (key.gathered(), value)):
        assert native_attention.attend(q, [("bsnk", pair)], None, "btnk", "") is None
        with native.switched(False):
            expected = _attend_without_grad(q, gathered([("bsnk", pair)]), None, "btnk", "")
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
    with native.switched(False):
        assert not native.available()
        assert native_attention.attend(q, _one_term(key), None, "o", "") is None
    assert native.available()
