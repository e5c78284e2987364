"""Policies and critics for the :func:`hpnet_marl.make_env` environments, as torchrl modules:
``TensorDictModule`` s feeding a ``ProbabilisticActor`` (a ``TanhNormal`` over the action box)
and a value module writing ``(group, "state_value")``.

Two architectures, the same for every forecast setting (``off``, ``cv``, ``hpnet``, ``oracle``):

- ``"mlp"``: the flat input of :class:`PolicyInput` (the scaled observation and the forecast
  features concatenated) into torchrl's ``MultiAgentMLP`` (shared parameters); the critic's
  input is each agent's own input followed by all agents' (:class:`AgentSpecificState`).
- ``"set"``: :mod:`hpnet_marl.set_policy`: one token per neighbour (its state and forecast),
  the ego attending over the tokens; the critic attends over all agents' encodings too.

:func:`build_networks` makes either from a :class:`NetworkConfig` and the environment (its
observation layout, action spec and, with forecasts, its forecast keys). With
``NetworkConfig.base_driver`` the actor's location is the scripted lane keeper's plus the
network's output (:mod:`hpnet_marl.driver_base`), so either architecture starts as that driver.
:func:`build_run_networks` also gives the views a PPO loss runs (:class:`Networks`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import TensorSpec
from torchrl.envs import EnvBase
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal

from envs.lane_keeping import LOOK_AHEAD, check_horizon, check_look_ahead, check_plan
from envs.sim.observation import EGO_FIELDS, NEIGHBOUR_FIELDS, ObservationLayout
from hpnet_marl.driver_base import ScriptedDriverLocation
from hpnet_marl.set_policy import POOLINGS, NeighbourTokens, SetCriticNet, SetPolicyNet
from hpnet_marl.unwrap import pettingzoo_envs

GROUP = "agents"
POLICIES = ("mlp", "set")


@dataclass(frozen=True)
class NetworkConfig:
    """What shapes a policy and its critic.

    Attributes:
        policy: ``"mlp"`` or ``"set"`` (module docstring).
        forecasts: whether the environment writes forecast keys.
        forecast_stride: keep future frames ``stride - 1, 2 stride - 1, ...``.
        forecast_scale: metres per unit of the forecast features.
        forecast_modes: keep the ``N`` most probable modes (0: all).
        hidden: hidden width.
        init_scale: the policy's std (pre-tanh) at initialisation.
        heads: attention heads of the set networks.
        pooling: how the set networks pool the tokens: ``"attention"`` or ``"mean"``.
        base_driver: the action location is the scripted lane keeper's plus the network's
            (:mod:`hpnet_marl.driver_base`): the policy starts as that driver.
        driver_forecasts: that driver brakes for the forecasts' most probable paths instead of
            neighbours extrapolated at constant velocity (needs ``base_driver`` and
            ``forecasts``).
        driver_neighbours: without ``driver_forecasts``, that driver brakes for the nearest
            this many observed vehicles only (0: all the observation lists).
        driver_plan: the agent's own future that driver's braking checks, a key of
            :data:`envs.lane_keeping.PLAN_HORIZONS` (:mod:`hpnet_marl.driver_base`).
        driver_look_ahead: metres ahead along the lane of the point that driver steers to
            (:data:`envs.lane_keeping.LOOK_AHEAD`; policy files from before the field read as 8).
        driver_horizon: seconds that driver's braking looks ahead; None: the plan's
            (:data:`envs.lane_keeping.PLAN_HORIZONS`; policy files from before the field).
    """

    policy: str = "mlp"
    forecasts: bool = False
    forecast_stride: int = 5
    forecast_scale: float = 10.0
    forecast_modes: int = 0
    hidden: int = 128
    init_scale: float = 0.3
    heads: int = 4
    pooling: str = "attention"
    base_driver: bool = False
    driver_forecasts: bool = False
    driver_neighbours: int = 0
    driver_plan: str = "straight"
    driver_look_ahead: float = LOOK_AHEAD
    driver_horizon: float | None = None

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f"--policy must be one of {', '.join(POLICIES)}, got {self.policy!r}")
        if self.pooling not in POOLINGS:
            raise ValueError(
                f"--set-pooling must be one of {', '.join(POOLINGS)}, got {self.pooling!r}"
            )
        if self.hidden % self.heads:
            raise ValueError(f"hidden width {self.hidden} is not a multiple of {self.heads} heads")
        if self.driver_forecasts and not (self.base_driver and self.forecasts):
            raise ValueError(
                "--driver-forecasts true needs --base-driver true and forecasts (not --forecasts "
                "off): it makes the base driver brake for the forecast paths"
            )
        if self.driver_neighbours < 0 or (self.driver_neighbours and not self.base_driver):
            raise ValueError(
                f"--driver-neighbours must be >= 0 and needs --base-driver true, got "
                f"{self.driver_neighbours}"
            )
        check_plan(self.driver_plan, "--driver-plan")
        # the environments' observation layout is the default one (its lane points' reach)
        check_look_ahead(self.driver_look_ahead, ObservationLayout(), "--driver-look-ahead")
        check_horizon(self.driver_horizon, "--driver-horizon")
        if self.driver_horizon is not None and not self.base_driver:
            raise ValueError("--driver-horizon needs --base-driver true")
        if self.driver_plan != "straight" and not self.base_driver:
            raise ValueError(f"--driver-plan {self.driver_plan} needs --base-driver true")
        if self.driver_neighbours and self.driver_forecasts:
            raise ValueError(
                "--driver-neighbours is for the observed neighbours; with --driver-forecasts the "
                "driver brakes for the --num-neighbors forecast ones"
            )


def observation_scale(layout: ObservationLayout) -> torch.Tensor:
    """``[O]`` divisors that bring every field of the environment's observation
    (:mod:`envs.sim.observation`) to order one: speeds by 10 m/s, the distance left by 100 m,
    lane points by their reach (``K * spacing`` m), neighbour offsets by half the radius, sizes by
    5 m (length) and 2 m (width and lateral offset); cosines, sines, progress and flags as they
    are. Raw, the distance left (up to ~140 m) and the offsets (up to 60 m) saturate the tanh
    layers and the policy does not learn."""
    ego = {"speed": 10.0, "lateral": 2.0, "length": 5.0, "width": 2.0, "remaining": 100.0}
    neighbour = {
        "x": layout.radius / 2,
        "y": layout.radius / 2,
        "vx": 10.0,
        "vy": 10.0,
        "length": 5.0,
        "width": 2.0,
    }
    lanes = [layout.num_lane_points * layout.lane_spacing] * (2 * layout.num_lane_points)
    neighbours = [neighbour.get(f, 1.0) for f in NEIGHBOUR_FIELDS] * layout.num_neighbours
    scale = [ego.get(f, 1.0) for f in EGO_FIELDS] + lanes + neighbours
    return torch.tensor(scale, dtype=torch.float32)


class PolicyInput(nn.Module):
    """Per-agent input vector ``[*, A, D]``: the observation ``[*, A, O]`` divided by
    ``obs_scale`` ``[O]`` and, when forecasts are on, the forecast ``[*, A, K, M, F, 2]``
    (the first ``modes`` modes, subsampled, scaled, flattened), its mask ``[*, A, M]`` and the
    first ``modes`` mode probabilities of ``[*, A, K]``. The modes come most probable first
    (:class:`hpnet_marl.ForecastObservation`), so the first ``modes`` are the most probable;
    ``modes=0`` keeps all ``K`` (``modes >= 0`` is checked by :class:`Args`). The probabilities
    kept are not renormalised (with one mode, renormalised, it would always be 1)."""

    def __init__(self, stride: int, scale: float, obs_scale: torch.Tensor, modes: int = 0) -> None:
        super().__init__()
        self.stride, self.scale, self.modes = stride, scale, modes
        self.register_buffer("obs_scale", obs_scale)

    def forward(self, observation: torch.Tensor, *forecast: torch.Tensor) -> torch.Tensor:
        observation = observation / self.obs_scale
        if not forecast:
            return observation
        trajectory, mask, probs = forecast
        if self.modes:
            if self.modes > probs.shape[-1]:
                raise ValueError(
                    f"PolicyInput: modes={self.modes} but the forecast has {probs.shape[-1]} modes"
                )
            trajectory, probs = trajectory[..., : self.modes, :, :, :], probs[..., : self.modes]
        kept = trajectory[..., self.stride - 1 :: self.stride, :] / self.scale
        lead = observation.shape[:-1]
        return torch.cat(
            [observation, kept.reshape(*lead, -1), mask.to(observation.dtype), probs], dim=-1
        )


class AgentSpecificState(nn.Module):
    """The centralised critic's input ``[*, A, (A + 1) * D]``: each agent's own input ``[*, A, D]``
    followed by every agent's, in agent order.

    torchrl's ``MultiAgentMLP(centralized=True, share_params=True)`` gives all agents one value
    (the same output for every agent), which is wrong here: each agent has its own reward and
    its own fate (one collides while another drives on). Putting the agent's own input first makes
    the shared network's value the agent's.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        everyone = x.flatten(-2).unsqueeze(-2).expand(*x.shape[:-1], -1)
        return torch.cat([x, everyone], dim=-1)


