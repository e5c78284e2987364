"""MAPPO on ``envs.intersection_v0`` (or ``--env``) with HPNet, constant-velocity, oracle or no
forecasts in the observations (torchrl: ``Collector``, ``ClipPPOLoss``, GAE).

Read top to bottom: arguments, environment, networks, loss, the collect / learn loop, the log.

    python training/marl.py --forecasts hpnet --seed 0 --output runs/marl
    python training/marl.py --policy set --task crossing --forecasts oracle --output runs/x

``--forecasts``: ``off | cv | hpnet | oracle`` (:mod:`hpnet_marl.tasks`; ``oracle`` is the
simulator's own future, :mod:`hpnet_marl.oracle`). ``--policy``: ``mlp`` (the flat MLP described
below, the default) or ``set`` (neighbours as tokens, the ego attending over them,
:mod:`hpnet_marl.set_policy`). ``--task``: ``default`` (the settings below) or a preset of
:data:`hpnet_marl.tasks.TASKS` (``crossing``: gap choice at ``intersection_v0``), whose episode
length and reward apply unless ``--max-cycles`` / ``--reward-*`` are given. A bad setting or
input file is one ``error:`` line (exit status 2) before anything is built.
    python training/marl.py --plot runs/marl/*.csv --png runs/marl/curves.png
    python training/marl.py --summary runs/marl/*.csv --last 5
    python training/marl.py --summary runs/marl/*.csv --first 5

All agents share one policy (decentralised: each agent's own observation) and one centralised
critic (each agent's own input followed by all agents', :class:`AgentSpecificState`), the MAPPO
recipe. The policy input is the environment's observation divided by per-field scales
(:func:`observation_scale`), plus, with ``--forecasts hpnet|cv``, the
:class:`hpnet_marl.ForecastObservation` features: the ``M`` nearest vehicles' joint forecasts in
the agent's frame, subsampled in time (every ``--forecast-stride``-th future frame), divided by
``--forecast-scale`` metres, with the neighbour mask and the mode probabilities; with
``--forecast-modes N`` only the ``N`` most probable modes' trajectories and probabilities (the
transform writes the modes most probable first; 0, the default, keeps all). Agents that are
done (collided, off the road, at the goal) are masked out by the environment and kept out of the
loss; the episode ends when all are done or truncated.

Why the defaults are what they are (measured with ``--forecasts off``, ``docs/marl.md``):
the policy's output layer starts near zero, so the first policy drives straight on instead of
steering every agent off the road; 200-step episodes, because routes are 132-146 m and agents
start at 3-8 m/s, so in 150 steps only a fast agent could reach its goal; 0.3 reward per metre of
progress instead of the environment's 0.1, because at 0.1 or 0.2 a collision (10) outweighed a
whole route's progress and the agents learned to stand still until the time ran out.

The CSV (``<output>/marl_<forecasts>_seed<seed>.csv``) has one row per collected batch:
``iteration, frames, seconds, episodes, episode_return, collision_rate, goal_rate,
offroad_rate, speed, loss_objective, loss_critic, loss_entropy``. ``episodes`` counts
agent-episodes that ended in the batch; the rates are fractions of them (the rest ran out of
time); ``episode_return`` is their mean summed reward (empty when none ended); ``speed`` is the
mean speed (m/s) over the live agent-steps of the batch.

After every batch the policy and critic are saved, atomically, to
``<output>/marl_<forecasts>_seed<seed>.pt`` (``policy``, ``critic``: ``state_dict`` s; ``args``:
the run's :class:`Args`); :func:`load_policy` rebuilds the environment and the trained policy
from it::

    policy, env, args = load_policy("runs/marl/marl_hpnet_seed0.pt")
    rollout = env.rollout(200, policy, break_when_any_done=False)
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import ClipPPOLoss, ValueEstimators
from tqdm import tqdm

from envs.sim.observation import EGO_FIELDS
from envs.sim.reward import RewardWeights
from hpnet_marl.policy import (  # noqa: F401 (re-exported: the MLP pieces lived here)
    POLICIES,
    AgentSpecificState,
    NetworkConfig,
    PolicyInput,
    input_keys,
    observation_scale,
    shared_mlp,
)
from hpnet_marl.policy import build_networks as _build_networks
from hpnet_marl.policy_file import PolicyFileError, check_policy_settings, with_old_defaults
from hpnet_marl.policy_file import network_config as settings_network_config
from hpnet_marl.tasks import (
    REWARD_TERMS,
    check_checkpoint,
    check_forecasts,
    env_from_settings,
    task_config,
    task_reward,
    task_steps,
)
from training.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from training.config import parse_value

GROUP = "agents"
CSV_FIELDS = (
    "iteration", "frames", "seconds", "episodes", "episode_return", "collision_rate",
    "goal_rate", "offroad_rate", "speed", "loss_objective", "loss_critic", "loss_entropy",
)  # fmt: skip


@dataclass(frozen=True)
class Args:
    """Every setting of a run."""

    forecasts: str = "cv"  # off | cv | hpnet | oracle
    checkpoint: str | None = None  # HPNet checkpoint file or shipped name; None: the env's default
    streaming: bool = True  # HPNet fed one frame per step (False: recompute its window)
    env: str = "intersection_v0"  # intersection_v0 | roundabout_v0 | merge_v0
    task: str = "default"  # default | crossing | roundabout_entry (hpnet_marl.tasks.TASKS)
    policy: str = "mlp"  # mlp | set (hpnet_marl.policy)
    heads: int = 4  # attention heads of the set policy
    set_pooling: str = "attention"  # attention | mean (deep sets): the set policy's pooling
    num_agents: int = 4
    max_cycles: int | None = None  # steps per episode; None: the task's (default task: 200)
    num_neighbors: int = 4
    forecast_stride: int = 5  # keep future frames stride-1, 2*stride-1, ... (0.5 s apart)
    forecast_scale: float = 10.0  # metres per unit of the forecast features
    forecast_modes: int = 0  # keep the N most probable modes (0: all)
    seed: int = 0
    total_frames: int = 24000  # environment steps
    frames_per_batch: int = 600
    epochs: int = 4
    minibatch_size: int = 150
    lr: float = 3e-4
    gamma: float = 0.99
    lmbda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coef: float = 1e-3
    critic_loss: str = "smooth_l1"  # l1 | l2 | smooth_l1
    max_grad_norm: float = 1.0
    hidden: int = 128
    init_scale: float = 0.3  # policy std (pre-tanh) at initialisation
    reward_progress: float | None = None  # per metre; None: the task's (default task: 0.3)
    reward_goal: float | None = None  # None: the task's (default task: 10)
    reward_collision: float | None = None  # None: the task's (default task: 10)
    reward_offroad: float | None = None  # None: the task's (default task: 5)
    reward_comfort: float | None = None  # None: the task's (default task: 0.05)
    output: str = "runs/marl"
    init_from: str | None = None  # a saved policy (.pt) to start from: warm_start()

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
        NetworkConfig(
            policy=self.policy, hidden=self.hidden, heads=self.heads, pooling=self.set_pooling
        )  # checks them
        if self.forecast_modes < 0:
            raise ValueError(f"--forecast-modes must be >= 0 (0: all), got {self.forecast_modes}")
        if self.frames_per_batch % self.minibatch_size:
            raise ValueError("--frames-per-batch must be a multiple of --minibatch-size")


def check_paths(args: Args) -> None:
    """The files a run reads exist and fit: ``--checkpoint`` and ``--init-from`` (before
    anything is built).

    Raises:
        FileNotFoundError: one of them is not a file.  ValueError: ``--checkpoint`` without
            ``--forecasts hpnet``, or an ``--init-from`` file that cannot seed this run
            (:func:`check_init_from`).  training.checkpoint.CheckpointError: an unreadable
            ``--init-from`` file.
    """
    check_checkpoint(args.forecasts, args.checkpoint)
    if args.init_from is not None:
        if not Path(args.init_from).is_file():
            raise FileNotFoundError(f"--init-from {args.init_from}: no such file")
        check_init_from(args.init_from, args)


# ----------------------------------------------------------------------------- environment
def build_env(args: Args) -> TransformedEnv:
    """``args.env`` with the task's config, the chosen forecasts and a per-agent episode reward
    sum."""
    env = env_from_settings(dataclasses.asdict(args))
    env.append_transform(
        RewardSum(in_keys=[(GROUP, "reward")], out_keys=[(GROUP, "episode_reward")])
    )
    return env


# ----------------------------------------------------------------------------- networks
def network_config(args: Args) -> NetworkConfig:
    """The :class:`hpnet_marl.policy.NetworkConfig` of a run."""
    return settings_network_config(dataclasses.asdict(args))


def build_networks(env: TransformedEnv, args: Args) -> tuple[ProbabilisticActor, nn.Module]:
    """The shared policy (TanhNormal over the action box) and the centralised critic of
    ``args.policy`` (:func:`hpnet_marl.policy.build_networks`)."""
    return _build_networks(env, network_config(args))


_INPUT_FIELDS = ("forecasts", "num_neighbors", "forecast_stride", "forecast_modes")
"""The :class:`Args` fields that set the policy input's layout."""


