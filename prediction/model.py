"""HPNet (CVPR 2024) for joint (or marginal) multi-agent trajectory forecasting.

Layout names used in shapes: ``B`` scenes, ``T`` prediction steps (queries), ``S`` source steps
(``S = T`` in the batched forward; the cached window plus now when streaming), ``N`` agents,
``M`` lanes, ``K`` modes, ``F`` future steps, ``D`` hidden width, ``H`` heads, ``d = D / H``.

Pipeline per step ``t`` (everything causal: nothing at step ``t`` reads a later step):

1. agent embeddings ``E_a[t, n]``, lane embeddings ``E_m`` (segment → lane, lane → lane
   attention), relative edge embeddings (lane → agent within R1, agent history within I1,
   agent → agent within R2, own predictions within I2);
2. stage 1: learnable mode queries; spatial + temporal cross-attention, summed; Triple
   Factorized Attention (Agent → Historical Prediction → Mode) × ``num_tfa_layers``; MLP decoder
   → proposal ``L¹`` in the agent's frame at ``t``;
3. stage 2: the (detached) proposal re-encoded by an MLP as mode queries; the same pipeline
   with its own weights → refinement ``ΔL``, ``L² = L¹ + ΔL``, and scores. With
   ``refine_frame="midpoint"`` stage 2 reads edges rebuilt per mode around the proposal's
   midpoint pose (:meth:`HPNet.refine_context`), and ``ΔL`` is decoded in that frame.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import torch
from tensordict import TensorDict
from torch import nn

from envs.scene import DT
from prediction.baselines import CV_MODES, constant_velocity_paths
from prediction.config import HPNetConfig
from prediction.encoders import AgentEncoder, LaneEncoder
from prediction.geometry import (
    EDGE_FEATURES,
    TEMPORAL_EDGE_FEATURES,
    edge_features,
    path_pose,
    rotate,
)
from prediction.layers import (
    MLP,
    AttentionBlock,
    SparseEdges,
    align,
    complete_edges,
    edge_terms,
    folded,
    node_layout,
)
from prediction.stream_store import Operand


class SourceMemory(Protocol):
    """Supplies the past part of the temporal / historical-prediction sources.

    ``extend(name, key, value)`` gets the keys and values ``[B, T, N, ..., H, d]`` computed for
    the query steps and returns them for all ``S`` source steps (``[B, S, N, ..., H, d]``).
    The batched forward (``S = T``) uses them unchanged; the streaming state prepends its cache.
    """

    def extend(
        self, name: str, key: torch.Tensor, value: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]: ...

    def extend_sources(
        self, name: str, key: torch.Tensor, value: torch.Tensor
    ) -> tuple[Operand, Operand]:
        """:meth:`extend` for an attention's source keys and values: they may come as
        :class:`prediction.stream_store.RingRows`, which the attention reads where they lie."""
        ...


class _NoMemory:
    """The batched forward's memory: the query steps are all the source steps."""

    def extend(
        self, name: str, key: torch.Tensor, value: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return key, value

    extend_sources = extend


@dataclass
class SceneContext:
    """What a stage reads, for ``T`` query steps and ``S`` source steps.

    :meth:`HPNet.context` gives stage 1's (and, with ``refine_frame="current"``, stage 2's)
    context, whose edge sets have no mode axis (``[B, T, N, source]``, shared by the K modes);
    :meth:`HPNet.refine_context` gives stage 2's in the midpoint frame, whose edge sets
    ``spatial``, ``temporal``, ``agent``, ``history`` are ``[B, T, N, K, source]``
    (``per_mode``) and which has ``mode`` edges.

    Attributes:
        agent_embedding: ``[B, T, N, D]`` agent embeddings at the query steps.
        lane_embedding: ``[B, M, D]``.
        lane_sources: per stage (proposal, refinement), the spatial attention's lane keys and
            values ``[B, M, H, d]`` (:meth:`HPNet.lane_sources`).
        spatial: lane → agent edges ``[B, T, N, M]`` (lanes within R1).
        temporal: own-history edges ``[B, T, N, S]`` (within I1, valid sources).
        agent: agent → agent edges ``[B, T, N, N]`` (within R2, same step, no self edge).
        history: own-prediction edges ``[B, T, N, S]`` (within I2, valid sources).
        valid: ``[B, T, N]`` bool, agent observed at the query step.
        position: ``[B, T, N, 2]`` metres, agent position at the query step.
        heading: ``[B, T, N]`` radians, agent heading at the query step.
        velocity: ``[B, T, N, 2]`` m/s, scene frame, agent velocity at the query step.
        source_position: ``[B, S, N, 2]`` metres, agent position at the source steps.
        source_heading: ``[B, S, N]`` radians, agent heading at the source steps.
        lag: ``[T, S]`` int64, query step minus source step (>= 0 for past sources).
        lane_position: ``[B, M, 2]`` metres, lane midpoints.
        lane_heading: ``[B, M]`` radians.
        lane_mask: ``[B, M]`` bool, real lanes.
        mode: mode → mode edges ``[B, T, N, K, K]`` (target mode, source mode), or None: the
            Mode attention has no edges.
        per_mode: the edge sets have a mode axis (``[B, T, N, K, source]``).
    """

    agent_embedding: torch.Tensor
    lane_embedding: torch.Tensor
    lane_sources: tuple[EdgeTerm, EdgeTerm]
    spatial: SparseEdges
    temporal: SparseEdges
    agent: SparseEdges
    history: SparseEdges
    valid: torch.Tensor
    position: torch.Tensor
    heading: torch.Tensor
    velocity: torch.Tensor
    source_position: torch.Tensor
    source_heading: torch.Tensor
    lag: torch.Tensor
    lane_position: torch.Tensor
    lane_heading: torch.Tensor
    lane_mask: torch.Tensor
    mode: SparseEdges | None = None
    per_mode: bool = False

    @property
    def edge_pattern(self) -> str:
        """Einsum letters of the edge sets (``s`` the source axis): ``"btns"`` or ``"btnks"``."""
        return "btnks" if self.per_mode else "btns"


EdgeTerm = tuple[torch.Tensor, torch.Tensor]
"""Dense edge key and value terms ``([*edge, H, d], [*edge, H, d])`` of one attention block."""


@dataclass
class StageTerms:
    """What one stage's blocks read besides the queries and the memory: the lanes' spatial
    keys/values and the edge terms (:func:`prediction.layers.edge_terms`).

    Attributes:
        lane: spatial attention's lane keys and values ``[B, M, H, d]`` pair.
        spatial: lane → agent ``[B, T, N, M, H, d]`` pair (the lanes' keys and values added,
            unless :attr:`SceneContext.per_mode`: :meth:`HPNet.stage_terms`).
        temporal: own history ``[B, T, N, S, H, d]`` pair (likewise the temporal sources').
        agent: per TFA layer, agent → agent ``[B, T, N, N, H, d]`` (None without the block).
        history: per TFA layer, own predictions ``[B, T, N, S, H, d]`` (None without it).
        mode: per TFA layer, mode → mode ``[B, T, N, K, K, H, d]`` (None: no mode edges).

    In the midpoint frame (:attr:`SceneContext.per_mode`) the spatial, temporal, agent and
    history terms have a mode axis after ``N``: ``[B, T, N, K, source, H, d]``.
    """

    lane: EdgeTerm
    spatial: EdgeTerm
    temporal: EdgeTerm
    agent: list[EdgeTerm | None]
    history: list[EdgeTerm | None]
    mode: list[EdgeTerm | None]


def _layout(context: SceneContext) -> dict[str, str]:
    """The attention blocks' query / edge / mask letters for a context's edge sets."""
    pattern = context.edge_pattern
    return {"query_pattern": "btnk", "edge_pattern": pattern, "mask_pattern": pattern}


class TFALayer(nn.Module):
    """One Triple Factorized Attention layer: Agent → Historical Prediction → Mode attention,
    each present unless switched off.

    Args:
        config: the model's configuration.
        mode_edges: the Mode attention takes mode → mode edge embeddings (stage 2 in the
            midpoint frame).
    """

    def __init__(self, config: HPNetConfig, mode_edges: bool = False) -> None:
        super().__init__()
        args = (config.hidden_dim, config.num_heads, config.dropout, config.ff_multiplier)
        self.agent = (
            AttentionBlock(*args, edges=True, self_attention=True)
            if config.use_agent_attention
            else None
        )
        self.history = (
            AttentionBlock(*args, edges=True, self_attention=True)
            if config.use_hp_attention
            else None
        )
        self.mode = (
            AttentionBlock(*args, edges=mode_edges, self_attention=True)
            if config.use_mode_attention
            else None
        )

    def forward(
        self,
        x: torch.Tensor,
        context: SceneContext,
        memory: SourceMemory,
        name: str,
        agent_edge: EdgeTerm | None,
        history_edge: EdgeTerm | None,
        mode_edge: EdgeTerm | None,
    ) -> torch.Tensor:
        """Prediction embeddings ``[B, T, N, K, D]`` -> the same shape (edge terms of the
        agent, Historical Prediction and Mode blocks from :class:`StageTerms`)."""
        layout = _layout(context)
        if self.agent is not None:
            q, source = self.agent.query_source(x)
            x = self.agent(
                x, source, agent_edge, context.agent.mask, source_pattern="btsk", q=q, **layout
            )
        if self.history is not None:
            q, source = self.history.query_source(x)
            x = self.history(
                x,
                memory.extend_sources(name, *source),
                history_edge,
                context.history.mask,
                source_pattern="bsnk",
                q=q,
                **layout,
            )
        if self.mode is not None:
            q, source = self.mode.query_source(x)
            edges = context.mode  # None: every mode attends every mode, no edge term
            x = self.mode(
                x,
                source,
                mode_edge,
                None if edges is None else edges.mask,
                query_pattern="btnk",
                source_pattern="btns",
                edge_pattern="btnks",
                mask_pattern="btnks",
                q=q,
            )
        return x


def _context_query(block: AttentionBlock, query: torch.Tensor) -> torch.Tensor:
    """:meth:`AttentionBlock.query` of a stage's queries; stage 1's are the mode queries
    ``[K, D]``, a parameter, so theirs is cached while autograd is off (a stream's frames)."""
    if query.dim() > 2:
        return block.query(query)
    params = (query, *block.norm_query.parameters(), *block.to_q.parameters())
    return folded(block, "mode_query", params, lambda: block.query(query))


class Stage(nn.Module):
    """Spatio-temporal context attention + Triple Factorized Attention + an MLP decoder.

    Args:
        config: the model's configuration.
        out_dim: decoder output width (``F * 2``).
        mode_edges: the Mode attention blocks take mode → mode edges.
    """

    def __init__(self, config: HPNetConfig, out_dim: int, mode_edges: bool = False) -> None:
        super().__init__()
        args = (config.hidden_dim, config.num_heads, config.dropout, config.ff_multiplier)
        self.spatial = AttentionBlock(*args, edges=True, self_attention=False)
        self.temporal = AttentionBlock(*args, edges=True, self_attention=False)
        self.layers = nn.ModuleList(
            TFALayer(config, mode_edges) for _ in range(config.num_tfa_layers)
        )
        self.decoder = MLP(config.hidden_dim, config.hidden_dim, out_dim)

    def forward(
        self,
        query: torch.Tensor,
        context: SceneContext,
        memory: SourceMemory,
        name: str,
        edges: StageTerms,
    ) -> torch.Tensor:
        """Mode queries ``[B, T, N, K, D]``, or ``[K, D]`` shared by every (t, n) (then the
        context attentions project K queries only) -> prediction embeddings ``[B, T, N, K, D]``.
        """
        batch, steps, agents = context.valid.shape
        modes, heads = query.shape[-2], self.spatial.num_heads
        shape = (batch, steps, agents, modes, heads, self.spatial.head_dim)
        layout = _layout(context)
        if context.per_mode:
            # the edge sets have a mode axis: the node keys/values stay a contraction of their
            # own (added into the edge terms they would be copied K times, their gradient
            # summed back)
            history = memory.extend_sources(
                f"{name}.temporal", *self.temporal.source(context.agent_embedding)
            )
            sources = (edges.lane, history)
        else:  # the node keys/values are in the dense edge terms (HPNet.stage_terms)
            sources = (None, None)
        out = []
        for block, mask, source, node_pattern, edge in zip(
            (self.spatial, self.temporal),
            (context.spatial, context.temporal),
            sources,
            ("bs", "bsn"),
            (edges.spatial, edges.temporal),
            strict=True,
        ):
            out.append(
                block(
                    query,
                    source,
                    edge,
                    mask.mask,
                    q=_context_query(block, query).expand(shape),
                    source_pattern=node_pattern,
                    **layout,
                )
            )
        spatial, temporal = out
        x = spatial + temporal
        for i, layer in enumerate(self.layers):
            x = layer(
                x,
                context,
                memory,
                f"{name}.history{i}",
                edges.agent[i],
                edges.history[i],
                edges.mode[i],
            )
        return x


_EDGE_DIMS = "btns"
"""Letters of a context edge set's mask ``[B, T, N, S]``: batch, query step, target agent,
source (lane, step or agent)."""


def _edge_set(
    mask: torch.Tensor, mlp: MLP, *inputs: tuple[torch.Tensor, str]
) -> tuple[SparseEdges, torch.Tensor]:
    """The edges of ``mask`` ``[B, T, N, S]`` embedded by ``mlp``, and their features
    ``[E, F]``.

    ``inputs`` are :func:`prediction.geometry.edge_features`' arguments in its order, each with
    the letters of :data:`_EDGE_DIMS` its leading dims stand for (``"bs"``: a lane's, per batch
    and source; further dims, such as a position's 2, follow). Where
    :func:`prediction.layers.complete_edges` says so, every cell gets a row (the inputs
    broadcast over the mask, :meth:`SparseEdges.complete`); otherwise the inputs are gathered
    at the mask's edges.
    """
    if complete_edges(mask):
        parts = []
        for tensor, letters in inputs:
            extra = "".join(str(i) for i in range(tensor.dim() - len(letters)))  # trailing dims
            parts.append(align(tensor, letters + extra, _EDGE_DIMS + extra))
        features = edge_features(*parts).flatten(0, -2)
        return SparseEdges.complete(mask, mlp(features)), features
    index = dict(zip(_EDGE_DIMS, mask.nonzero(as_tuple=True), strict=True))
    gathered = [tensor[tuple(index[letter] for letter in letters)] for tensor, letters in inputs]
    features = edge_features(*gathered)
    return SparseEdges(mask, mlp(features)), features


class HPNet(nn.Module):
    """HPNet: :meth:`forward` maps a scene batch (:mod:`prediction.batch`) to forecasts.

    Args:
        config: hyper-parameters (:class:`prediction.HPNetConfig`).
    """

    def __init__(self, config: HPNetConfig) -> None:
        super().__init__()
        self.config = config
        dim, future = config.hidden_dim, config.future_steps
        self.agent_encoder = AgentEncoder(dim, config.num_agent_types)
        self.lane_encoder = LaneEncoder(
            dim,
            config.num_heads,
            config.num_lane_types,
            config.num_lane_relations,
            config.num_lane_layers,
            config.dropout,
            config.ff_multiplier,
            boundaries=config.lane_boundaries,
            hops=config.lane_hops,
        )
        self.spatial_edges = MLP(EDGE_FEATURES, dim, dim)
        self.temporal_edges = MLP(TEMPORAL_EDGE_FEATURES, dim, dim)
        self.agent_edges = MLP(EDGE_FEATURES, dim, dim) if config.use_agent_attention else None
        self.history_edges = (
            MLP(TEMPORAL_EDGE_FEATURES, dim, dim) if config.use_hp_attention else None
        )
        # Unit-scale mode queries (as an embedding table's init): each mode's identity must be
        # as large as the scene context it is summed with, or the K modes start (and stay) alike.
        self.mode_queries = nn.Parameter(torch.randn(config.num_modes, dim))
        self.proposal_stage = Stage(config, future * 2)
        self.proposal_encoder = MLP(future * 2, dim, dim)
        midpoint = config.refine_frame == "midpoint"
        self.refine_stage = Stage(config, future * 2, mode_edges=midpoint)
        self.score_head = MLP(dim, dim, 1, bias=False)
        if midpoint:  # stage 2's own edge MLPs: its edges are rebuilt around the midpoints
            self.refine_spatial_edges = MLP(EDGE_FEATURES, dim, dim)
            self.refine_temporal_edges = MLP(TEMPORAL_EDGE_FEATURES, dim, dim)
            self.refine_agent_edges = (
                MLP(EDGE_FEATURES, dim, dim) if config.use_agent_attention else None
            )
            self.refine_history_edges = (
                MLP(TEMPORAL_EDGE_FEATURES, dim, dim) if config.use_hp_attention else None
            )
            self.refine_mode_edges = (
                MLP(EDGE_FEATURES, dim, dim) if config.use_mode_attention else None
            )

    # ----------------------------------------------------------------------------- context
    def encode_lanes(self, lane: TensorDict | dict[str, torch.Tensor]) -> torch.Tensor:
        """Lane embeddings ``[B, M, D]`` of a ``lane`` sub-batch (:mod:`prediction.batch` keys;
        ``left_bound`` / ``right_bound`` are read only with ``config.lane_boundaries``)."""
        return self.lane_encoder.encode(lane)

    def context(
        self,
        track: dict[str, torch.Tensor],
        times: torch.Tensor,
        num_queries: int,
        lane: TensorDict | dict[str, torch.Tensor],
        lane_embedding: torch.Tensor,
        lane_sources: tuple[EdgeTerm, EdgeTerm] | None = None,
    ) -> SceneContext:
        """The :class:`SceneContext` of the last ``num_queries`` of ``S`` source steps.

        Args:
            track: agent tensors over the source steps: ``position`` ``[B, S, N, 2]`` metres,
                ``velocity`` ``[B, S, N, 2]`` m/s, ``heading`` ``[B, S, N]`` radians,
                ``valid`` ``[B, S, N]`` bool; and per agent ``length``, ``width`` ``[B, N]``
                metres, ``type`` ``[B, N]`` int64.
            times: ``[S]`` int64 step index of each source step (increasing).
            num_queries: T, the query steps (the last T source steps).
            lane: ``position`` ``[B, M, 2]``, ``heading`` ``[B, M]``, ``mask`` ``[B, M]``.
            lane_embedding: ``[B, M, D]`` from :meth:`encode_lanes`.
            lane_sources: :meth:`lane_sources` of ``lane_embedding`` when already computed.
        """
        cfg = self.config
        pos_s, head_s, valid_s = track["position"], track["heading"], track["valid"]
        pos, head = pos_s[:, -num_queries:], head_s[:, -num_queries:]
        vel, valid = track["velocity"][:, -num_queries:], valid_s[:, -num_queries:]
        agent_embedding = self.agent_encoder(
            vel,
            head,
            track["length"].unsqueeze(1),
            track["width"].unsqueeze(1),
            track["type"].unsqueeze(1),
        )

        # lane -> agent within R1: [B, T, N, M]
        lane_pos, lane_head = lane["position"], lane["heading"]
        near = (pos.unsqueeze(3) - lane_pos[:, None, None]).norm(dim=-1) <= cfg.spatial_radius
        mask = near & valid.unsqueeze(-1) & lane["mask"][:, None, None]
        lanes, agents = ((lane_pos, "bs"), (lane_head, "bs")), ((pos, "btn"), (head, "btn"))
        spatial, _ = _edge_set(mask, self.spatial_edges, *lanes, *agents)

        # own history (temporal) and own predictions (history): [B, T, N, S]
        lag = times[-num_queries:].unsqueeze(1) - times.unsqueeze(0)  # [T, S] steps, >= 0 past
        pair_valid = valid.unsqueeze(-1) & valid_s.permute(0, 2, 1).unsqueeze(1)  # [B, T, N, S]
        delta = -lag.to(pos.dtype) * DT  # [T, S] seconds, source time minus query time
        own_past = ((pos_s, "bsn"), (head_s, "bsn"))

        def history_edges(span: int, mlp: MLP) -> tuple[SparseEdges, torch.Tensor]:
            """The own-history edges ``[B, T, N, S]`` within ``span`` steps, embedded by
            ``mlp``, and their features ``[E, TEMPORAL_EDGE_FEATURES]``."""
            window = (lag >= 0) & (lag <= span)
            mask = pair_valid & window[None, :, None, :]
            return _edge_set(mask, mlp, *own_past, *agents, (delta, "ts"))

        temporal, features = history_edges(cfg.temporal_span, self.temporal_edges)
        if self.history_edges is None:
            history = temporal
        elif cfg.hp_span == cfg.temporal_span:  # the same edges (I1 = I2), their own MLP
            history = temporal.with_values(self.history_edges(features))
        else:
            history, _ = history_edges(cfg.hp_span, self.history_edges)

        # agent -> agent within R2, same step, no self edge: [B, T, N(target), N(source)]
        if self.agent_edges is not None:
            count = pos.shape[2]
            near = (pos.unsqueeze(3) - pos.unsqueeze(2)).norm(dim=-1) <= cfg.agent_radius
            eye = torch.eye(count, dtype=torch.bool, device=pos.device)
            mask = near & valid.unsqueeze(-1) & valid.unsqueeze(-2) & ~eye
            others = ((pos, "bts"), (head, "bts"))  # the source agent on the source axis
            agent, _ = _edge_set(mask, self.agent_edges, *others, *agents)
        else:
            agent = temporal
        return SceneContext(
            agent_embedding=agent_embedding,
            lane_embedding=lane_embedding,
            lane_sources=self.lane_sources(lane_embedding)
            if lane_sources is None
            else lane_sources,
            spatial=spatial,
            temporal=temporal,
            agent=agent,
            history=history,
            valid=valid,
            position=pos,
            heading=head,
            velocity=vel,
            source_position=pos_s,
            source_heading=head_s,
            lag=lag,
            lane_position=lane_pos,
            lane_heading=lane_head,
            lane_mask=lane["mask"],
        )

    def refine_context(
        self, context: SceneContext, proposal: torch.Tensor, memory: SourceMemory
    ) -> tuple[SceneContext, torch.Tensor, torch.Tensor]:
        """Stage 2's context in the midpoint frame (``refine_frame="midpoint"``).

        Every mode's proposal is given a pose at its midpoint, point ``F/2 - 1`` (t + 1.5 s for
        F = 30), heading along the proposal there (:func:`prediction.geometry.path_pose`: the
        agent's heading where it stands), and every edge of stage 2 is rebuilt in that frame,
        per mode: lanes within R1 of the midpoint; the agent's own history (time differences
        measured to the midpoint's time); the same agent and mode's midpoints at
        ``t - I2 .. t`` (the past ones from ``memory``, name ``"refine.midpoint"``); the other
        agents' midpoints of the same mode within R2; the agent's K midpoints (Mode attention).

        Args:
            context: :meth:`context` (stage 1's).
            proposal: ``[B, T, N, K, F, 2]`` metres, the detached proposal in the agent's frame
                at ``t``.
            memory: supplies the past midpoints.

        Returns:
            The context (``per_mode``), the midpoint ``[B, T, N, K, 2]`` metres and heading
            ``[B, T, N, K]`` radians in the agent's frame at ``t``.
        """
        cfg = self.config
        index = max(cfg.future_steps // 2 - 1, 0)
        local_point, local_angle = path_pose(proposal, index)  # agent frame at t
        angle = context.heading.unsqueeze(-1)  # [B, T, N, 1]
        mid_pos = rotate(local_point, angle) + context.position.unsqueeze(-2)  # [B, T, N, K, 2]
        mid_head = local_angle + angle  # [B, T, N, K]
        valid = context.valid
        modes = mid_head.shape[-1]

        def per_mode(mask: torch.Tensor) -> torch.Tensor:
            """A mode-independent ``[B, T, N, S]`` mask repeated over the modes."""
            return mask.unsqueeze(3).expand(*mask.shape[:3], modes, mask.shape[3])

        # lane -> (agent, mode) within R1 of the midpoint: [B, T, N, K, M]
        lane_pos, lane_head = context.lane_position, context.lane_heading
        near = (mid_pos.unsqueeze(-2) - lane_pos[:, None, None, None]).norm(dim=-1)
        lanes = context.lane_mask[:, None, None, None]
        mask = (near <= cfg.spatial_radius) & valid[..., None, None] & lanes
        b, t, n, k, m = mask.nonzero(as_tuple=True)
        features = edge_features(
            lane_pos[b, m], lane_head[b, m], mid_pos[b, t, n, k], mid_head[b, t, n, k]
        )
        spatial = SparseEdges(mask, self.refine_spatial_edges(features))

        # own history, seen from the midpoint: [B, T, N, K, S]
        shift = index + 1  # steps from t to the midpoint
        mask = per_mode(context.temporal.mask)
        b, t, n, k, s = mask.nonzero(as_tuple=True)
        features = edge_features(
            context.source_position[b, s, n],
            context.source_heading[b, s, n],
            mid_pos[b, t, n, k],
            mid_head[b, t, n, k],
            -(context.lag[t, s] + shift).to(mid_pos.dtype) * DT,
        )
        temporal = SparseEdges(mask, self.refine_temporal_edges(features))

        # the same agent and mode's midpoints at t - I2 .. t: [B, T, N, K, S]
        direction = torch.stack([torch.cos(mid_head), torch.sin(mid_head)], dim=-1)
        past_pos, past_dir = memory.extend("refine.midpoint", mid_pos, direction)
        if self.refine_history_edges is None:
            history = temporal
        else:
            past_head = torch.atan2(past_dir[..., 1], past_dir[..., 0])  # [B, S, N, K]
            mask = per_mode(context.history.mask)
            b, t, n, k, s = mask.nonzero(as_tuple=True)
            features = edge_features(
                past_pos[b, s, n, k],
                past_head[b, s, n, k],
                mid_pos[b, t, n, k],
                mid_head[b, t, n, k],
                -context.lag[t, s].to(mid_pos.dtype) * DT,
            )
            history = SparseEdges(mask, self.refine_history_edges(features))

        # the other agents' midpoints of the same mode within R2: [B, T, N, K, N(source)]
        if self.refine_agent_edges is None:
            agent = temporal
        else:
            by_mode = mid_pos.transpose(2, 3)  # [B, T, K, N, 2]
            near = (by_mode.unsqueeze(4) - by_mode.unsqueeze(3)).norm(dim=-1).transpose(2, 3)
            count = valid.shape[-1]
            eye = torch.eye(count, dtype=torch.bool, device=valid.device)
            pair = valid.unsqueeze(-1) & valid.unsqueeze(-2) & ~eye  # [B, T, N, N]
            mask = (near <= cfg.agent_radius) & pair.unsqueeze(3)
            b, t, n, k, j = mask.nonzero(as_tuple=True)
            features = edge_features(
                mid_pos[b, t, j, k], mid_head[b, t, j, k], mid_pos[b, t, n, k], mid_head[b, t, n, k]
            )
            agent = SparseEdges(mask, self.refine_agent_edges(features))

        # the agent's K midpoints (self included): [B, T, N, K, K]
        mode = None
        if self.refine_mode_edges is not None:
            mask = valid[..., None, None].expand(*valid.shape, modes, modes)
            b, t, n, k, j = mask.nonzero(as_tuple=True)
            features = edge_features(
                mid_pos[b, t, n, j], mid_head[b, t, n, j], mid_pos[b, t, n, k], mid_head[b, t, n, k]
            )
            mode = SparseEdges(mask, self.refine_mode_edges(features))
        refined = dataclasses.replace(
            context,
            spatial=spatial,
            temporal=temporal,
            agent=agent,
            history=history,
            mode=mode,
            per_mode=True,
        )
        return refined, local_point, local_angle

    # ----------------------------------------------------------------------------- decoding
    def lane_sources(self, lane_embedding: torch.Tensor) -> tuple[EdgeTerm, EdgeTerm]:
        """Per stage (proposal, refinement), the spatial attention's keys and values
        ``[B, M, H, d]`` of lane embeddings ``[B, M, D]`` (static for a map: a stream keeps them).
        """
        proposal, refine = (
            stage.spatial.source(lane_embedding)
            for stage in (self.proposal_stage, self.refine_stage)
        )
        return proposal, refine

    def stage_terms(
        self, context: SceneContext, memory: SourceMemory, which: Sequence[int] = (0, 1)
    ) -> list[StageTerms]:
        """Lane keys/values and edge terms of the blocks of the stages ``which`` (0: proposal,
        1: refinement) that read ``context``'s edges, one matmul per edge kind
        (:func:`prediction.layers.edge_terms`), in the order of ``which``.

        Where the edge sets have no mode axis, every lane / history step the spatial and
        temporal queries read is an edge slot (their masks are the edge masks), so the node
        keys/values (the lanes', and the temporal sources' from ``memory``) are written into the
        dense edge terms: the attention then makes one contraction instead of two, and
        :attr:`StageTerms.spatial` / :attr:`StageTerms.temporal` hold both.
        """
        stages = [(self.proposal_stage, self.refine_stage)[i] for i in which]
        nodes: dict[str, list[EdgeTerm] | None] = {"spatial": None, "temporal": None}
        if not context.per_mode:
            pattern = context.edge_pattern
            names = [("proposal", "refine")[i] for i in which]
            lane = [context.lane_sources[i] for i in which]
            history = [
                memory.extend(f"{name}.temporal", *stage.temporal.source(context.agent_embedding))
                for name, stage in zip(names, stages, strict=True)
            ]
            nodes = {
                kind: [tuple(node_layout(term, source, pattern) for term in pair) for pair in pairs]
                for kind, source, pairs in (("spatial", "bs", lane), ("temporal", "bsn", history))
            }
        spatial = edge_terms([stage.spatial for stage in stages], context.spatial, nodes["spatial"])
        temporal = edge_terms(
            [stage.temporal for stage in stages], context.temporal, nodes["temporal"]
        )
        layers = len(self.proposal_stage.layers)
        kinds = [("agent", context.agent), ("history", context.history)]
        if context.mode is not None:
            kinds.append(("mode", context.mode))
        per_layer: dict[str, list[EdgeTerm | None]] = {"mode": [None] * layers * len(stages)}
        for kind, edges in kinds:
            blocks = [getattr(layer, kind) for stage in stages for layer in stage.layers]
            present = [block for block in blocks if block is not None]
            per_layer[kind] = edge_terms(present, edges) if present else [None] * len(blocks)
        return [
            StageTerms(
                lane=context.lane_sources[stage],
                spatial=spatial[i],
                temporal=temporal[i],
                agent=per_layer["agent"][i * layers : (i + 1) * layers],
                history=per_layer["history"][i * layers : (i + 1) * layers],
                mode=per_layer["mode"][i * layers : (i + 1) * layers],
            )
            for i, stage in enumerate(which)
        ]

    def proposal_prior(self, context: SceneContext) -> torch.Tensor:
        """The proposal's prior ``[B, T, N, K or 1, F, 2]``, metres in each agent's frame at its
        query step, from the agent's velocity there (frame-independent, so equivariance holds):
        ``"constant_velocity"``: where it would be at the ``F`` future frames at that velocity
        (one path for every mode); ``"constant_velocity_modes"``: mode ``k`` follows the
        constant-velocity baseline's mode ``k`` (:data:`prediction.baselines.CV_MODES`: the
        same speed, slower, faster, turning left, turning right, stopping)."""
        cfg = self.config
        local = rotate(context.velocity, -context.heading)  # [B, T, N, 2]
        if cfg.trajectory_prior == "constant_velocity":
            frames = torch.arange(1, cfg.future_steps + 1, device=local.device).to(local.dtype)
            return (local.unsqueeze(-2) * (frames * DT).unsqueeze(-1)).unsqueeze(3)
        chosen = CV_MODES[: cfg.num_modes]
        factor = local.new_tensor([mode[0] for mode in chosen])
        yaw_rate = local.new_tensor([mode[1] for mode in chosen])
        return constant_velocity_paths(
            torch.zeros_like(local), local, factor, yaw_rate, cfg.future_steps, DT
        )

    def decode(self, context: SceneContext, memory: SourceMemory | None = None) -> TensorDict:
        """Both stages on a context; outputs per query step in the scene frame.

        With ``refine_frame="midpoint"`` stage 2 reads :meth:`refine_context` instead of
        ``context``, its queries encode the proposal in the midpoint frame, and its ``ΔL`` is
        decoded in that frame and rotated back.

        Returns:
            TensorDict (batch ``[B]``): ``proposal`` and ``trajectory`` ``[B, T, K, N, F, 2]``
            metres (0 where the agent is not observed at the step); ``logits`` ``[B, T, K]``
            (joint) or ``[B, T, N, K]`` (marginal); ``valid`` ``[B, T, N]`` bool.
        """
        memory = _NoMemory() if memory is None else memory
        cfg = self.config
        valid = context.valid
        batch = valid.shape[0]
        midpoint = cfg.refine_frame == "midpoint"
        if midpoint:
            (proposal_terms,) = self.stage_terms(context, memory, (0,))
        else:
            proposal_terms, refine_terms = self.stage_terms(context, memory)
        modes = self.mode_queries  # [K, D]
        # The mode query is added again before each decoder and to the refinement queries: the
        # attention blocks' shared context grows over training and would otherwise wash out the
        # mode identity, and winner-takes-all then trains every mode towards the same mean.
        embedding = self.proposal_stage(modes, context, memory, "proposal", proposal_terms)
        proposal = self.proposal_stage.decoder(embedding + modes).unflatten(
            -1, (cfg.future_steps, 2)
        )
        if cfg.trajectory_prior != "none":
            proposal = proposal + self.proposal_prior(context)
        fixed = proposal.detach()  # the refinement stage learns a correction of it
        if midpoint:
            refine_context, point, angle = self.refine_context(context, fixed, memory)
            (refine_terms,) = self.stage_terms(refine_context, memory, (1,))
            seen = rotate(fixed - point.unsqueeze(-2), -angle.unsqueeze(-1))  # midpoint frame
        else:
            refine_context, seen = context, fixed
        query = self.proposal_encoder(seen.flatten(-2)) + modes
        embedding = self.refine_stage(query, refine_context, memory, "refine", refine_terms)
        delta = self.refine_stage.decoder(embedding + modes).unflatten(-1, (cfg.future_steps, 2))
        if midpoint:  # midpoint frame -> the agent's frame at t
            delta = rotate(delta, angle.unsqueeze(-1))
        scored = embedding.detach() if cfg.detach_scores else embedding
        if cfg.output_mode == "joint":
            weight = valid.to(embedding.dtype)[..., None, None]  # [B, T, N, 1, 1]
            pooled = (scored * weight).sum(2) / weight.sum(2).clamp_min(1.0)
            logits = self.score_head(pooled).squeeze(-1)  # [B, T, K]
        else:
            logits = self.score_head(scored).squeeze(-1)  # [B, T, N, K]

        def to_scene(local: torch.Tensor) -> torch.Tensor:
            angle = context.heading[..., None, None]  # [B, T, N, 1, 1]
            world = rotate(local, angle, context.position[..., None, None, :])
            world = world * valid[..., None, None, None]
            return world.transpose(2, 3)  # [B, T, K, N, F, 2]

        return TensorDict(
            {
                "proposal": to_scene(proposal),
                "trajectory": to_scene(fixed + delta),
                "logits": logits,
                "valid": valid,
            },
            batch_size=[batch],
        )

    # ----------------------------------------------------------------------------- forward
    def forward(self, batch: TensorDict, num_steps: int | None = None) -> TensorDict:
        """Forecasts at every prediction step of a scene batch (:mod:`prediction.batch`).

        Args:
            batch: scene batch, ``batch_size=[B]``; ``agent.target`` is never read.
            num_steps: T, the prediction steps (frames ``0 .. T-1``). None: the target's step
                count when the batch has targets, else every frame.

        Returns:
            See :meth:`decode`: ``proposal`` / ``trajectory`` ``[B, T, K, N, F, 2]`` scene
            frame, ``logits`` ``[B, T, K]`` (joint) or ``[B, T, N, K]`` (marginal), ``valid``.
        """
        agent = batch["agent"]
        frames = agent["valid"].shape[-1]
        if num_steps is None:
            num_steps = agent["target"].shape[2] if "target" in agent else frames
        if not 1 <= num_steps <= frames:
            raise ValueError(f"HPNet.forward: num_steps={num_steps} must be in 1..{frames}")
        track = {
            "position": agent["position"][:, :, :num_steps].transpose(1, 2),
            "velocity": agent["velocity"][:, :, :num_steps].transpose(1, 2),
            "heading": agent["heading"][:, :, :num_steps].transpose(1, 2),
            "valid": (agent["valid"][:, :, :num_steps] & agent["mask"].unsqueeze(-1)).transpose(
                1, 2
            ),
            "length": agent["length"],
            "width": agent["width"],
            "type": agent["type"],
        }
        lane = batch["lane"]
        times = torch.arange(num_steps, device=track["position"].device)
        context = self.context(track, times, num_steps, lane, self.encode_lanes(lane))
        return self.decode(context)