def shared_mlp(inputs: int, outputs: int, num_agents: int, hidden: int) -> MultiAgentMLP:
    """One two-hidden-layer tanh MLP applied to every agent's own input (parameters shared,
    not centralised): ``[..., A, inputs] -> [..., A, outputs]``."""
    return MultiAgentMLP(
        n_agent_inputs=inputs,
        n_agent_outputs=outputs,
        n_agents=num_agents,
        centralized=False,
        share_params=True,
        depth=2,
        num_cells=hidden,
        activation_class=nn.Tanh,
    )


def input_keys(forecasts: bool) -> list[tuple[str, str]]:
    """The environment keys a policy reads: the observation, and the forecast keys."""
    keys = [(GROUP, "observation")]
    if forecasts:
        keys += [(GROUP, "forecast"), (GROUP, "forecast_mask"), (GROUP, "forecast_probs")]
    return keys


def observation_layout(env: EnvBase) -> ObservationLayout:
    """The observation layout of a :func:`hpnet_marl.make_env` environment (of its first
    sub-environment for a batched one: they share their config)."""
    return pettingzoo_envs(env)[0].unwrapped.config.observation


@dataclass(frozen=True)
class Networks:
    """A run's networks, two views of the same modules and parameters.

    ``policy`` and ``critic`` read the environment's keys: they collect, evaluate and go into
    the policy file. ``loss_policy`` and ``loss_critic`` are the same networks less the
    parameter-free modules in front of them (``features``, and the scripted driver's location
    with ``base_driver``): they read those modules' outputs from the tensordict, where ``policy``
    wrote them while collecting, so the PPO loss does not compute them again in every minibatch
    (the outputs are functions of the step's observation and forecasts alone). A batch's
    ``"next"`` entries hold no such outputs: ``features`` writes them there before the value
    estimator reads them.
    """

    policy: ProbabilisticActor
    critic: TensorDictSequential
    loss_policy: ProbabilisticActor
    loss_critic: TensorDictModule
    features: TensorDictModule