def check_init_from(path: str | Path, args: Args) -> dict:
    """The policy file at ``path`` if it can seed a run of ``args`` (:func:`warm_start`).

    Raises:
        training.checkpoint.CheckpointError: missing, unreadable, not a policy file.
        ValueError: one that cannot seed this run (:func:`warm_start`).
    """
    state = _read_policy_file(path)
    source = Args(**with_old_defaults(state["args"]))
    check_policy_settings(dataclasses.asdict(source), {"env": args.env}, f"--init-from {path}")
    shape = ("policy", "hidden", "heads", "set_pooling")
    if any(getattr(source, f) != getattr(args, f) for f in shape):
        raise ValueError(
            f"--init-from {path}: a {source.policy} policy of hidden width {source.hidden} "
            f"({source.heads} heads, {source.set_pooling} pooling), this run's is {args.policy} "
            f"of {args.hidden} ({args.heads} heads, {args.set_pooling} pooling)"
        )
    if args.policy == "mlp" and source.num_agents != args.num_agents:
        raise ValueError(
            f"--init-from {path}: saved with {source.num_agents} agents, this run has "
            f"{args.num_agents} (the mlp critic's input depends on it; the set policy's not)"
        )
    same_input = all(getattr(source, f) == getattr(args, f) for f in _INPUT_FIELDS)
    if not same_input and source.forecasts != "off":
        raise ValueError(
            f"--init-from {path}: its forecast input ({source.forecasts}) differs from this "
            "run's; only a run without forecasts can seed a run with another input"
        )
    return state


