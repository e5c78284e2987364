"""Node and edge encoders of HPNet: agents, lanes (with their polyline segments and relations),
and the relative spatio-temporal edges."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torch import nn

from prediction.batch import RELATION_PREDECESSOR, RELATION_SUCCESSOR
from prediction.geometry import EDGE_FEATURES, edge_features, rotate, unit_or_zero
from prediction.layers import MLP, AttentionBlock, SparseEdges, edge_terms

AGENT_FEATURES = 5
"""Speed, velocity direction in the agent's frame (unit vector), length, width."""

SEGMENT_FEATURES = 5
"""Segment midpoint in the lane's frame (2), segment length, direction in the lane's frame (2)."""

POLYLINE_KINDS = 3
"""The polylines of a lane with ``lane_boundaries``: centerline, left bound, right bound."""


def lane_hop_relations(
    relation: torch.Tensor, mask: torch.Tensor, hops: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """One-hop lane relations extended to predecessors / successors up to ``hops`` hops away.

    Lane ``j`` is a ``k``-hop successor of lane ``i`` when the shortest chain of successor
    relations from ``i`` to ``j`` through real lanes has ``k`` links (likewise predecessors).
    Existing relations (every 1-hop one, left / right neighbours included) are kept; a pair
    gets the relation of its fewest hops, successor before predecessor at equal hops (a loop,
    e.g. a roundabout, can make ``j`` both); a lane is never related to itself.

    Args:
        relation: ``[B, M, M]`` int64 one-hop codes of :mod:`prediction.batch`
            (``relation[b, i, j]``: how lane ``j`` relates to lane ``i``).
        mask: ``[B, M]`` bool, real lanes (chains never pass through padding).
        hops: the largest hop count, ``>= 1`` (1 returns ``relation`` unchanged).

    Returns:
        ``([B, M, M] int64 codes, [B, M, M] int64 hop counts)``: the hop count is 1 for the
        one-hop relations, ``k`` for a ``k``-hop one, 0 where there is no relation.
    """
    hop = (relation > 0).long()
    if hops <= 1:
        return relation, hop
    code = relation.clone()
    real = mask.unsqueeze(-1) & mask.unsqueeze(-2)  # [B, M, M]
    self_pair = torch.eye(relation.shape[-1], dtype=torch.bool, device=relation.device)
    links = {
        kind: ((relation == kind) & real).float()
        for kind in (RELATION_SUCCESSOR, RELATION_PREDECESSOR)
    }
    reach = dict(links)  # kind -> [B, M, M] 1 where a chain of the current length exists
    for k in range(2, hops + 1):
        for kind, link in links.items():
            reach[kind] = (reach[kind] @ link).clamp_max_(1.0)  # 0/1 values: exact in float
            new = (reach[kind] > 0) & (code == 0) & ~self_pair
            code[new] = kind
            hop[new] = k
    return code, hop


class AgentEncoder(nn.Module):
    """``E_a = MLP(v, phi, length, width) + Embedding(type)``, location-independent.

    Args:
        dim: D.
        num_types: agent type vocabulary size.
    """

    def __init__(self, dim: int, num_types: int) -> None:
        super().__init__()
        self.mlp = MLP(AGENT_FEATURES, dim, dim)
        self.type_embedding = nn.Embedding(num_types, dim)

    def forward(
        self,
        velocity: torch.Tensor,
        heading: torch.Tensor,
        length: torch.Tensor,
        width: torch.Tensor,
        agent_type: torch.Tensor,
    ) -> torch.Tensor:
        """Agent embeddings ``[..., D]``.

        Args:
            velocity: ``[..., 2]`` m/s, any frame (the same as ``heading``'s).
            heading: ``[...]`` radians.
            length, width: ``[...]`` metres (broadcast against ``heading``).
            agent_type: ``[...]`` int64 type index.
        """
        speed, direction = unit_or_zero(rotate(velocity, -heading))
        shape = speed.shape
        features = torch.cat(
            [
                speed.unsqueeze(-1),
                direction,
                length.expand(shape).unsqueeze(-1),
                width.expand(shape).unsqueeze(-1),
            ],
            dim=-1,
        )
        return self.mlp(features) + self.type_embedding(agent_type).expand(*shape, -1)


class LaneEncoder(nn.Module):
    """Lane embeddings: ``MLP(length) + Embedding(type)``, then segment → lane attention over the
    lane's polyline segments, then lane → lane attention over the lane relations.

    The polylines are the centerline, and with ``boundaries`` also the left and right bound
    (each segment's embedding then gets a polyline-kind embedding added). The relations are the
    one-hop ones of the batch, with ``hops > 1`` extended to predecessors / successors up to
    ``hops`` hops away (:func:`lane_hop_relations`; a hop-count embedding is added to each
    edge's embedding). ``boundaries=False, hops=1`` creates no extra parameter and computes what
    the encoder always did.

    Args:
        dim: D.
        num_heads: attention heads.
        num_types: lane type vocabulary size.
        num_relations: relation codes (0 = none).
        num_layers: lane → lane attention layers.
        dropout: attention block dropout.
        ff_multiplier: attention block feed-forward width in units of D.
        boundaries: also encode the left and right bound polylines.
        hops: reach of the predecessor / successor relations, ``>= 1``.
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        num_types: int,
        num_relations: int,
        num_layers: int,
        dropout: float,
        ff_multiplier: int,
        boundaries: bool = False,
        hops: int = 1,
    ) -> None:
        super().__init__()
        if hops < 1:
            raise ValueError(f"LaneEncoder: hops must be >= 1, got {hops}")
        self.hops = hops
        self.length_mlp = MLP(1, dim, dim)
        self.type_embedding = nn.Embedding(num_types, dim)
        self.segment_mlp = MLP(SEGMENT_FEATURES, dim, dim)
        self.segment_attention = AttentionBlock(
            dim, num_heads, dropout, ff_multiplier, edges=False, self_attention=False
        )
        self.relation_mlp = MLP(EDGE_FEATURES, dim, dim)
        self.relation_embedding = nn.Embedding(num_relations, dim)
        self.lane_attention = nn.ModuleList(
            AttentionBlock(dim, num_heads, dropout, ff_multiplier, edges=True, self_attention=True)
            for _ in range(num_layers)
        )
        # Created last and only when switched on, so that the default encoder's parameters (and
        # their seeded initial values) are those it always had.
        self.polyline_embedding = nn.Embedding(POLYLINE_KINDS, dim) if boundaries else None
        self.hop_embedding = nn.Embedding(hops, dim) if hops > 1 and num_layers else None

    def encode(self, lane: TensorDict | dict[str, torch.Tensor]) -> torch.Tensor:
        """:meth:`forward` on a ``lane`` sub-batch (:mod:`prediction.batch` keys): lane
        embeddings ``[B, M, D]``. ``left_bound`` / ``right_bound`` are passed when present (and
        read only with ``boundaries``)."""
        return self(
            lane["position"],
            lane["heading"],
            lane["length"],
            lane["type"],
            lane["points"],
            lane["mask"],
            lane["relation"],
            lane.get("left_bound", None),
            lane.get("right_bound", None),
        )

    def forward(
        self,
        position: torch.Tensor,
        heading: torch.Tensor,
        length: torch.Tensor,
        lane_type: torch.Tensor,
        points: torch.Tensor,
        mask: torch.Tensor,
        relation: torch.Tensor,
        left_bound: torch.Tensor | None = None,
        right_bound: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Lane embeddings ``[B, M, D]`` (padding lanes get finite values that nothing reads).

        Args:
            position: ``[B, M, 2]`` midpoint, metres.
            heading: ``[B, M]`` radians.
            length: ``[B, M]`` metres.
            lane_type: ``[B, M]`` int64.
            points: ``[B, M, P, 2]`` centerline points, metres.
            mask: ``[B, M]`` bool, real lanes.
            relation: ``[B, M, M]`` int64 one-hop codes, ``relation[b, i, j]``: how lane j
                relates to lane i.
            left_bound, right_bound: ``[B, M, P, 2]`` bound points, metres, same frame as
                ``points``; required with ``boundaries``, not read without.

        Raises:
            ValueError: ``boundaries`` is on and a bound is missing.
        """
        x = self.length_mlp(length.unsqueeze(-1)) + self.type_embedding(lane_type)
        if self.polyline_embedding is None:
            lines = points.unsqueeze(-3)  # [B, M, 1, P, 2]
        elif left_bound is None or right_bound is None:
            raise ValueError(
                "LaneEncoder: lane_boundaries is on but the lanes have no left_bound / "
                "right_bound (prediction.batch keys)"
            )
        else:
            lines = torch.stack([points, left_bound, right_bound], dim=-3)  # [B, M, 3, P, 2]
        local = rotate(lines - position[:, :, None, None], -heading[:, :, None, None])
        seg_length, seg_direction = unit_or_zero(local[..., 1:, :] - local[..., :-1, :])
        midpoint = 0.5 * (local[..., 1:, :] + local[..., :-1, :])
        segments = self.segment_mlp(
            torch.cat([midpoint, seg_length.unsqueeze(-1), seg_direction], dim=-1)
        )  # [B, M, C, P-1, D], C polylines
        if self.polyline_embedding is not None:
            segments = segments + self.polyline_embedding.weight[:, None]
        segments = segments.flatten(2, 3)  # [B, M, C * (P-1), D]
        x = self.segment_attention(
            x,
            self.segment_attention.source(segments),
            None,
            None,
            query_pattern="bm",
            source_pattern="bms",
        )
        if not self.lane_attention:
            return x
        relation, hop = lane_hop_relations(relation, mask, self.hops)
        edge_mask = (relation > 0) & mask.unsqueeze(-1) & mask.unsqueeze(-2)  # [B, M(i), M(j)]
        b, i, j = edge_mask.nonzero(as_tuple=True)
        features = edge_features(position[b, j], heading[b, j], position[b, i], heading[b, i])
        embedding = self.relation_mlp(features) + self.relation_embedding(relation[b, i, j])
        if self.hop_embedding is not None:
            embedding = embedding + self.hop_embedding(hop[b, i, j] - 1)
        edges = SparseEdges(edge_mask, embedding)
        terms = edge_terms(list(self.lane_attention), edges)  # every layer's, in one matmul
        for block, term in zip(self.lane_attention, terms, strict=True):
            x = block(
                x,
                block.source(x),
                term,
                edge_mask,
                query_pattern="bm",
                source_pattern="bs",
                edge_pattern="bms",
                mask_pattern="bms",
            )
        return x