def build_networks(
    env: EnvBase, config: NetworkConfig
) -> tuple[ProbabilisticActor, TensorDictSequential]:
    """The shared policy (``TanhNormal`` over the action box) and the centralised critic."""
    networks = build_run_networks(env, config)
    return networks.policy, networks.critic


def build_run_networks(env: EnvBase, config: NetworkConfig) -> Networks:
    """The policy and critic of :func:`build_networks` and their views for the loss
    (:class:`Networks`)."""
    action_spec = env.full_action_spec_unbatched[GROUP, "action"]
    layout = observation_layout(env)
    if config.policy == "set":
        features, heads = _set_networks(env, config, layout, action_spec.shape[-1])
    else:
        features, heads = _mlp_networks(env, config, layout, action_spec.shape[-1])
    policy_net, critic_net, feature_keys = heads
    head = TensorDictModule(
        _Chain(
            policy_net,
            NormalParamExtractor(scale_mapping=f"biased_softplus_{config.init_scale}"),
        ),
        in_keys=feature_keys,
        out_keys=[(GROUP, "correction" if config.base_driver else "loc"), (GROUP, "scale")],
    )
    driver: list[TensorDictModule] = []  # parameter-free: a collected batch holds its output
    add_driver: list[TensorDictModule] = []
    if config.base_driver:
        space = action_spec.space
        driver_keys = [(GROUP, "observation")]
        if config.driver_forecasts:
            driver_keys += [(GROUP, "forecast"), (GROUP, "forecast_mask")]
        driver_location = ScriptedDriverLocation(
            layout,
            space.low,
            space.high,
            forecasts=config.driver_forecasts,
            neighbours=config.driver_neighbours,
            plan=config.driver_plan,
            look_ahead=config.driver_look_ahead,
            horizon=config.driver_horizon,
        )
        driver = [
            TensorDictModule(driver_location, in_keys=driver_keys, out_keys=[(GROUP, "driver_loc")])
        ]
        add_driver = [
            TensorDictModule(
                torch.add,
                in_keys=[(GROUP, "driver_loc"), (GROUP, "correction")],
                out_keys=[(GROUP, "loc")],
            )
        ]
    critic_head = TensorDictModule(
        critic_net, in_keys=feature_keys, out_keys=[(GROUP, "state_value")]
    )
    return Networks(
        policy=_actor(TensorDictSequential(features, head, *driver, *add_driver), action_spec),
        critic=TensorDictSequential(features, critic_head),
        loss_policy=_actor(TensorDictSequential(head, *add_driver), action_spec),
        loss_critic=critic_head,
        features=features,
    )