def warm_start(
    policy: ProbabilisticActor, critic: TensorDictSequential, path: str | Path, args: Args
) -> None:
    """Start ``policy`` and ``critic`` from the weights a run saved at ``path``
    (:func:`save_policy`).

    A run with the same input takes the weights as they are. A run without forecasts can seed a
    run with them: its input is the observation part of the new input. Each first-layer weight
    column of that part is copied, and the forecast columns start at zero, so the new policy
    begins as the old one and learns what the forecasts add. For the ``mlp`` policy the
    critic's blocks (its own input, then every agent's) are mapped the same way; for the
    ``set`` policy the only layer that widens is the token embedding's first (a token's state
    comes first, its forecast after). The optimiser starts afresh.

    Raises:
        ValueError: a file of another environment or policy architecture, a different number of
            agents (``mlp``) or hidden width, or a source run with another forecast input.
    """
    state = check_init_from(path, args)
    blocks = {"policy": 1, "critic": args.num_agents + 1 if args.policy == "mlp" else 1}
    for name, module in (("policy", policy), ("critic", critic)):
        target = module.state_dict()
        for key, value in state[name].items():
            if target[key].shape != value.shape:  # the first layer: [hidden, blocks * width]
                value = _widen_columns(value, target[key].shape[1], blocks[name])
            target[key] = value
        module.load_state_dict(target)


def _widen_columns(weight: torch.Tensor, columns: int, blocks: int) -> torch.Tensor:
    """``weight`` ``[H, blocks * w]`` spread into ``[H, columns]`` (``columns = blocks * w'``,
    ``w' >= w``): each block's ``w`` columns go to the start of its ``w'``, the rest are 0."""
    old, new = weight.shape[1] // blocks, columns // blocks
    out = weight.new_zeros(weight.shape[0], blocks, new)
    out[:, :, :old] = weight.view(weight.shape[0], blocks, old)
    return out.view(weight.shape[0], columns)


