"""Node and edge encoders of HPNet: agents, lanes (with their polyline segments and relations),
and the relative spatio-temporal edges."""

from __future__ import annotations

import torch
from torch import nn

from prediction.geometry import EDGE_FEATURES, edge_features, rotate, unit_or_zero
from prediction.layers import MLP, AttentionBlock, SparseEdges, edge_terms

AGENT_FEATURES = 5
"""Speed, velocity direction in the agent's frame (unit vector), length, width."""

SEGMENT_FEATURES = 5
"""Segment midpoint in the lane's frame (2), segment length, direction in the lane's frame (2)."""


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
    lane's centerline segments, then lane → lane attention over the lane relations.

    Args:
        dim: D.
        num_heads: attention heads.
        num_types: lane type vocabulary size.
        num_relations: relation codes (0 = none).
        num_layers: lane → lane attention layers (hops).
        dropout: attention block dropout.
        ff_multiplier: attention block feed-forward width in units of D.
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
    ) -> None:
        super().__init__()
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

    def forward(
        self,
        position: torch.Tensor,
        heading: torch.Tensor,
        length: torch.Tensor,
        lane_type: torch.Tensor,
        points: torch.Tensor,
        mask: torch.Tensor,
        relation: torch.Tensor,
    ) -> torch.Tensor:
        """Lane embeddings ``[B, M, D]`` (padding lanes get finite values that nothing reads).

        Args:
            position: ``[B, M, 2]`` midpoint, metres.
            heading: ``[B, M]`` radians.
            length: ``[B, M]`` metres.
            lane_type: ``[B, M]`` int64.
            points: ``[B, M, P, 2]`` centerline points, metres.
            mask: ``[B, M]`` bool, real lanes.
            relation: ``[B, M, M]`` int64, ``relation[b, i, j]``: how lane j relates to lane i.
        """
        x = self.length_mlp(length.unsqueeze(-1)) + self.type_embedding(lane_type)
        local = rotate(points - position.unsqueeze(-2), -heading.unsqueeze(-1))  # [B, M, P, 2]
        seg_length, seg_direction = unit_or_zero(local[..., 1:, :] - local[..., :-1, :])
        midpoint = 0.5 * (local[..., 1:, :] + local[..., :-1, :])
        segments = self.segment_mlp(
            torch.cat([midpoint, seg_length.unsqueeze(-1), seg_direction], dim=-1)
        )  # [B, M, P-1, D]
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
        edge_mask = (relation > 0) & mask.unsqueeze(-1) & mask.unsqueeze(-2)  # [B, M(i), M(j)]
        b, i, j = edge_mask.nonzero(as_tuple=True)
        features = edge_features(position[b, j], heading[b, j], position[b, i], heading[b, i])
        edges = SparseEdges(
            edge_mask,
            self.relation_mlp(features) + self.relation_embedding(relation[b, i, j]),
        )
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