def _actor(module: TensorDictSequential, action_spec: TensorSpec) -> ProbabilisticActor:
    """``module``'s location and scale as a ``TanhNormal`` over the action box."""
    return ProbabilisticActor(
        module=module,
        spec=action_spec,
        in_keys=[(GROUP, "loc"), (GROUP, "scale")],
        out_keys=[(GROUP, "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=True,
    )


_Heads = tuple[nn.Module, nn.Module, list]
"""The policy net, the critic net and the keys they read."""


class _Chain(nn.Sequential):
    """``nn.Sequential`` whose first module takes several inputs (the set networks')."""

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        out = self[0](*inputs)
        for module in list(self)[1:]:
            out = module(out)
        return out


def _mlp_networks(
    env: EnvBase, config: NetworkConfig, layout: ObservationLayout, action_dim: int
) -> tuple[TensorDictModule, _Heads]:
    """The flat input module and the MLP policy and critic nets over it."""
    features = TensorDictModule(
        PolicyInput(
            config.forecast_stride,
            config.forecast_scale,
            observation_scale(layout),
            config.forecast_modes,
        ),
        in_keys=input_keys(config.forecasts),
        out_keys=[(GROUP, "policy_input")],
    )
    sample = features(env.fake_tensordict())[(GROUP, "policy_input")]
    num_agents, input_dim = sample.shape[-2], sample.shape[-1]
    policy_mlp = shared_mlp(input_dim, 2 * action_dim, num_agents, config.hidden)
    # Output layer near zero: the first policy drives straight on at its start speed with std
    # init_scale. With the default init its mean steering was a random constant of order
    # 0.1 rad per agent, which drove most agents off the road within seconds.
    *_, last_weight, last_bias = policy_mlp.parameters()
    with torch.no_grad():
        last_weight.mul_(0.01)
        last_bias.zero_()
    critic_net = nn.Sequential(
        AgentSpecificState(),
        shared_mlp((num_agents + 1) * input_dim, 1, num_agents, config.hidden),
    )
    return features, (policy_mlp, critic_net, [(GROUP, "policy_input")])


SET_KEYS = [(GROUP, "ego"), (GROUP, "tokens"), (GROUP, "tokens_present")]
"""The keys :class:`~hpnet_marl.set_policy.NeighbourTokens` writes for the set networks."""


def _set_networks(
    env: EnvBase, config: NetworkConfig, layout: ObservationLayout, action_dim: int
) -> tuple[TensorDictModule, _Heads]:
    """The token module and the set policy and critic nets over it."""
    features = TensorDictModule(
        NeighbourTokens(
            layout,
            observation_scale(layout),
            config.forecast_stride,
            config.forecast_scale,
            config.forecast_modes,
        ),
        in_keys=input_keys(config.forecasts),
        out_keys=SET_KEYS,
    )
    sample = features(env.fake_tensordict())
    ego_size, token_size = sample[SET_KEYS[0]].shape[-1], sample[SET_KEYS[1]].shape[-1]
    policy_net = SetPolicyNet(
        ego_size, token_size, action_dim, config.hidden, config.heads, config.pooling
    )
    critic_net = SetCriticNet(ego_size, token_size, config.hidden, config.heads, config.pooling)
    return features, (policy_net, critic_net, SET_KEYS)
