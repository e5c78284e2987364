"""The model's hyper-parameters: :class:`HPNetConfig`, loadable from and savable to YAML."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml

from prediction.batch import FUTURE_STEPS, HISTORY_STEPS, LANE_SUBTYPES, NUM_RELATIONS


@dataclass(frozen=True)
class HPNetConfig:
    """Hyper-parameters of :class:`prediction.HPNet` (defaults: the paper's INTERACTION model).

    Attributes:
        hidden_dim: D, the width of every embedding.
        num_heads: attention heads; must divide ``hidden_dim``.
        num_tfa_layers: Triple Factorized Attention layers per stage.
        num_lane_layers: lane → lane attention layers (hops over the lane relations).
        lane_boundaries: also encode each lane's left and right bound polylines (``lane.
            left_bound`` / ``lane.right_bound``) in the segment → lane attention, beside the
            centerline. False (the default, and every checkpoint made before the switch):
            centerline only.
        lane_hops: predecessor / successor relations reach this many hops in the lane → lane
            attention (a hop-count embedding is added to each edge); 1 (the default, and every
            checkpoint made before the switch): the one-hop relations only.
        ff_multiplier: hidden width of each attention block's feed-forward part, in units of D.
        spatial_radius: R1, metres: lanes whose midpoint is within R1 of an agent feed its
            spatial attention.
        agent_radius: R2, metres: agents within R2 of each other (same step) attend each other.
        temporal_span: I1, steps: temporal attention at step t sees the agent at steps
            ``t - I1 .. t``.
        hp_span: I2, steps: historical prediction attention at step t sees the same agent and
            mode at steps ``t - I2 .. t``.
        num_modes: K, joint futures predicted per step.
        future_steps: F, future frames per trajectory (``dt`` = 0.1 s).
        history_steps: T, prediction time steps of a training sample.
        dropout: dropout rate inside the attention blocks.
        output_mode: ``"joint"`` (one scene-level logit per mode and step) or ``"marginal"``
            (one logit per agent, mode and step).
        use_agent_attention: ablation switch for Agent attention.
        use_hp_attention: ablation switch for Historical Prediction attention.
        use_mode_attention: ablation switch for Mode attention.
        refine_frame: where the refinement stage (stage 2) relates its queries to the scene.
            ``"current"``: stage 1's edges, built at the agents' poses at ``t``, and the
            refinement decoded in the agent's frame at ``t`` (the model before issue 11, and the
            default, so checkpoints saved without this field load and behave as before).
            ``"midpoint"``: every stage-2 edge is rebuilt per mode around the proposal's
            midpoint pose (point ``F/2 - 1``, t + 1.5 s for F = 30, heading along the
            proposal there): lanes within R1 of it, own history, the same agent and mode's
            midpoints at ``t - I2 .. t``, the other agents' midpoints of the same mode within
            R2, the agent's other modes' midpoints (edge-aware Mode attention); the
            refinement is decoded in that frame. Adds the ``refine_*_edges`` MLPs.
        num_agent_types: size of the agent type vocabulary (:class:`envs.AgentType`).
        num_lane_types: size of the lane type vocabulary (:data:`prediction.batch.LANE_SUBTYPES`).
        num_lane_relations: lane relation codes (:mod:`prediction.batch`), 0 = none.
        trajectory_prior: ``"none"`` (the paper: the proposal decoder outputs the future
            positions) or ``"constant_velocity"`` (it outputs a residual over each agent's
            constant-velocity path from its current velocity, so a fresh model starts at the
            constant-velocity forecast instead of at zero; our addition for short CPU budgets),
            or ``"constant_velocity_modes"`` (mode ``k``'s residual is over the
            constant-velocity baseline's mode ``k``: same speed, slower, faster, turning left,
            turning right, stopping; needs ``num_modes`` <= 6).
        detach_scores: the score head reads the refinement embeddings detached, so the
            cross-entropy trains the score head only and never the shared modules.
    """

    hidden_dim: int = 128
    num_heads: int = 8
    num_tfa_layers: int = 3
    num_lane_layers: int = 1
    lane_boundaries: bool = False
    lane_hops: int = 1
    ff_multiplier: int = 4
    spatial_radius: float = 80.0
    agent_radius: float = 80.0
    temporal_span: int = 10
    hp_span: int = 10
    num_modes: int = 6
    future_steps: int = FUTURE_STEPS
    history_steps: int = HISTORY_STEPS
    dropout: float = 0.1
    output_mode: Literal["joint", "marginal"] = "joint"
    use_agent_attention: bool = True
    use_hp_attention: bool = True
    use_mode_attention: bool = True
    refine_frame: Literal["current", "midpoint"] = "current"
    num_agent_types: int = 2
    num_lane_types: int = len(LANE_SUBTYPES)
    num_lane_relations: int = NUM_RELATIONS
    trajectory_prior: Literal["none", "constant_velocity", "constant_velocity_modes"] = "none"
    detach_scores: bool = False

    def __post_init__(self) -> None:
        positive = (
            "hidden_dim",
            "num_heads",
            "num_tfa_layers",
            "ff_multiplier",
            "num_modes",
            "future_steps",
            "history_steps",
            "num_agent_types",
            "num_lane_types",
            "lane_hops",
        )
        for name in positive:
            if int(getattr(self, name)) < 1:
                raise ValueError(f"HPNetConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("num_lane_layers", "temporal_span", "hp_span"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"HPNetConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.hidden_dim % self.num_heads:
            raise ValueError(
                f"HPNetConfig.num_heads ({self.num_heads}) must divide hidden_dim "
                f"({self.hidden_dim})"
            )
        if self.output_mode not in ("joint", "marginal"):
            raise ValueError(
                f"HPNetConfig.output_mode must be 'joint' or 'marginal', got {self.output_mode!r}"
            )
        if self.refine_frame not in ("current", "midpoint"):
            raise ValueError(
                "HPNetConfig.refine_frame must be 'current' or 'midpoint', got "
                f"{self.refine_frame!r}"
            )
        priors = ("none", "constant_velocity", "constant_velocity_modes")
        if self.trajectory_prior not in priors:
            raise ValueError(
                f"HPNetConfig.trajectory_prior must be one of {priors}, got "
                f"{self.trajectory_prior!r}"
            )
        if self.trajectory_prior == "constant_velocity_modes" and self.num_modes > 6:
            raise ValueError(
                "HPNetConfig.trajectory_prior='constant_velocity_modes' has 6 modes to offer, "
                f"num_modes is {self.num_modes}"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"HPNetConfig.dropout must be in [0, 1), got {self.dropout}")
        if self.spatial_radius <= 0 or self.agent_radius <= 0:
            raise ValueError(
                "HPNetConfig.spatial_radius and agent_radius must be > 0, got "
                f"{self.spatial_radius}, {self.agent_radius}"
            )

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The valid keys of :meth:`from_dict`."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> HPNetConfig:
        """A config from a mapping of field names to values (missing fields keep defaults).

        Raises:
            ValueError: a key that is not a field; the message lists the valid keys.
        """
        valid = cls.field_names()
        unknown = sorted(set(values) - set(valid))
        if unknown:
            raise ValueError(
                f"HPNetConfig: unknown key(s) {unknown}; valid keys are {', '.join(valid)}"
            )
        return cls(**values)

    @classmethod
    def from_yaml(cls, path: str | Path) -> HPNetConfig:
        """A config from a YAML file holding a mapping of field names to values.

        Raises:
            ValueError: the file does not hold a mapping, or has an unknown key.
        """
        with open(path, encoding="utf-8") as handle:
            values = yaml.safe_load(handle) or {}
        if not isinstance(values, dict):
            raise ValueError(f"{path}: expected a mapping of HPNetConfig fields, got {values!r}")
        try:
            return cls.from_dict(values)
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None

    def to_dict(self) -> dict[str, Any]:
        """All fields as plain Python values (YAML-safe)."""
        return dataclasses.asdict(self)

    def to_yaml(self, path: str | Path) -> None:
        """Write :meth:`to_dict` to a YAML file."""
        with open(path, "w", encoding="utf-8") as handle:
            yaml.safe_dump(self.to_dict(), handle, sort_keys=False)
