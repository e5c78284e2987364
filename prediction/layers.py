"""Building blocks: a two-layer MLP and a dense, masked, edge-aware attention block.

The attention block works on padded dense tensors whose layout is named by einsum letters, so
one implementation serves every attention of HPNet (spatial, temporal, agent, historical
prediction, mode, lane). Keys and values are projected once per *node*; the edge term is
projected once per *edge* and added inside the attention (``q·(k_node + k_edge)``), which is the
same as projecting the concatenation ``[node, edge]`` but never builds per-edge node copies.
:func:`edge_terms` projects the edges of every block that reads the same edge set at once.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Callable, Sequence
from typing import TypeVar

import torch
from torch import nn
from torch.autograd.function import once_differentiable
from torch.nn import functional

from prediction import native_attention, native_layer_norm
from prediction.stream_store import Operand, RingRows

_MASKED = -1e9
"""Score given to masked keys; its softmax weight is exactly 0 in float32."""

_SHORT_SOFTMAX = 16
"""Softmax lengths below which :func:`_masked_softmax_` spells the softmax out."""

_Folded = TypeVar("_Folded")


def layer_norm(norm: nn.LayerNorm, x: torch.Tensor, *, affine: bool = True) -> torch.Tensor:
    """``norm(x)`` without the module-call machinery (hooks are not run): a streamed frame makes
    a few hundred such calls, and at the small configuration's size their overhead is a sizeable
    part of the frame. Without autograd, by :func:`prediction.native_layer_norm.layer_norm`
    where it runs. ``affine=False``: the normalisation alone (``norm``'s shape and eps, not its
    weight and bias)."""
    weight, bias = (norm.weight, norm.bias) if affine else (None, None)
    if not torch.is_grad_enabled():
        if not torch.compiler.is_compiling():
            out = native_layer_norm.layer_norm(x, weight, bias, norm.eps)
            if out is not None:
                return out
        if not affine:  # the same result; torch's CPU kernel is faster with an affine
            weight, bias = _identity_affine(norm.normalized_shape[0], x.dtype, x.device)
    return functional.layer_norm(x, norm.normalized_shape, weight, bias, norm.eps)


def linear(layer: nn.Linear, x: torch.Tensor) -> torch.Tensor:
    """``layer(x)`` without the module-call machinery (see :func:`layer_norm`)."""
    return functional.linear(x, layer.weight, layer.bias)


def folded(
    owner: nn.Module, key: str, params: Sequence[torch.Tensor], fold: Callable[[], _Folded]
) -> _Folded:
    """``fold()``, a function of the ``params`` only (stacked or rescaled weights), cached on
    ``owner`` while autograd is off (inference, streaming); recomputed when a parameter changes
    (an optimiser step or ``load_state_dict`` bumps its version counter, ``.to()`` moves it).
    With autograd on it is always recomputed, so gradients flow to the parameters; under
    ``torch.compile`` too (the fold is traced into the graph: a parameter's version counter
    cannot be read there).
    """
    if torch.is_grad_enabled() or torch.compiler.is_compiling():
        return fold()
    stamp = tuple((p.data_ptr(), p._version) for p in params)
    cache = owner.__dict__.setdefault("_folded_cache", {})
    hit = cache.get(key)
    if hit is None or hit[0] != stamp:
        hit = cache[key] = (stamp, fold())
    return hit[1]


class MLP(nn.Module):
    """``Linear -> LayerNorm -> ReLU -> Linear``: ``[..., in_dim] -> [..., out_dim]``.

    ``bias=False`` drops the output bias (for logits, where a shared offset has no effect).
    """

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int, *, bias: bool = True) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(in_dim, hidden_dim),
            nn.LayerNorm(hidden_dim),
            nn.ReLU(inplace=True),
            nn.Linear(hidden_dim, out_dim, bias=bias),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        first, norm, _, last = self.net
        return linear(last, functional.relu_(layer_norm(norm, linear(first, x))))


def align(tensor: torch.Tensor, pattern: str, target: str) -> torch.Tensor:
    """View a tensor whose dims are named by ``pattern`` in the dim order of ``target``.

    Letters of ``target`` that ``pattern`` lacks become size-1 dims (for broadcasting); every
    letter of ``pattern`` must be in ``target``.
    """
    order = [pattern.index(letter) for letter in target if letter in pattern]
    out = tensor.permute(order)
    for i, letter in enumerate(target):
        if letter not in pattern:
            out = out.unsqueeze(i)
    return out


class Dropout(nn.Module):
    """Inverted dropout with a boolean mask (several times faster on CPU than ``nn.Dropout``'s
    float Bernoulli sampling); identity in eval mode or at rate 0."""

    def __init__(self, rate: float) -> None:
        super().__init__()
        self.rate = rate

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.rate == 0.0:
            return x
        keep = torch.empty_like(x, dtype=torch.bool).bernoulli_(1.0 - self.rate)
        return x * keep * (1.0 / (1.0 - self.rate))


def _summed_einsum(
    equation: str, left: torch.Tensor, terms: Sequence[tuple[str, torch.Tensor]]
) -> torch.Tensor:
    """``sum over (pattern, right) of einsum(equation.format(pattern), left, right)``, in order
    (``terms`` not empty)."""
    (pattern, right), *rest = terms
    total = torch.einsum(equation.format(pattern), left, right)
    for pattern, right in rest:
        total = total + torch.einsum(equation.format(pattern), left, right)
    return total


def _scores_pattern(query_pattern: str, key_pattern: str) -> str:
    """Einsum letters of the attention scores: the query letters the keys share, the heads, the
    query's other letters, the source ``s``. The batched matmul of queries and keys computes
    them in this order (its batch dims are the shared letters and the heads), so the scores
    need no permuting copy, before the softmax nor in the backward."""
    shared = "".join(letter for letter in query_pattern if letter in key_pattern)
    rest = "".join(letter for letter in query_pattern if letter not in key_pattern)
    return shared + "h" + rest + "s"


def _attend(
    q: torch.Tensor,
    terms: Sequence[tuple[str, tuple[torch.Tensor, torch.Tensor]]],
    mask: torch.Tensor | None,
    query_pattern: str,
    mask_pattern: str,
) -> torch.Tensor:
    """Masked multi-head attention ``[*query, H, d]`` of queries ``q`` ``[*query, H, d]`` over
    the summed key / value ``terms`` (``(pattern, (key, value))``, each ``[*pattern, H, d]``),
    with autograd: one contraction per term, the mask additive (its backward is free,
    ``masked_fill``'s is a pass over the scores), and a query without sources gets its zero
    attention term by zeroing the (smaller) output, as the softmax's backward needs its output.
    """
    qp = query_pattern
    scores_pattern = _scores_pattern(qp, terms[0][0])
    keys = [(pattern, key) for pattern, (key, _) in terms]
    scores = _summed_einsum(f"{qp}hd,{{}}hd->{scores_pattern}", q, keys)
    if mask is not None:
        mask = align(mask, mask_pattern, scores_pattern)
        scores = scores.add_(torch.where(mask, 0.0, _MASKED))  # a fresh tensor
    weights = torch.softmax(scores, dim=-1)
    values = [(pattern, value) for pattern, (_, value) in terms]
    out = _summed_einsum(f"{scores_pattern},{{}}hd->{qp}hd", weights, values)
    if mask is not None:
        out = out * align(mask.any(-1), scores_pattern[:-1], qp + "hd")
    return out


def _attend_without_grad(
    q: torch.Tensor,
    terms: Sequence[tuple[str, tuple[Operand, Operand]]],
    mask: torch.Tensor | None,
    query_pattern: str,
    mask_pattern: str,
) -> torch.Tensor:
    """:func:`_attend` without autograd (inference, streaming): by the compiled kernel of
    :mod:`prediction.native_attention` where it runs (not while ``torch.compile`` traces),
    otherwise in fewer and larger tensor operations than :func:`_attend`.

    Where summing the terms makes no tensor larger than the largest term (one term; own
    predictions, whose node keys are per mode and the edge terms shared by the modes), they are
    summed into one key and one value ``[*shared, H, S, d]`` (``shared``: the query letters the
    terms have), and the scores and the output are one batched matmul each. Otherwise (agent
    attention: edges per agent pair, node keys per source agent and mode) each term is
    contracted on its own, as :func:`_attend` does. The mask and the softmax work in place, the
    softmax spelled out (:func:`_masked_softmax_`). A streamed step's past keys and values may
    come as :class:`prediction.stream_store.RingRows`: the kernel reads them where they lie, the
    PyTorch path gathers them first.
    """
    qp = query_pattern
    if not torch.compiler.is_compiling():
        out = native_attention.attend(q, terms, mask, qp, mask_pattern)
        if out is not None:
            return out
    terms = gathered(terms)
    letters = "".join(pattern for pattern, _ in terms)
    shared = "".join(letter for letter in qp if letter in letters)
    sizes: dict[str, int] = {}  # letter -> size of the summed terms
    for pattern, (key, _) in terms:
        for letter, size in zip(pattern, key.shape, strict=False):
            sizes[letter] = max(size, sizes.get(letter, 1))
    largest = max(math.prod(key.shape[: len(pattern)]) for pattern, (key, _) in terms)
    if math.prod(list(sizes.values())) > largest:  # a list: torch.compile traces no dict view
        scores_pattern = _scores_pattern(qp, terms[0][0])
        keys_by_pattern = [(pattern, key) for pattern, (key, _) in terms]
        scores = _summed_einsum(f"{qp}hd,{{}}hd->{scores_pattern}", q, keys_by_pattern)
        weights = _masked_softmax_(
            scores, None if mask is None else align(mask, mask_pattern, scores_pattern)
        )
        values = [(pattern, value) for pattern, (_, value) in terms]
        return _summed_einsum(f"{scores_pattern},{{}}hd->{qp}hd", weights, values)
    node = shared + "hsd"
    key = _summed_terms([(pattern, k) for pattern, (k, _) in terms], node)
    value = _summed_terms([(pattern, v) for pattern, (_, v) in terms], node)
    # queries [*shared, H, R, d]: the query letters the terms lack (R) are the matmul's rows
    rest = "".join(letter for letter in qp if letter not in letters)
    rest_sizes = [q.shape[qp.index(letter)] for letter in rest]
    rows = align(q, qp + "hd", shared + "h" + rest + "d")
    rows = rows.reshape(*rows.shape[: len(shared) + 1], -1, rows.shape[-1])
    scores = torch.matmul(rows, key.transpose(-1, -2))  # [*shared, H, R, S]
    scores_pattern = shared + "h" + rest + "s"
    full = scores.view(*scores.shape[:-2], *rest_sizes, scores.shape[-1])
    full = _masked_softmax_(
        full, None if mask is None else align(mask, mask_pattern, scores_pattern)
    )
    out = torch.matmul(full.view(scores.shape), value)  # [*shared, H, R, d]
    out = out.view(*out.shape[:-2], *rest_sizes, out.shape[-1])
    return align(out, scores_pattern[:-1] + "d", qp + "hd")


def gathered(
    terms: Sequence[tuple[str, tuple[Operand, Operand]]],
) -> list[tuple[str, tuple[torch.Tensor, torch.Tensor]]]:
    """Attention terms with every :class:`prediction.stream_store.RingRows` key or value
    gathered into a tensor (the PyTorch paths read tensors)."""
    return [
        (pattern, tuple(t.gathered() if isinstance(t, RingRows) else t for t in pair))
        for pattern, pair in terms
    ]


def _summed_terms(terms: Sequence[tuple[str, torch.Tensor]], target: str) -> torch.Tensor:
    """The sum of ``[*pattern, H, d]`` terms viewed in the dim order of ``target`` (broadcast;
    a single term is returned as a view)."""
    (pattern, first), *rest = terms
    total = align(first, pattern + "hd", target)
    for pattern, term in rest:
        total = total + align(term, pattern + "hd", target)
    return total


def _masked_softmax_(scores: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Softmax over the last dim of ``scores``, in place where it can be; where ``mask`` (bool,
    broadcasts) is False the weight is exactly 0 (a row without a True entry is all zeros).

    Under :data:`_SHORT_SOFTMAX` entries it is spelled out (max, exp, sum, divide): there
    ``torch.softmax`` on CPU takes a scalar path several times slower than these vectorised
    passes (the streamed frame's 6 modes, 11 steps, a dozen lanes); the two differ by float
    rounding only.
    """
    if mask is not None:
        scores = scores.masked_fill_(~mask, _MASKED)
    if scores.shape[-1] < _SHORT_SOFTMAX:
        scores.sub_(scores.amax(-1, keepdim=True)).exp_()
        weights = scores.div_(scores.sum(-1, keepdim=True))
    else:
        weights = torch.softmax(scores, dim=-1)
    return weights if mask is None else weights.mul_(mask)


class AttentionBlock(nn.Module):
    """Pre-norm multi-head attention with optional edge embeddings, then a feed-forward part.

    ``x <- x + Dropout(Out(MHA(LN(x), [src, edge])))``, ``x <- x + Dropout(FF(LN(x)))``
    (dropout on the two residual branches).

    Layouts are einsum letters (never ``h`` or ``d``): queries ``x`` are ``[*query, D]`` with
    the dims of ``query_pattern``; projected source keys/values ``[*source, H, d]`` with
    ``source_pattern``; projected edge keys/values ``[*edge, H, d]`` with ``edge_pattern``;
    the letter ``s`` names the source axis attended over. The mask (dims named by
    ``mask_pattern``) says which (query, source) pairs attend; a query with no source gets a
    zero attention term.

    Args:
        dim: D.
        num_heads: H (``d = D / H``).
        dropout: rate after the attention and feed-forward parts.
        ff_multiplier: feed-forward hidden width in units of D.
        edges: whether the block takes edge embeddings.
        self_attention: sources are the queries' own kind (the source is normalised with the
            query norm); otherwise a separate source norm.
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        dropout: float,
        ff_multiplier: int,
        *,
        edges: bool,
        self_attention: bool,
    ) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.norm_query = nn.LayerNorm(dim)
        self.norm_source = None if self_attention else nn.LayerNorm(dim)
        self.to_q = nn.Linear(dim, dim)
        # keys and values in one matmul; no bias: a key bias cancels in the softmax
        self.to_kv = nn.Linear(dim, 2 * dim, bias=False)
        if edges:
            self.norm_edge = nn.LayerNorm(dim)
            self.to_kv_edge = nn.Linear(dim, 2 * dim, bias=False)
        self.edges = edges
        self.to_out = nn.Linear(dim, dim)
        self.norm_ff = nn.LayerNorm(dim)
        self.ff = nn.Sequential(
            nn.Linear(dim, ff_multiplier * dim),
            nn.ReLU(inplace=True),
            nn.Linear(ff_multiplier * dim, dim),
        )
        self.dropout = Dropout(dropout)

    def _heads(self, x: torch.Tensor) -> torch.Tensor:
        return x.unflatten(-1, (-1, self.head_dim))

    def source(self, src: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keys and values ``([..., H, d], [..., H, d])`` of source nodes ``[..., D]``."""
        norm = self.norm_query if self.norm_source is None else self.norm_source
        key, value = linear(self.to_kv, layer_norm(norm, src)).chunk(2, dim=-1)
        return self._heads(key), self._heads(value)

    def query(self, x: torch.Tensor) -> torch.Tensor:
        """Scaled queries ``[..., H, d]`` of ``x`` ``[..., D]``."""
        q = linear(self.to_q, layer_norm(self.norm_query, x))
        return self._heads(q) * (1.0 / math.sqrt(self.head_dim))

    def query_source(
        self, x: torch.Tensor
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Self-attention: :meth:`query` and :meth:`source` of the same ``x`` ``[..., D]`` with one
        normalisation and one matmul (the weights of ``to_q`` and ``to_kv`` stacked)."""
        weight, bias = folded(
            self,
            "query_source",
            (self.to_q.weight, self.to_q.bias, self.to_kv.weight),
            self._stacked_qkv,
        )
        projected = functional.linear(layer_norm(self.norm_query, x), weight, bias)
        q, key, value = self._heads(projected).chunk(3, dim=-2)
        return q, (key, value)

    def _stacked_qkv(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``to_q`` (scaled by ``1 / sqrt(d)``) and ``to_kv`` stacked: ``([3D, D], [3D])``."""
        scale = 1.0 / math.sqrt(self.head_dim)
        weight = torch.cat([self.to_q.weight * scale, self.to_kv.weight])
        bias = torch.cat(
            [self.to_q.bias * scale, self.to_q.bias.new_zeros(2 * self.to_q.bias.shape[0])]
        )
        return weight, bias

    def forward(
        self,
        x: torch.Tensor,
        source: tuple[Operand, Operand] | None,
        edge: tuple[torch.Tensor, torch.Tensor] | None,
        mask: torch.Tensor | None,
        *,
        query_pattern: str,
        source_pattern: str = "",
        edge_pattern: str = "",
        mask_pattern: str = "",
        q: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Updated queries, same shape as ``x`` ``[*query, D]``.

        Args:
            x: queries.
            source: keys and values of :meth:`source` (None when :meth:`HPNet.stage_terms` has
                added them to ``edge``); without autograd also a streamed step's ring-buffer
                rows (a step runs under inference mode; with autograd they are tensors).
            edge: key and value terms of :func:`edge_terms` (None for a block without edges).
            mask: bool, True where a query attends a source; None: every pair attends.
            q: :meth:`query` of ``x`` when already computed (``[*query, H, d]``, or any shape
                that broadcasts to it).
        """
        qp, sp, ep = query_pattern, source_pattern, edge_pattern
        q = self.query(x) if q is None else q
        terms = [(p, kv) for p, kv in ((ep, edge), (sp, source)) if kv is not None]
        if not terms:
            raise ValueError("AttentionBlock: needs source keys/values, edge terms, or both")
        if not torch.is_grad_enabled():  # inference, streaming
            out = _attend_without_grad(q, terms, mask, qp, mask_pattern)
        else:
            out = _attend(q, terms, mask, qp, mask_pattern)
        x = x + self._drop(linear(self.to_out, out.flatten(-2)))
        ff_in, _, ff_out = self.ff
        hidden = functional.relu_(linear(ff_in, layer_norm(self.norm_ff, x)))
        return x + self._drop(linear(ff_out, hidden))

    def _drop(self, x: torch.Tensor) -> torch.Tensor:
        """:attr:`dropout` of ``x``, not even called in eval mode."""
        return self.dropout(x) if self.training else x


COMPLETE_FRACTION = 0.5
"""Without autograd, edge sets with at least this fraction of their mask's cells as edges get a
row for every cell (:meth:`SparseEdges.complete`)."""


def complete_edges(mask: torch.Tensor) -> bool:
    """Whether the edges of ``mask`` (bool) are built for every cell: without autograd (not
    while ``torch.compile`` traces), where at least :data:`COMPLETE_FRACTION` of the cells are
    edges. Then the edge MLPs run on the cells the mask excludes too, and in exchange no index
    is built, no feature gathered by index and no row scattered (a streamed frame's edge sets
    are nearly full: every lane and agent within the radii, every cached step)."""
    if torch.is_grad_enabled() or torch.compiler.is_compiling() or mask.numel() == 0:
        return False
    return int(mask.sum()) >= COMPLETE_FRACTION * mask.numel()


class SparseEdges:
    """Edge embeddings of the True entries of a dense mask, kept as rows ``[E, D]``.

    Edge MLPs and per-block edge projections run on the ``E`` real edges only; :meth:`dense`
    scatters rows into a zero tensor of the mask's shape for the dense attention.

    Args:
        mask: ``[*shape]`` bool, which (target, source) pairs are edges.
        values: ``[E, D]`` one row per True entry of ``mask`` in row-major order.
    """

    def __init__(self, mask: torch.Tensor, values: torch.Tensor) -> None:
        self.mask = mask
        self.index: tuple[torch.Tensor, ...] | None = mask.nonzero(as_tuple=True)
        self.values = values
        self._cells: dict[int, torch.Tensor] = {}

    @classmethod
    def complete(cls, mask: torch.Tensor, values: torch.Tensor) -> SparseEdges:
        """Edges with a row for every cell of ``mask``, the cells it excludes too
        (``values`` ``[mask.numel(), D]``, row-major): :meth:`dense` is then a view of the
        rows, with no scatter and no index. The attention reads the rows at excluded cells
        only through ``mask`` (their weight is exactly 0), so the result is that of the sparse
        edges; worth it where most cells are edges (:func:`complete_edges`)."""
        edges = cls.__new__(cls)
        edges.mask, edges.index, edges.values, edges._cells = mask, None, values, {}
        return edges

    def with_values(self, values: torch.Tensor) -> SparseEdges:
        """The same edges with other rows ``[E, D']`` (another MLP's embedding of them); the
        index and the scatter positions of :meth:`cells` are shared, not recomputed."""
        other = copy.copy(self)
        other.values = values
        return other

    def cells(self, heads: int) -> torch.Tensor:
        """``[E * H]`` int64: where each (edge, head) row lands in the flattened dense layout
        ``[*mask.shape[:-1], H, S]`` (heads before the source dim), edge-major."""
        if self.index is None:
            raise ValueError("SparseEdges.cells: complete edges have no scatter positions")
        if heads not in self._cells:
            *outer_shape, sources = self.mask.shape
            outer = torch.zeros_like(self.index[-1])
            for index, size in zip(self.index[:-1], outer_shape, strict=True):
                outer = outer * size + index
            head = torch.arange(heads, device=outer.device)
            cells = (outer[:, None] * heads + head) * sources + self.index[-1][:, None]
            self._cells[heads] = cells.reshape(-1)
        return self._cells[heads]

    def dense(
        self, rows: torch.Tensor, nodes: Sequence[torch.Tensor | None] | None = None
    ) -> tuple[torch.Tensor, ...]:
        """Per-head rows ``[G, E, H, d]`` at the edges, 0 elsewhere: ``G`` tensors
        ``[*mask.shape, H, d]``; with ``nodes``, group ``g``'s tensor is ``nodes[g]`` (broadcast)
        plus the rows at the edges.

        For :meth:`complete` edges each is a view of the rows (plus the node term, one add).
        Otherwise each is a view whose memory puts the heads before the last (source) mask dim,
        ``[*mask.shape[:-1], H, S, d]``: the attention's batched matmuls over
        ``(*mask.shape[:-1], H)`` read it without a copy. One ``index_copy_`` (``index_add_``)
        of whole ``d``-rows at precomputed flat positions (:meth:`cells`) per group, several
        times faster than an ``index_put_`` with one index tensor per dim; the backward gathers
        each group's gradient rows with one ``index_select``, without stacking the dense
        gradients.

        Args:
            rows: ``[G, E, H, d]``.
            nodes: per group, None or node terms that broadcast to the memory layout
                ``[*mask.shape[:-1], H, S, d]`` (:func:`node_layout`).
        """
        nodes = [None] * rows.shape[0] if nodes is None else list(nodes)
        if self.index is None:  # a row per cell (:meth:`complete`): views of the rows
            terms = [group.unflatten(0, self.mask.shape) for group in rows]
            return tuple(
                term if node is None else term + node.transpose(-3, -2)
                for term, node in zip(terms, nodes, strict=True)
            )
        *outer, sources = self.mask.shape
        layout = (*outer, rows.shape[2], sources, rows.shape[3])
        cells = self.cells(rows.shape[2])
        if torch.is_grad_enabled():
            terms = _DenseRows.apply(rows, cells, layout, *nodes)
        else:  # inference, streaming: no autograd node to build
            terms = _scatter_rows(rows, cells, layout, nodes)
        return tuple(term.transpose(-3, -2) for term in terms)


def _scatter_rows(
    rows: torch.Tensor,
    cells: torch.Tensor,
    layout: tuple[int, ...],
    nodes: Sequence[torch.Tensor | None],
) -> tuple[torch.Tensor, ...]:
    """``G`` contiguous tensors ``layout`` (``[..., H, S, d]``) holding the rows ``[G, E, H, d]``
    at ``cells`` ``[E * H]`` (flat ``d``-row positions) added to ``nodes[g]`` (0 for None)."""
    groups, edges, heads, head_dim = rows.shape
    flat = rows.reshape(groups, edges * heads, head_dim)
    outs = []
    for group, node in enumerate(nodes):
        if node is None:
            out = rows.new_zeros(layout)
            out.view(-1, head_dim).index_copy_(0, cells, flat[group])
        else:
            out = node.expand(layout).clone(memory_format=torch.contiguous_format)
            out.view(-1, head_dim).index_add_(0, cells, flat[group])
        outs.append(out)
    return tuple(outs)


class _DenseRows(torch.autograd.Function):
    """Edge rows ``[G, E, H, d]`` scattered into ``G`` tensors of a dense layout, zero or
    broadcast node terms elsewhere (the forward of :meth:`SparseEdges.dense`). A function of its
    own so that the ``G`` outputs are separate tensors (slicing one dense ``[G, ...]`` tensor
    would stack the ``G`` dense gradients in the backward, a copy of the whole dense layout),
    and so that node terms are written in place of the zeros instead of added in another pass.
    """

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        rows: torch.Tensor,
        cells: torch.Tensor,
        layout: tuple[int, ...],
        *nodes: torch.Tensor | None,
    ) -> tuple[torch.Tensor, ...]:
        """:func:`_scatter_rows`, recording what the backward needs."""
        outs = _scatter_rows(rows, cells, layout, nodes)
        ctx.save_for_backward(cells)
        ctx.rows_shape, ctx.dtype = rows.shape, rows.dtype
        ctx.node_shapes = [None if node is None else node.shape for node in nodes]
        ctx.set_materialize_grads(False)
        return tuple(outs)

    @staticmethod
    @once_differentiable
    def backward(
        ctx: torch.autograd.function.FunctionCtx, *grads: torch.Tensor | None
    ) -> tuple[torch.Tensor | None, ...]:
        """Gradient rows ``[G, E, H, d]`` (each group's dense gradient at ``cells``, 0 for a
        group whose output got no gradient), then each node's gradient (the dense gradient
        summed over the dims it was broadcast over)."""
        (cells,) = ctx.saved_tensors
        groups, edges, heads, head_dim = ctx.rows_shape
        shape = (groups, edges * heads, head_dim)
        complete = all(grad is not None for grad in grads)
        new = torch.empty if complete else torch.zeros
        out = new(shape, dtype=ctx.dtype, device=cells.device)
        node_grads: list[torch.Tensor | None] = []
        wanted = ctx.needs_input_grad[3:]
        for group, (grad, node_shape) in enumerate(zip(grads, ctx.node_shapes, strict=True)):
            if grad is None:
                node_grads.append(None)
                continue
            grad = grad.contiguous()
            torch.index_select(grad.view(-1, head_dim), 0, cells, out=out[group])
            summed = node_shape is not None and wanted[group]
            node_grads.append(grad.sum_to_size(node_shape) if summed else None)
        return out.view(ctx.rows_shape), None, None, *node_grads


def node_layout(node: torch.Tensor, source_pattern: str, edge_pattern: str) -> torch.Tensor:
    """Source keys (or values) ``[*source, H, d]`` viewed in the memory layout of dense edge
    terms ``[*edge[:-1], H, S, d]`` (size-1 dims for the letters they lack), for
    :meth:`SparseEdges.dense`: ``q·k_node + q·k_edge = q·(k_node + k_edge)``, one contraction
    instead of two. Only for a source whose letters are all in ``edge_pattern`` (it is
    broadcast over the others, e.g. the lanes' keys ``[B, S, H, d]`` over the query agents of
    ``[B, T, N, S]`` edges); a slot that is not an edge then holds the bare node key, so the
    attention's mask must exclude it.
    """
    return align(node, source_pattern + "hd", edge_pattern[:-1] + "hsd")


@functools.cache
def _identity_affine(
    size: int, dtype: torch.dtype, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """A layer norm's weight of ones and bias of zeros: the normalisation alone, bit for bit.
    Passed instead of none, PyTorch's CPU layer norm takes its vectorised path: about 0.6x the
    time on ``[3072, 32]`` edge rows (2.13)."""
    with torch.inference_mode(False), torch.no_grad():
        return torch.ones(size, dtype=dtype, device=device), torch.zeros(
            size, dtype=dtype, device=device
        )


def edge_terms(
    blocks: Sequence[AttentionBlock],
    edges: SparseEdges,
    nodes: Sequence[tuple[torch.Tensor, torch.Tensor]] | None = None,
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Edge key and value terms of several blocks on the same edges, dense
    ``[(key [*mask, H, d], value [*mask, H, d]) per block]``.

    One normalisation, one matmul and one scatter for all blocks: each block's edge norm affine
    is folded into its projection, ``W (g * n + b) = (W diag g) n + W b``.

    Args:
        blocks: the blocks reading ``edges``.
        edges: their edge embeddings.
        nodes: per block, source keys and values in the dense memory layout
            (:func:`node_layout`) to hold at every slot, the edge terms added at the edges.
    """
    normed = layer_norm(blocks[0].norm_edge, edges.values, affine=False)  # affines folded below

    def fold() -> tuple[torch.Tensor, torch.Tensor]:
        weight = torch.cat([b.to_kv_edge.weight * b.norm_edge.weight for b in blocks])  # [2DG, D]
        bias = torch.cat([b.to_kv_edge.weight @ b.norm_edge.bias for b in blocks])  # [2DG]
        return weight, bias

    params = [p for b in blocks for p in (b.to_kv_edge.weight, *b.norm_edge.parameters())]
    key = "edge_terms:" + ",".join(str(id(b)) for b in blocks)
    weight, bias = folded(blocks[0], key, params, fold)
    heads, head_dim = blocks[0].num_heads, blocks[0].head_dim
    rows = functional.linear(normed, weight, bias)  # [E, 2 G H d]
    rows = rows.unflatten(-1, (2 * len(blocks), heads, head_dim)).transpose(0, 1)  # [2G, E, H, d]
    flat = None if nodes is None else [term for pair in nodes for term in pair]
    terms = edges.dense(rows, flat)  # 2G x [*mask, H, d]
    return [(terms[2 * i], terms[2 * i + 1]) for i in range(len(blocks))]
