"""The attention layers' inference shortcuts: cached folded weights, the edge scatter, and the
attention without autograd."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from prediction import HPNet, HPNetConfig
from prediction.layers import AttentionBlock, SparseEdges, node_layout


def test_dense_edges_put_every_row_at_its_mask_entry() -> None:
    torch.manual_seed(0)
    mask = torch.rand(2, 3, 4, 5) > 0.4  # [B, T, N, S]
    groups, heads, head_dim = 3, 2, 4
    rows = torch.randn(groups, int(mask.sum()), heads, head_dim)
    dense = SparseEdges(mask, torch.empty(0)).dense(rows)  # G x [B, T, N, S, H, d]
    expected = torch.zeros(groups, *mask.shape, heads, head_dim)
    expected[:, mask] = rows
    assert len(dense) == groups
    for term, wanted in zip(dense, expected, strict=True):
        assert torch.equal(term, wanted)
        # heads before sources in memory, as the attention's batched matmuls read it
        assert term.transpose(-3, -2).is_contiguous()


def test_dense_edges_pass_gradients_to_their_rows() -> None:
    mask = torch.tensor([[True, False], [True, True]])
    rows = torch.randn(1, 3, 1, 2, requires_grad=True)
    weight = torch.randn(1, 2, 2, 1, 2)
    (SparseEdges(mask, torch.empty(0)).dense(rows)[0] * weight[0]).sum().backward()
    assert torch.equal(rows.grad, weight[:, mask])


def test_dense_edges_with_node_terms_match_the_plain_sum() -> None:
    """Node terms written under the rows equal ``edge + node`` (zero edge terms off the edges),
    forward and backward, with a group whose output gets no gradient."""
    torch.manual_seed(0)
    mask = torch.rand(2, 3, 4, 5) > 0.5  # [B, T, N, S]
    heads, head_dim = 2, 3
    rows = torch.randn(3, int(mask.sum()), heads, head_dim, requires_grad=True)
    node = torch.randn(2, 5, heads, head_dim, requires_grad=True)  # [B, S, H, d]
    weight = torch.randn(2, *mask.shape, heads, head_dim)
    edges = SparseEdges(mask, torch.empty(0))
    dense = edges.dense(rows, [node_layout(node, "bs", "btns"), None, None])
    (dense[0] * weight[0] + dense[1] * weight[1]).sum().backward()
    got_rows, got_node = rows.grad.clone(), node.grad.clone()
    rows.grad, node.grad = None, None
    plain = torch.zeros(3, *mask.shape, heads, head_dim)
    plain[:, mask] = rows
    expected = plain[0] + node[:, None, None]
    assert torch.allclose(dense[0], expected) and torch.equal(dense[1], plain[1])
    (expected * weight[0] + plain[1] * weight[1]).sum().backward()
    assert torch.allclose(got_rows, rows.grad) and torch.allclose(got_node, node.grad)
    assert torch.equal(got_rows[2], torch.zeros_like(got_rows[2]))


def test_inference_weight_cache_follows_parameter_updates(
    small_config: HPNetConfig, batch: TensorDict
) -> None:
    torch.manual_seed(0)
    model = HPNet(small_config).eval()
    with torch.no_grad():
        before = model(batch)["trajectory"]  # fills the folded-weight caches
    with_grad = model(batch)["trajectory"]  # autograd on: folded afresh
    assert torch.allclose(before, with_grad.detach(), atol=1e-5)
    optimiser = torch.optim.SGD(model.parameters(), lr=0.1)
    with_grad.abs().mean().backward()
    optimiser.step()  # changes every weight in place: the caches must notice
    with torch.no_grad():
        cached = model(batch)["trajectory"]
    fresh = model(batch)["trajectory"].detach()
    assert not torch.allclose(before, cached, atol=1e-3)
    assert torch.allclose(cached, fresh, atol=1e-5)


def test_edges_with_other_values_share_index_and_scatter_positions() -> None:
    mask = torch.tensor([[True, False, True], [False, True, True]])
    first, second = torch.randn(4, 3), torch.randn(4, 5)
    edges = SparseEdges(mask, first)
    other = edges.with_values(second)
    assert other.values is second and edges.values is first
    assert other.index is edges.index and other.mask is edges.mask
    assert other.cells(2) is edges.cells(2)  # computed once for both


@pytest.mark.parametrize(
    ("query_pattern", "terms", "mask_pattern"),
    [
        # spatial / temporal: edge terms only, one row per mode (short and long softmax)
        ("btnk", {"btns": (2, 1, 5, 7)}, "btns"),
        ("btnk", {"btns": (2, 1, 5, 20)}, "btns"),
        # own predictions: node keys per mode, edges shared by the modes (summed)
        ("btnk", {"btns": (2, 1, 5, 11), "bsnk": (2, 11, 5, 6)}, "btns"),
        # agents: edges per pair, node keys per source and mode (contracted apart)
        ("btnk", {"btns": (2, 1, 5, 5), "btsk": (2, 1, 5, 6)}, "btns"),
        # modes: no mask; with mode edges (midpoint frame) and their mask
        ("btnk", {"btns": (2, 1, 5, 6)}, ""),
        ("btnk", {"btnks": (2, 1, 5, 6, 6), "btns": (2, 1, 5, 6)}, "btnks"),
        # lane segments: one query row per lane
        ("bm", {"bms": (2, 4, 9)}, ""),
    ],
)
def test_attention_without_autograd_matches_the_autograd_path(
    query_pattern: str, terms: dict[str, tuple[int, ...]], mask_pattern: str
) -> None:
    torch.manual_seed(0)
    block = AttentionBlock(16, 2, 0.0, 2, edges=True, self_attention=True).eval()
    sizes = {"b": 2, "t": 1, "n": 5, "k": 6, "m": 4}
    x = torch.randn(*(sizes[letter] for letter in query_pattern), 16)
    kv = {p: (torch.randn(*shape, 2, 8), torch.randn(*shape, 2, 8)) for p, shape in terms.items()}
    (edge_pattern, edge), *rest = kv.items()
    source_pattern, source = rest[0] if rest else ("", None)
    mask = None
    if mask_pattern:
        mask = torch.rand(terms[mask_pattern]) < 0.6
        mask[0, 0, 1] = False  # a query without sources
    args = (x, source, edge, mask)
    patterns = dict(query_pattern=query_pattern, source_pattern=source_pattern)
    patterns.update(edge_pattern=edge_pattern, mask_pattern=mask_pattern)
    with torch.enable_grad():
        expected = block(*args, **patterns)
    with torch.no_grad():
        got = block(*args, **patterns)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=0)


def test_inference_attention_traces_without_graph_breaks() -> None:
    """``torch.compile`` traces an inference block whole (benchmarks/compiled_decode.py): the
    folded-weight cache reads version counters, which tracing cannot, so it folds in-graph."""
    torch.manual_seed(0)
    block = AttentionBlock(16, 2, 0.0, 2, edges=False, self_attention=True).eval()
    x = torch.randn(2, 1, 5, 6, 16)

    def attend(x: torch.Tensor) -> torch.Tensor:
        q, source = block.query_source(x)
        return block(x, source, None, None, query_pattern="btnk", source_pattern="btns", q=q)

    with torch.no_grad():
        expected = attend(x)
        explained = torch._dynamo.explain(attend)(x)
        got = torch.compile(attend, backend="eager")(x)
    assert explained.graph_break_count == 0, explained.break_reasons
    torch.testing.assert_close(got, expected)