# ----------------------------------------------------------------------------- logging
def batch_stats(data: TensorDictBase) -> dict[str, float]:
    """Agent-episodes that ended in a collected batch ``[T]``: count, mean return and rates.

    An agent-episode ends at step ``t`` when the agent was live at ``t`` (``mask``) and is done
    at ``t + 1``; its outcome is the ``info`` flag of that step.
    """
    live = data[GROUP, "mask"]  # [T, A]
    ended = live & data["next", GROUP, "done"].squeeze(-1)
    count = int(ended.sum())
    info = data["next", GROUP, "info"]
    speed = data[GROUP, "observation"][..., EGO_FIELDS.index("speed")][live]  # m/s
    stats: dict[str, float] = {
        "episodes": float(count),
        "speed": float(speed.mean()) if speed.numel() else float("nan"),
    }
    if count == 0:
        return {**stats, "episode_return": float("nan"), "collision_rate": float("nan"),
                "goal_rate": float("nan"), "offroad_rate": float("nan")}  # fmt: skip
    returns = data["next", GROUP, "episode_reward"].squeeze(-1)[ended]
    stats["episode_return"] = float(returns.mean())
    for flag in ("collision", "goal", "offroad"):
        stats[f"{flag}_rate"] = float(info[flag][ended].float().mean())
    return stats


# ----------------------------------------------------------------------------- training
def normalize_advantage(data: TensorDictBase, key: str | tuple[str, ...]) -> None:
    """Standardise the advantage ``[T, A, 1]`` of a batch in place over the live agent-steps
    (``(GROUP, "mask")`` ``[T, A]``); the others are set to 0."""
    advantage = data[key]
    live = data[GROUP, "mask"].unsqueeze(-1).expand_as(advantage)
    values = advantage[live]
    if values.numel() < 2:
        data[key] = torch.zeros_like(advantage)
        return
    normalised = (advantage - values.mean()) / (values.std() + 1e-8)
    data[key] = torch.where(live, normalised, torch.zeros_like(advantage))


