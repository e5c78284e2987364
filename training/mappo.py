"""MAPPO: the collect / learn loop of one seeded run and the figures of each batch's CSV row.

Read top to bottom: the batch's outcome figures, the PPO health figures, the advantage
normalisation, then :class:`MappoRun` (environment, networks, loss; one batch collected and
learnt from at a time) and :func:`train` (a run to its end, the CSV and the policy file).

The CSV (``<output>/marl_<forecasts>_seed<seed>.csv``) has one row per collected batch, its
columns :data:`CSV_FIELDS`: ``episodes`` counts agent-episodes that ended in the batch; the rates
are fractions of them (the rest ran out of time); ``episode_return`` is their mean summed reward
(empty when none ended); ``speed`` is the mean speed (m/s) over the live agent-steps of the
batch; the losses are means over the batch's minibatch steps; ``approx_kl``, ``clip_fraction``
and ``explained_variance`` are the PPO health figures (:func:`policy_shift`,
:func:`explained_variance`).

A batch is ``[T]`` steps of one environment, or ``[N, T]`` with ``--num-envs N``
(``T = frames_per_batch / N`` steps of each of the ``N`` environments, side by side): every
figure below is over all of its entries, whatever the leading dimensions (written ``[*]``), and
GAE runs along the last, time, dimension: over each environment's steps on their own.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import ClipPPOLoss, ValueEstimators
from tqdm import tqdm

from envs.sim.observation import EGO_FIELDS
from hpnet_marl.policy import build_run_networks
from training.marl_policy_file import check_paths, save_policy, warm_start
from training.marl_settings import GROUP, Args, build_env, network_config

LOSS_FIELDS = ("loss_objective", "loss_critic", "loss_entropy")
HEALTH_FIELDS = ("approx_kl", "clip_fraction", "explained_variance")
BATCH_FIELDS = (
    "episodes",
    "episode_return",
    "collision_rate",
    "goal_rate",
    "offroad_rate",
    "speed",
)
"""The figures of :func:`batch_stats`."""
CSV_FIELDS = (
    "iteration",
    "frames",
    "seconds",
    *BATCH_FIELDS,
    *LOSS_FIELDS,
    *HEALTH_FIELDS,
)
"""The columns of a run's CSV, one row per collected batch (the health figures came last, so
CSVs written before them lack only those)."""


# ----------------------------------------------------------------------------- batch figures
def ended_episodes(data: TensorDictBase) -> torch.Tensor:
    """``[*, A]`` bool, where an agent-episode of ``data`` ``[*]`` ends: the agent was live at
    step ``t`` (``mask``) and is done at ``t + 1``; its outcome is the ``info`` flag of that step.
    """
    return data[GROUP, "mask"] & data["next", GROUP, "done"].squeeze(-1)


def batch_stats(data: TensorDictBase) -> dict[str, float]:
    """Agent-episodes that ended in a collected batch ``[*]`` (:func:`ended_episodes`): count,
    mean return and rates (:data:`BATCH_FIELDS`)."""
    live = data[GROUP, "mask"]  # [*, A]
    ended = ended_episodes(data)
    count = int(ended.sum())
    info = data["next", GROUP, "info"]
    speed = data[GROUP, "observation"][..., EGO_FIELDS.index("speed")][live]  # m/s
    stats: dict[str, float] = {
        "episodes": float(count),
        "speed": float(speed.mean()) if speed.numel() else float("nan"),
    }
    if count == 0:
        return {
            **stats,
            "episode_return": float("nan"),
            "collision_rate": float("nan"),
            "goal_rate": float("nan"),
            "offroad_rate": float("nan"),
        }
    returns = data["next", GROUP, "episode_reward"].squeeze(-1)[ended]
    stats["episode_return"] = float(returns.mean())
    for flag in ("collision", "goal", "offroad"):
        stats[f"{flag}_rate"] = float(info[flag][ended].float().mean())
    return stats


# ----------------------------------------------------------------------------- PPO health
@torch.no_grad()
def policy_shift(
    data: TensorDictBase,
    policy: ProbabilisticActor,
    log_prob_key: str | tuple[str, ...],
    clip_epsilon: float,
) -> dict[str, float]:
    """How far a batch's update moved the policy, over the batch's live agent-steps.

    With ``r = pi_new(a | o) / pi_old(a | o)`` the probability ratio of each collected action
    under the updated ``policy`` against the policy that collected it (``data[log_prob_key]``
    ``[*, A]``): ``approx_kl``, the k3 estimator of KL(old || new), the mean of
    ``(r - 1) - log r`` (non-negative, 0 when the policy is unchanged); ``clip_fraction``, the
    fraction of agent-steps with ``|r - 1| > clip_epsilon`` (outside PPO's clip range). NaN for a
    batch without live agent-steps.
    """
    live = data[GROUP, "mask"]  # [*, A]
    if not live.any():
        return {"approx_kl": float("nan"), "clip_fraction": float("nan")}
    dist = policy.get_dist(data.clone(False))  # writes loc and scale into the copy only
    log_ratio = (dist.log_prob(data[GROUP, "action"]) - data[log_prob_key])[live]
    ratio = log_ratio.exp()
    return {
        "approx_kl": float(((ratio - 1) - log_ratio).mean()),
        "clip_fraction": float(((ratio - 1).abs() > clip_epsilon).float().mean()),
    }


def explained_variance(value: torch.Tensor, target: torch.Tensor, live: torch.Tensor) -> float:
    """``1 - Var(target - value) / Var(target)`` over the live entries: the fraction of the value
    targets' variance the critic's values explain (1: exact, 0: no better than their mean,
    negative: worse). NaN without live entries or when the targets do not vary.

    Args:
        value: the critic's values ``[*, A, 1]`` of a collected batch (before its update).
        target: the value targets ``[*, A, 1]`` (GAE's ``value + advantage``).
        live: the live agent-steps ``[*, A]``.
    """
    target, value = target.squeeze(-1)[live], value.squeeze(-1)[live]
    spread = target.var(correction=0) if target.numel() else torch.tensor(0.0)
    if spread <= 0:
        return float("nan")
    return float(1 - (target - value).var(correction=0) / spread)


# ----------------------------------------------------------------------------- training
def normalize_advantage(data: TensorDictBase, key: str | tuple[str, ...]) -> None:
    """Standardise the advantage ``[*, A, 1]`` of a batch in place over the live agent-steps
    (``(GROUP, "mask")`` ``[*, A]``); the others are set to 0."""
    advantage = data[key]
    live = data[GROUP, "mask"].unsqueeze(-1).expand_as(advantage)
    values = advantage[live]
    if values.numel() < 2:
        data[key] = torch.zeros_like(advantage)
        return
    normalised = (advantage - values.mean()) / (values.std() + 1e-8)
    data[key] = torch.where(live, normalised, torch.zeros_like(advantage))


def ppo_loss(policy: ProbabilisticActor, critic: nn.Module, args: Args) -> ClipPPOLoss:
    """``ClipPPOLoss`` over the agents' group with GAE, keeping done agents out of the loss."""
    loss_module = ClipPPOLoss(
        actor_network=policy,
        critic_network=critic,
        clip_epsilon=args.clip_epsilon,
        entropy_coeff=args.entropy_coef,
        loss_critic_type=args.critic_loss,
        normalize_advantage=False,  # done by normalize_advantage(), over live agents only
    )
    # agents that are done (masked out by the env) see zeros and get no reward: keep their
    # steps out of the loss
    loss_module.loss_mask_key = (GROUP, "mask")
    loss_module.set_keys(
        reward=(GROUP, "reward"),
        action=(GROUP, "action"),
        value=(GROUP, "state_value"),
        done=(GROUP, "done"),
        terminated=(GROUP, "terminated"),
    )
    loss_module.make_value_estimator(ValueEstimators.GAE, gamma=args.gamma, lmbda=args.lmbda)
    return loss_module


class MappoRun:
    """One seeded MAPPO run, advanced one collected batch at a time (:meth:`next_batch`).

    Building it seeds torch and numpy, then builds the environment, the networks (warm-started
    from ``args.init_from``), the collector, the replay buffer, the PPO loss and the optimiser.
    The loss runs the networks' loss views (:class:`hpnet_marl.policy.Networks`): the tokens or
    flat inputs, and the scripted driver's location, are read from the batch, where the policy
    wrote them while collecting, not computed again in each minibatch.
    :func:`train` drives one to the end and logs it; ``benchmarks/training_wall.py`` steps
    several in one process, interleaved, to time them against each other.

    Args:
        args: the run's settings (paths already checked by :func:`check_paths`).
    """

    def __init__(self, args: Args) -> None:
        self.args = args
        torch.manual_seed(args.seed)
        np.random.seed(args.seed)
        self.env = build_env(args)
        self.env.set_seed(args.seed)
        networks = build_run_networks(self.env, network_config(args))
        self.policy, self.critic = networks.policy, networks.critic
        self.features = networks.features
        if args.init_from is not None:
            warm_start(self.policy, self.critic, args.init_from, args)
        self.collector = Collector(
            self.env,
            self.policy,
            frames_per_batch=args.frames_per_batch,
            total_frames=args.total_frames,
        )
        self.buffer = ReplayBuffer(
            storage=LazyTensorStorage(args.frames_per_batch),
            sampler=SamplerWithoutReplacement(),
            batch_size=args.minibatch_size,
        )
        # the loss reads the features (and the scripted driver's location) the policy wrote
        # while collecting, instead of computing them again in every minibatch
        self.loss_policy = networks.loss_policy
        self.loss_module = ppo_loss(networks.loss_policy, networks.loss_critic, args)
        self.optimizer = torch.optim.Adam(self.loss_module.parameters(), args.lr)
        self._batches = iter(self.collector)

    def next_batch(self) -> tuple[int, dict[str, float]] | None:
        """Collect one batch and learn from it: its frame count and its figures (every
        :data:`CSV_FIELDS` entry but ``iteration``, ``frames`` and ``seconds``, unrounded);
        None once ``args.total_frames`` have been collected."""
        data = next(self._batches, None)
        if data is None:
            return None
        args, loss_module = self.args, self.loss_module
        keys = loss_module.tensor_keys
        stats = batch_stats(data)
        with torch.no_grad():
            self.features(data["next"])  # the collector wrote them at the root only
            loss_module.value_estimator(
                data,
                params=loss_module.critic_network_params,
                target_params=loss_module.target_critic_network_params,
            )
        stats["explained_variance"] = explained_variance(
            data[keys.value], data[keys.value_target], data[GROUP, "mask"]
        )
        normalize_advantage(data, keys.advantage)
        self.buffer.extend(data.reshape(-1))
        losses: dict[str, list[float]] = {key: [] for key in LOSS_FIELDS}
        for _ in range(args.epochs):
            for _ in range(args.frames_per_batch // args.minibatch_size):
                loss = loss_module(self.buffer.sample())
                total = loss["loss_objective"] + loss["loss_critic"] + loss["loss_entropy"]
                total.backward()
                nn.utils.clip_grad_norm_(loss_module.parameters(), args.max_grad_norm)
                self.optimizer.step()
                self.optimizer.zero_grad()
                for key in losses:
                    losses[key].append(loss[key].item())
        stats |= policy_shift(data, self.loss_policy, keys.sample_log_prob, args.clip_epsilon)
        self.collector.update_policy_weights_()
        stats |= {key: float(np.mean(values)) for key, values in losses.items()}
        return data.numel(), stats

    def close(self) -> None:
        """Shut the collector down and close the environment."""
        self.collector.shutdown()
        self.env.close(raise_if_closed=False)  # the collector closes a batched env itself


def train(args: Args) -> Path:
    """One seeded MAPPO run; returns the CSV path (the policy file lies beside it)."""
    check_paths(args)  # before anything is built
    run = MappoRun(args)
    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    csv_path = output / f"marl_{args.forecasts}_seed{args.seed}.csv"
    policy_path = csv_path.with_suffix(".pt")
    start = time.perf_counter()
    frames = 0
    with open(csv_path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_FIELDS)
        writer.writeheader()
        progress = tqdm(total=args.total_frames, desc=f"mappo {args.forecasts} seed {args.seed}")
        for iteration, (count, stats) in enumerate(iter(run.next_batch, None)):
            frames += count
            save_policy(policy_path, run.policy, run.critic, args)
            row = {
                "iteration": iteration,
                "frames": frames,
                "seconds": round(time.perf_counter() - start, 2),
                **{k: round(stats[k], 4) for k in (*BATCH_FIELDS, *LOSS_FIELDS)},
                **{k: round(stats[k], 6) for k in HEALTH_FIELDS},  # a KL is often ~1e-4
            }
            writer.writerow(row)
            handle.flush()
            progress.update(count)
            progress.set_postfix(
                ret=row["episode_return"], col=row["collision_rate"], goal=row["goal_rate"]
            )
        progress.close()
    run.close()
    return csv_path
