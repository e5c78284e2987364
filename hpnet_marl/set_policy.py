"""A policy and critic that read the neighbours as a set (torch modules for torchrl).

Every agent's input is split into its **ego part** (its own state and its route's lane points,
:mod:`envs.sim.observation`) and one **token per neighbour slot** ``j`` of the observation
(``Mo`` slots, 8 by default): the neighbour's state in the agent's frame (``x, y, vx, vy,
heading cos, sin, length, width``, each divided by its scale) and, when forecasts are on, that
neighbour's forecast: the ``K`` modes' trajectories (every ``stride``-th future frame, divided by
``scale`` metres), the ``K`` mode probabilities and a 1 saying a forecast is attached. A token is
present when the observation's ``valid`` flag says so, with forecasts or without: every setting
sees the same set of neighbours, only what a token holds differs.

The forecast's ``M`` neighbours are matched to the observation's slots by position
(:meth:`NeighbourTokens.match`): slot ``j`` takes the forecast whose first point (most probable
mode, 0.1 s ahead) is nearest to where slot ``j``'s vehicle will be at its observed velocity,
within 2.5 m; a slot without one (a vehicle not among the forecast's ``M`` nearest, or one that
left the map in this step) has zeros there, and a forecast no slot matches (a vehicle beyond the
observation's radius, or one that just spawned) is not used.

The ego is embedded by an MLP, every token by another (shared over tokens), and the ego attends
over the present tokens and one learned "nobody" token (multi-head attention, the query from the
ego), or, with ``pooling="mean"``, takes the mean of the present tokens' embeddings (deep sets):
either is invariant to the order of the tokens and blind to absent ones (their attention weight,
or their weight in the mean, is exactly 0). The same modules serve every forecast setting
(``off``: tokens without the forecast part), so runs differ in the forecasts only.

The critic encodes every agent the same way (its own weights), then each agent attends over
all agents' encodings (centralised, MAPPO): its value is its own, from its own encoding and what
it attends to among the others.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from envs.scene import DT
from envs.sim.observation import EGO_FIELDS, NEIGHBOUR_FIELDS, ObservationLayout

STATE_FIELDS = NEIGHBOUR_FIELDS[1:]
"""The neighbour fields a token holds (``valid`` becomes the token mask)."""


class NeighbourTokens(nn.Module):
    """``(ego [*, E], tokens [*, Mo, D], present [*, Mo])`` from an agent's observation
    ``[*, O]`` (and, with forecasts, ``forecast [*, K, M, F, 2]``, ``forecast_mask [*, M]``,
    ``forecast_probs [*, K]``); see the module docstring.

    Args:
        layout: the environment's observation layout.
        obs_scale: ``[O]`` divisors of the observation's fields.
        stride: keep future frames ``stride - 1, 2 stride - 1, ...``.
        scale: metres per unit of the forecast trajectories.
        modes: keep the first (most probable) ``modes`` modes; 0 keeps all.
        tolerance: metres within which a forecast is matched to an observation slot
            (:meth:`match`).
    """

    def __init__(
        self,
        layout: ObservationLayout,
        obs_scale: Tensor,
        stride: int = 5,
        scale: float = 10.0,
        modes: int = 0,
        tolerance: float = 2.5,
    ) -> None:
        super().__init__()
        self.ego_size = len(EGO_FIELDS) + 2 * layout.num_lane_points
        self.num_slots = layout.num_neighbours
        self.stride, self.scale, self.modes = stride, scale, modes
        self.tolerance = tolerance
        self.register_buffer("obs_scale", obs_scale)

    def match(self, observation: Tensor, first: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
        """Which forecast neighbour each observation slot is: ``(index [*, Mo], found [*, Mo])``.

        Slot ``j``'s position a step ahead at its observed velocity (``x + dt v``) against the
        first forecast point of the most probable mode of every forecast neighbour (``first``
        ``[*, M, 2]``, agent frame, masked by ``mask`` ``[*, M]``): the nearest one within
        :attr:`tolerance` metres. Matching by position, not by slot number, because the
        observation is made before the step's removals and spawns and the forecast after them,
        so the two nearest-first lists differ at the steps where vehicles come or go.
        """
        raw = observation[..., self.ego_size :].reshape(
            *observation.shape[:-1], self.num_slots, len(NEIGHBOUR_FIELDS)
        )
        ahead = raw[..., 1:3] + DT * raw[..., 3:5]  # [*, Mo, 2] metres
        gap = torch.linalg.vector_norm(ahead[..., :, None, :] - first[..., None, :, :], dim=-1)
        gap = gap.masked_fill(~mask[..., None, :], torch.inf)  # [*, Mo, M]
        best, index = gap.min(dim=-1)
        return index, best < self.tolerance

    def forward(self, observation: Tensor, *forecast: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        x = observation / self.obs_scale
        lead = x.shape[:-1]
        ego = x[..., : self.ego_size]
        slots = x[..., self.ego_size :].reshape(*lead, self.num_slots, len(NEIGHBOUR_FIELDS))
        present = slots[..., 0] > 0.5
        tokens = slots[..., 1:]
        if forecast:
            trajectory, mask, probs = forecast
            if self.modes:
                if self.modes > probs.shape[-1]:
                    raise ValueError(
                        f"NeighbourTokens: modes={self.modes} but the forecast has "
                        f"{probs.shape[-1]} modes"
                    )
                trajectory, probs = trajectory[..., : self.modes, :, :, :], probs[..., : self.modes]
            k, m = trajectory.shape[-4], trajectory.shape[-3]
            kept = trajectory[..., self.stride - 1 :: self.stride, :] / self.scale  # [*,K,M,F',2]
            per_neighbour = kept.movedim(-3, -4).reshape(*lead, m, -1)  # [*, M, K F' 2]
            extra = torch.cat(
                [
                    per_neighbour,
                    probs[..., None, :].expand(*lead, m, k),
                    torch.ones_like(per_neighbour[..., :1]),
                ],
                dim=-1,
            )  # [*, M, X]
            which, found = self.match(observation, trajectory[..., 0, :, 0, :], mask)
            found = (found & present).to(x.dtype)[..., None]  # [*, Mo, 1]
            index = which[..., None].expand(*which.shape, extra.shape[-1])
            tokens = torch.cat([tokens, torch.gather(extra, -2, index) * found], dim=-1)
        return ego, tokens, present


def _mlp(inputs: int, hidden: int, outputs: int, last_activation: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Linear(inputs, hidden), nn.Tanh(), nn.Linear(hidden, outputs)]
    if last_activation:
        layers.append(nn.Tanh())
    return nn.Sequential(*layers)


POOLINGS = ("attention", "mean")


class SetEncoder(nn.Module):
    """``[*, 2H]``: the ego's embedding and the pooled tokens: with ``pooling="attention"``
    what the ego attends to among its present tokens and a learned "nobody" token; with
    ``"mean"`` (deep sets) the mean of the present tokens' embeddings (zeros when none).

    Args:
        ego_size: ``E``.  token_size: ``D``.  hidden: ``H``.  heads: attention heads.
        pooling: ``"attention"`` or ``"mean"``.
    """

    def __init__(
        self,
        ego_size: int,
        token_size: int,
        hidden: int = 128,
        heads: int = 4,
        pooling: str = "attention",
    ) -> None:
        super().__init__()
        if pooling not in POOLINGS:
            raise ValueError(f"pooling must be one of {', '.join(POOLINGS)}, got {pooling!r}")
        self.ego = _mlp(ego_size, hidden, hidden)
        self.token = _mlp(token_size, hidden, hidden)
        self.pooling = pooling
        if pooling == "attention":
            self.nobody = nn.Parameter(torch.zeros(1, 1, hidden))
            self.attention = nn.MultiheadAttention(hidden, heads, batch_first=True)
        self.hidden = hidden

    def forward(self, ego: Tensor, tokens: Tensor, present: Tensor) -> Tensor:
        lead = ego.shape[:-1]
        e = self.ego(ego).reshape(-1, 1, self.hidden)  # [B, 1, H]
        t = self.token(tokens).reshape(e.shape[0], -1, self.hidden)  # [B, Mo, H]
        if self.pooling == "mean":
            here = present.reshape(e.shape[0], -1, 1).to(t.dtype)
            pooled = (t * here).sum(1, keepdim=True) / here.sum(1, keepdim=True).clamp(min=1.0)
            return torch.cat([e, pooled], dim=-1).reshape(*lead, 2 * self.hidden)
        t = torch.cat([self.nobody.expand(e.shape[0], 1, -1), t], dim=1)
        absent = torch.cat(
            [present.new_zeros(e.shape[0], 1), ~present.reshape(e.shape[0], -1)], dim=1
        )
        pooled, _ = self.attention(e, t, t, key_padding_mask=absent, need_weights=False)
        return torch.cat([e, pooled], dim=-1).reshape(*lead, 2 * self.hidden)


class SetPolicyNet(nn.Module):
    """``[*, A, 2 * action_dim]`` policy parameters from the tokens of :class:`NeighbourTokens`
    (a :class:`SetEncoder`, then an MLP; the output layer starts near zero, as the MLP policy's).
    """

    def __init__(
        self,
        ego_size: int,
        token_size: int,
        action_dim: int,
        hidden: int = 128,
        heads: int = 4,
        pooling: str = "attention",
    ) -> None:
        super().__init__()
        self.encoder = SetEncoder(ego_size, token_size, hidden, heads, pooling)
        self.head = _mlp(2 * hidden, hidden, 2 * action_dim, last_activation=False)
        with torch.no_grad():
            self.head[-1].weight.mul_(0.01)
            self.head[-1].bias.zero_()

    def forward(self, ego: Tensor, tokens: Tensor, present: Tensor) -> Tensor:
        return self.head(self.encoder(ego, tokens, present))


class SetCriticNet(nn.Module):
    """``[*, A, 1]`` values: every agent encoded by a :class:`SetEncoder`, then attending over
    all ``A`` agents' encodings (its own included); an MLP of its own encoding and that."""

    def __init__(
        self,
        ego_size: int,
        token_size: int,
        hidden: int = 128,
        heads: int = 4,
        pooling: str = "attention",
    ) -> None:
        super().__init__()
        self.encoder = SetEncoder(ego_size, token_size, hidden, heads, pooling)
        self.project = nn.Linear(2 * hidden, hidden)
        self.agents = nn.MultiheadAttention(hidden, heads, batch_first=True)
        self.head = _mlp(2 * hidden, hidden, 1, last_activation=False)
        self.hidden = hidden

    def forward(self, ego: Tensor, tokens: Tensor, present: Tensor) -> Tensor:
        h = torch.tanh(self.project(self.encoder(ego, tokens, present)))  # [*, A, H]
        lead, a = h.shape[:-2], h.shape[-2]
        flat = h.reshape(-1, a, self.hidden)
        pooled, _ = self.agents(flat, flat, flat, need_weights=False)
        return self.head(torch.cat([flat, pooled], dim=-1)).reshape(*lead, a, 1)
