"""The settings of a MAPPO run (:class:`Args`) and what they build: the environment and the
networks.

Each field is a ``--flag`` and a ``key=value`` override of ``training/marl.py``
(:mod:`training.cli`); its entry under ``Attributes`` is its ``--help`` text.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from torch import nn
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.modules import ProbabilisticActor

from envs.lane_keeping import LOOK_AHEAD
from envs.sim.reward import RewardWeights
from hpnet_marl.policy import NetworkConfig
from hpnet_marl.policy import build_networks as _build_networks
from hpnet_marl.policy_file import network_config as settings_network_config
from hpnet_marl.tasks import (
    REWARD_TERMS,
    check_forecasts,
    env_from_settings,
    task_config,
    task_reward,
    task_steps,
)

GROUP = "agents"
"""The torchrl group of the controlled agents."""


@dataclass(frozen=True)
class Args:
    """Every setting of a run.

    Attributes:
        forecasts: what the observation adds: off | cv | hpnet | oracle.
        checkpoint: HPNet checkpoint file or shipped name (with --forecasts hpnet); none: the
            environment's default.
        streaming: HPNet fed one frame per step (false: recompute its window every step).
        env: the environment: intersection_v0 | roundabout_v0 | merge_v0.
        task: default | crossing | priority_crossing | roundabout_entry (hpnet_marl.tasks.TASKS):
            its episode length and reward apply unless --max-cycles / --reward-* are given.
        policy: the networks: mlp (flat MLP) | set (neighbours as tokens, hpnet_marl.policy).
        heads: attention heads of the set policy.
        set_pooling: how the set policy pools its tokens: attention | mean (deep sets).
        num_agents: controlled agents.
        max_cycles: steps per episode; none: the task's (default task: 200).
        num_neighbors: nearest vehicles in each agent's forecast input.
        forecast_stride: keep future frames stride-1, 2*stride-1, ... (5: 0.5 s apart).
        forecast_scale: metres per unit of the forecast features.
        forecast_modes: keep the N most probable modes (0: all).
        seed: seed of the environment, the networks and the sampling.
        total_frames: environment steps of the run.
        frames_per_batch: environment steps per collected batch (a CSV row each), over all
            --num-envs environments.
        epochs: passes over each batch.
        minibatch_size: environment steps per optimiser step (divides --frames-per-batch).
        lr: Adam learning rate.
        gamma: discount per step.
        lmbda: GAE lambda.
        clip_epsilon: PPO ratio clip.
        entropy_coef: weight of the entropy bonus.
        critic_loss: the value loss: l1 | l2 | smooth_l1.
        max_grad_norm: gradient clipping at this global L2 norm.
        hidden: hidden width of the networks.
        init_scale: the policy's std (pre-tanh) at initialisation.
        reward_progress: reward per metre of progress; none: the task's (default task: 0.3).
        reward_goal: reward at the goal; none: the task's (default task: 10).
        reward_collision: penalty of a collision; none: the task's (default task: 10).
        reward_offroad: penalty of leaving the road; none: the task's (default task: 5).
        reward_comfort: weight of the comfort penalty; none: the task's (default task: 0.05).
        num_envs: environments stepped side by side in one process (torchrl SerialEnv), the
            forecaster run on all of them in one call a step; divides --frames-per-batch.
        output: the folder of the CSV and the policy file.
        init_from: a saved policy (.pt) to start from (training.marl_policy_file.warm_start).
        base_driver: the policy corrects the scripted lane keeper (envs.lane_keeping) instead of
            acting alone: it starts as that driver (hpnet_marl.driver_base).
        driver_forecasts: that driver brakes for the forecasts' most probable paths instead of
            neighbours extrapolated at constant velocity (needs base_driver and forecasts).
        driver_neighbours: without driver_forecasts, that driver brakes for the nearest this
            many observed vehicles only (0: all 8 the observation lists; 4 matches the default
            --num-neighbors, the vehicles the forecasts cover).
        driver_plan: the agent's own future that driver's braking checks: straight (straight
            ahead at its current speed, 2 s) | route (along its route at the speed it would
            reach by not braking, 3 s; envs.lane_keeping).
        driver_look_ahead: metres ahead along the lane of the point that driver steers to
            (6; 8 before the eleventh session, which cut the junction's right turns).
        driver_horizon: seconds that driver's braking looks ahead, a multiple of 0.1 up to 3
            (the forecasts' frames); default: the plan's (straight 2, route 3).
    """

    forecasts: str = "cv"
    checkpoint: str | None = None
    streaming: bool = True
    env: str = "intersection_v0"
    task: str = "default"
    policy: str = "mlp"
    heads: int = 4
    set_pooling: str = "attention"
    num_agents: int = 4
    max_cycles: int | None = None
    num_neighbors: int = 4
    forecast_stride: int = 5
    forecast_scale: float = 10.0
    forecast_modes: int = 0
    seed: int = 0
    total_frames: int = 24000
    frames_per_batch: int = 600
    epochs: int = 4
    minibatch_size: int = 150
    lr: float = 3e-4
    gamma: float = 0.99
    lmbda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coef: float = 1e-3
    critic_loss: str = "smooth_l1"
    max_grad_norm: float = 1.0
    hidden: int = 128
    init_scale: float = 0.3
    reward_progress: float | None = None
    reward_goal: float | None = None
    reward_collision: float | None = None
    reward_offroad: float | None = None
    reward_comfort: float | None = None
    num_envs: int = 1
    output: str = "runs/marl"
    init_from: str | None = None
    base_driver: bool = False
    driver_forecasts: bool = False
    driver_neighbours: int = 0
    driver_plan: str = "straight"
    driver_look_ahead: float = LOOK_AHEAD
    driver_horizon: float | None = None

    @property
    def reward(self) -> RewardWeights:
        """The environment's reward weights: the task's, each flag given replacing its one."""
        return task_reward(self.task, **{k: getattr(self, f"reward_{k}") for k in REWARD_TERMS})

    @property
    def episode_steps(self) -> int:
        """``max_cycles``, or the task's (200 for the default task)."""
        return task_steps(self.task, self.max_cycles)

    def __post_init__(self) -> None:
        check_forecasts(self.forecasts)
        task_config(self.task, self.env)  # checks the task and the environment
        network_config(self)  # checks the policy's settings
        if self.forecast_modes < 0:
            raise ValueError(f"--forecast-modes must be >= 0 (0: all), got {self.forecast_modes}")
        if self.frames_per_batch % self.minibatch_size:
            raise ValueError("--frames-per-batch must be a multiple of --minibatch-size")
        if self.num_envs < 1:
            raise ValueError(f"--num-envs must be >= 1, got {self.num_envs}")
        if self.frames_per_batch % self.num_envs:
            raise ValueError(
                f"--frames-per-batch ({self.frames_per_batch}) must be a multiple of --num-envs "
                f"({self.num_envs}): every environment steps the same number of frames a batch"
            )


def build_env(args: Args) -> TransformedEnv:
    """``args.env`` with the task's config, the chosen forecasts and a per-agent episode reward
    sum ``(GROUP, "episode_reward")``; with ``--num-envs N`` > 1 ``N`` of them side by side
    (:func:`hpnet_marl.torchrl_env.make_batched_env`, batch size ``[N]``)."""
    env = env_from_settings(dataclasses.asdict(args), num_envs=args.num_envs)
    env.append_transform(
        RewardSum(in_keys=[(GROUP, "reward")], out_keys=[(GROUP, "episode_reward")])
    )
    return env


def network_config(args: Args) -> NetworkConfig:
    """The :class:`hpnet_marl.policy.NetworkConfig` of a run."""
    return settings_network_config(dataclasses.asdict(args))


def build_networks(env: TransformedEnv, args: Args) -> tuple[ProbabilisticActor, nn.Module]:
    """The shared policy (TanhNormal over the action box) and the centralised critic of
    ``args.policy`` (:func:`hpnet_marl.policy.build_networks`)."""
    return _build_networks(env, network_config(args))