def train(args: Args) -> Path:
    """One seeded MAPPO run; returns the CSV path."""
    check_paths(args)  # before anything is built
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    env = build_env(args)
    env.set_seed(args.seed)
    policy, critic = build_networks(env, args)
    if args.init_from is not None:
        warm_start(policy, critic, args.init_from, args)

    collector = Collector(
        env,
        policy,
        frames_per_batch=args.frames_per_batch,
        total_frames=args.total_frames,
    )
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(args.frames_per_batch),
        sampler=SamplerWithoutReplacement(),
        batch_size=args.minibatch_size,
    )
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
    optimizer = torch.optim.Adam(loss_module.parameters(), args.lr)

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
        for iteration, data in enumerate(collector):
            frames += data.numel()
            stats = batch_stats(data)
            with torch.no_grad():
                loss_module.value_estimator(
                    data,
                    params=loss_module.critic_network_params,
                    target_params=loss_module.target_critic_network_params,
                )
            normalize_advantage(data, loss_module.tensor_keys.advantage)
            buffer.extend(data.reshape(-1))
            losses: dict[str, list[float]] = {"loss_objective": [], "loss_critic": [],
                                              "loss_entropy": []}  # fmt: skip
            for _ in range(args.epochs):
                for _ in range(args.frames_per_batch // args.minibatch_size):
                    loss = loss_module(buffer.sample())
                    total = loss["loss_objective"] + loss["loss_critic"] + loss["loss_entropy"]
                    total.backward()
                    nn.utils.clip_grad_norm_(loss_module.parameters(), args.max_grad_norm)
                    optimizer.step()
                    optimizer.zero_grad()
                    for key in losses:
                        losses[key].append(loss[key].item())
            collector.update_policy_weights_()
            save_policy(policy_path, policy, critic, args)
            row = {
                "iteration": iteration,
                "frames": frames,
                "seconds": round(time.perf_counter() - start, 2),
                **{k: round(v, 4) for k, v in stats.items()},
                **{k: round(float(np.mean(v)), 4) for k, v in losses.items()},
            }
            writer.writerow(row)
            handle.flush()
            progress.update(data.numel())
            progress.set_postfix(ret=row["episode_return"], col=row["collision_rate"],
                                 goal=row["goal_rate"])  # fmt: skip
        progress.close()
    collector.shutdown()
    env.close()
    return csv_path


def save_policy(
    path: str | Path, policy: ProbabilisticActor, critic: TensorDictSequential, args: Args
) -> None:
    """Write the policy and critic weights and the run's :class:`Args` to ``path``
    atomically (:func:`training.checkpoint.save_checkpoint`)."""
    save_checkpoint(path, {"policy": policy.state_dict(), "critic": critic.state_dict(),
                           "args": dataclasses.asdict(args)})  # fmt: skip


def _read_policy_file(path: str | Path) -> dict:
    """The :func:`save_policy` dict at ``path``.

    Raises:
        training.checkpoint.CheckpointError: missing, unreadable, or not a policy checkpoint.
    """
    state = load_checkpoint(path)
    if "policy" not in state or "args" not in state:
        raise CheckpointError(f"{path}: not a MAPPO policy checkpoint (no 'policy' or 'args')")
    state["args"] = with_old_defaults(state["args"])
    return state


def load_policy(path: str | Path) -> tuple[ProbabilisticActor, TransformedEnv, Args]:
    """The trained policy of a :func:`save_policy` file, with a new environment built from the
    run's :class:`Args` (its forecasts included) and those args.

    Raises:
        training.checkpoint.CheckpointError: ``path`` is missing, unreadable or not a policy
            checkpoint.
    """
    state = _read_policy_file(path)
    args = Args(**state["args"])
    env = build_env(args)
    policy, _ = build_networks(env, args)
    try:
        policy.load_state_dict(state["policy"])
    except RuntimeError as error:
        raise PolicyFileError(f"{path}: its weights do not fit the policy its settings "
                              f"describe ({str(error).splitlines()[0]})") from error  # fmt: skip
    return policy, env, args


# ----------------------------------------------------------------------------- plot, summary
SUMMARY_KEYS = ("episode_return", "collision_rate", "goal_rate", "offroad_rate")


def read_runs(csv_paths: Sequence[str | Path]) -> dict[str, list[dict[str, np.ndarray]]]:
    """The CSVs grouped by forecasts setting (the ``<setting>`` of ``marl_<setting>_seed<s>``),
    each run as ``column -> [batches]`` float arrays (NaN where a batch had no value)."""
    runs: dict[str, list[dict[str, np.ndarray]]] = {}
    for path in csv_paths:
        with open(path, encoding="utf-8") as handle:
            rows = list(csv.DictReader(handle))
        columns = {
            key: np.array([float(r[key]) if r[key] not in ("", "nan") else np.nan for r in rows])
            for key in ("frames", *SUMMARY_KEYS)
        }
        runs.setdefault(Path(path).stem.split("_")[1], []).append(columns)
    return runs


def summarise(
    csv_paths: Sequence[str | Path], batches: int, from_start: bool = False
) -> dict[str, dict[str, tuple]]:
    """Per setting and :data:`SUMMARY_KEYS` column: ``(mean, std, seeds)`` over the runs of the
    mean over each run's last ``batches`` batches (its first ``batches`` with ``from_start``;
    std with ``ddof=0``)."""
    out: dict[str, dict[str, tuple]] = {}
    part = slice(None, batches) if from_start else slice(-batches, None)
    for setting, runs in read_runs(csv_paths).items():
        out[setting] = {}
        for key in SUMMARY_KEYS:
            per_run = np.array([np.nanmean(run[key][part]) for run in runs])
            out[setting][key] = (float(per_run.mean()), float(per_run.std()), len(runs))
    return out


def summary_table(csv_paths: Sequence[str | Path], batches: int, from_start: bool = False) -> str:
    """:func:`summarise` as a markdown table, mean ± std over the seeds."""
    lines = ["| forecasts | seeds | " + " | ".join(k.replace("_", " ") for k in SUMMARY_KEYS)
             + " |", "|---|---|" + "---|" * len(SUMMARY_KEYS)]  # fmt: skip
    for setting, stats in summarise(csv_paths, batches, from_start).items():
        seeds = next(iter(stats.values()))[2]
        cells = [f"{m:.2f} ± {sd:.2f}" for m, sd, _ in stats.values()]
        lines.append(f"| {setting} | {seeds} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_runs(csv_paths: Sequence[str | Path], png: str | Path, smooth: int = 3) -> None:
    """Episode return and the collision, goal and off-road rates against environment steps: per
    forecasts setting the mean over its runs (line) and mean ± the standard deviation over them
    (band; rates not below 0), each run first smoothed by a moving mean over ``smooth``
    batches."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SUMMARY_KEYS), figsize=(18, 4))
    for i, (setting, runs) in enumerate(read_runs(csv_paths).items()):
        length = min(len(run["frames"]) for run in runs)
        frames = runs[0]["frames"][:length]
        for ax, key in zip(axes, SUMMARY_KEYS, strict=True):
            curves = np.stack([_moving_mean(run[key][:length], smooth) for run in runs])
            mean, std = np.nanmean(curves, 0), np.nanstd(curves, 0)
            ax.plot(frames, mean, color=f"C{i}", label=f"{setting} ({len(runs)} runs)")
            low = mean - std if key == "episode_return" else np.maximum(mean - std, 0.0)
            ax.fill_between(frames, low, mean + std, color=f"C{i}", alpha=0.2)
            ax.set_xlabel("environment steps")
            ax.set_title(key.replace("_", " "))
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)


def _moving_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean of ``[N]`` values over up to ``window`` entries, NaNs skipped."""
    out = np.full(len(values), np.nan)
    for i in range(len(values)):
        part = values[max(0, i - window + 1) : i + 1]
        if np.isfinite(part).any():
            out[i] = np.nanmean(part)
    return out


def _boolean(text: str) -> bool:
    """true/yes/1/on or false/no/0/off (any case); anything else is argparse's error."""
    try:
        return parse_value(text, bool, what="value")
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def parse_args(argv: Sequence[str] | None = None) -> tuple[Args, argparse.Namespace]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    defaults = Args()
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        value = getattr(defaults, f.name)
        if isinstance(value, bool):
            parser.add_argument(
                flag, type=_boolean, default=value, help=f"true or false (default {value})"
            )
        else:
            annotation = str(f.type)  # a string here (postponed annotations): "int | None", ...
            kind = float if "float" in annotation else int if "int" in annotation else str
            parser.add_argument(flag, type=kind, default=value, help=f"(default {value})")
    parser.add_argument("--plot", nargs="+", metavar="CSV", help="plot these runs and exit")
    parser.add_argument("--png", default="marl_curves.png", help="the --plot output")
    parser.add_argument(
        "--summary",
        nargs="+",
        metavar="CSV",
        help="print mean ± std over seeds of these runs' last batches and exit",
    )
    parser.add_argument("--last", type=int, default=5, help="batches --summary averages")
    parser.add_argument("--first", type=int, metavar="N",
                        help="--summary of the first N batches instead of the last")  # fmt: skip
    namespace = parser.parse_args(argv)
    if namespace.plot or namespace.summary:
        return defaults, namespace
    values = {f.name: getattr(namespace, f.name) for f in dataclasses.fields(Args)}
    return Args(**values), namespace


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; a bad setting or input file is one ``error:`` line and exit status 2,
    before anything is built or trained."""
    try:
        args, namespace = parse_args(argv)
        if not (namespace.plot or namespace.summary):
            check_paths(args)
    except (ValueError, FileNotFoundError, CheckpointError) as error:
        first = str(error).splitlines()[0] if str(error) else type(error).__name__
        print(f"training/marl.py: error: {first}", file=sys.stderr)  # one line: no traceback
        return 2
    if namespace.plot:
        plot_runs(namespace.plot, namespace.png)
        print(f"wrote {namespace.png}")
        return 0
    if namespace.summary:
        from_start = namespace.first is not None
        batches = namespace.first if from_start else namespace.last
        print(summary_table(namespace.summary, batches, from_start=from_start))
        return 0
    csv_path = train(args)
    print(f"wrote {csv_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
