"""A policy and critic that read the neighbours as a set (torch modules for torchrl).

Every agent's input is split into its **ego part** (its own state and its route's lane points,
:mod:`envs.sim.observation`) and one **token per neighbour slot** ``j`` of the observation
(``Mo`` slots, 8 by default): the neighbour's state in the agent's frame (``x, y, vx, vy,
heading cos, sin, length, width``, each divided by its scale) and, when forecasts are on and
``j < M``, that neighbour's forecast: the ``K`` modes' trajectories (every ``stride``-th future
frame, divided by ``scale`` metres), the ``K`` mode probabilities and the forecast mask. A token
is present when the observation's ``valid`` flag says so, with forecasts or without: every
setting sees the same set of neighbours, only what a token holds differs.

Both lists are nearest first by the Euclidean distance of the current positions (the
observation's ``Mo`` nearest within its radius; the forecast's ``M`` nearest on the map), so slot
``j < M`` of both is the same vehicle whenever it is within the radius
(``tests/hpnet_marl/test_marl_set_policy.py`` checks it on seeded episodes); the forecast of a
vehicle beyond the radius is not used (its token is absent).

The ego is embedded by an MLP, every token by another (shared over tokens), and the ego attends
over the present tokens and one learned "nobody" token (multi-head attention, the query from the
ego): the result is invariant to the order of the tokens and blind to absent ones (their
attention weight is exactly 0). The same modules serve every forecast setting (``off``: tokens
without the forecast part), so runs differ in the forecasts only.

The critic encodes every agent the same way (its own weights), then each agent attends over
all agents' encodings (centralised, MAPPO): its value is its own, from its own encoding and what
it attends to among the others.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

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
    """

    def __init__(self, layout: ObservationLayout, obs_scale: Tensor, stride: int = 5,
                 scale: float = 10.0, modes: int = 0) -> None:  # fmt: skip
        super().__init__()
        self.ego_size = len(EGO_FIELDS) + 2 * layout.num_lane_points
        self.num_slots = layout.num_neighbours
        self.stride, self.scale, self.modes = stride, scale, modes
        self.register_buffer("obs_scale", obs_scale)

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
                    raise ValueError(f"NeighbourTokens: modes={self.modes} but the forecast has "
                                     f"{probs.shape[-1]} modes")  # fmt: skip
                trajectory, probs = trajectory[..., : self.modes, :, :, :], probs[..., : self.modes]
            k, m = trajectory.shape[-4], trajectory.shape[-3]
            if m > self.num_slots:
                raise ValueError(f"NeighbourTokens: {m} forecast neighbours but only "
                                 f"{self.num_slots} observation slots")  # fmt: skip
            kept = trajectory[..., self.stride - 1 :: self.stride, :] / self.scale  # [*,K,M,F',2]
            per_slot = kept.movedim(-3, -4).reshape(*lead, m, -1)  # [*, M, K F' 2]
            mask = (mask & present[..., :m]).to(x.dtype)[..., None]  # [*, M, 1]
            extra = torch.cat([per_slot * mask, probs[..., None, :].expand(*lead, m, k) * mask,
                               mask], dim=-1)  # fmt: skip
            extra = nn.functional.pad(extra, (0, 0, 0, self.num_slots - m))  # [*, Mo, X]
            tokens = torch.cat([tokens, extra], dim=-1)
        return ego, tokens, present


def _mlp(inputs: int, hidden: int, outputs: int, last_activation: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Linear(inputs, hidden), nn.Tanh(), nn.Linear(hidden, outputs)]
    if last_activation:
        layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class SetEncoder(nn.Module):
    """``[*, 2H]``: the ego's embedding and what it attends to among its present tokens and a
    learned "nobody" token.

    Args:
        ego_size: ``E``.  token_size: ``D``.  hidden: ``H``.  heads: attention heads.
    """

    def __init__(self, ego_size: int, token_size: int, hidden: int = 128, heads: int = 4) -> None:
        super().__init__()
        self.ego = _mlp(ego_size, hidden, hidden)
        self.token = _mlp(token_size, hidden, hidden)
        self.nobody = nn.Parameter(torch.zeros(1, 1, hidden))
        self.attention = nn.MultiheadAttention(hidden, heads, batch_first=True)
        self.hidden = hidden

    def forward(self, ego: Tensor, tokens: Tensor, present: Tensor) -> Tensor:
        lead = ego.shape[:-1]
        e = self.ego(ego).reshape(-1, 1, self.hidden)  # [B, 1, H]
        t = self.token(tokens).reshape(e.shape[0], -1, self.hidden)  # [B, Mo, H]
        t = torch.cat([self.nobody.expand(e.shape[0], 1, -1), t], dim=1)
        absent = torch.cat([present.new_zeros(e.shape[0], 1),
                            ~present.reshape(e.shape[0], -1)], dim=1)  # fmt: skip
        pooled, _ = self.attention(e, t, t, key_padding_mask=absent, need_weights=False)
        return torch.cat([e, pooled], dim=-1).reshape(*lead, 2 * self.hidden)


class SetPolicyNet(nn.Module):
    """``[*, A, 2 * action_dim]`` policy parameters from the tokens of :class:`NeighbourTokens`
    (a :class:`SetEncoder`, then an MLP; the output layer starts near zero, as the MLP policy's).
    """

    def __init__(self, ego_size: int, token_size: int, action_dim: int, hidden: int = 128,
                 heads: int = 4) -> None:  # fmt: skip
        super().__init__()
        self.encoder = SetEncoder(ego_size, token_size, hidden, heads)
        self.head = _mlp(2 * hidden, hidden, 2 * action_dim, last_activation=False)
        with torch.no_grad():
            self.head[-1].weight.mul_(0.01)
            self.head[-1].bias.zero_()

    def forward(self, ego: Tensor, tokens: Tensor, present: Tensor) -> Tensor:
        return self.head(self.encoder(ego, tokens, present))


class SetCriticNet(nn.Module):
    """``[*, A, 1]`` values: every agent encoded by a :class:`SetEncoder`, then attending over
    all ``A`` agents' encodings (its own included); an MLP of its own encoding and that."""

    def __init__(self, ego_size: int, token_size: int, hidden: int = 128, heads: int = 4) -> None:
        super().__init__()
        self.encoder = SetEncoder(ego_size, token_size, hidden, heads)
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
