"""``training/marl.py --evaluate``: a saved policy's outcomes on fresh episodes of its own task.

A training run's CSV measures each batch on the few agent-episodes that ended in it (about 10
on the crossing task), so its last batches are a noisy figure of the final policy. Evaluating
drives the saved policy for ``steps`` steps on ``num_envs`` environments built from the file's
settings (its forecasts included), with sampled actions as in training (or the deterministic
ones, :data:`EVAL_ACTIONS`) and one environment seed for every policy, and reports
:func:`training.mappo.batch_stats` over all of it, with the collisions split by whom they were
with and how the agent stood (:func:`collision_stats`).
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

from training.mappo import BATCH_FIELDS, batch_stats, ended_episodes
from training.marl_policy_file import load_policy
from training.marl_settings import GROUP

EVAL_ACTIONS = {"sample": ExplorationType.RANDOM, "deterministic": ExplorationType.DETERMINISTIC}
"""``--eval-actions`` -> how the policy's action is taken from its distribution: sampled, as in
training, or its deterministic action (for a ``--base-driver`` policy whose corrections are still
near zero, the scripted driver alone)."""

KEPT = (
    (GROUP, "mask"),
    (GROUP, "observation"),
    ("next", GROUP, "done"),
    ("next", GROUP, "info"),
    ("next", GROUP, "episode_reward"),
)
"""The keys :func:`~training.mappo.batch_stats` reads; only these are kept from each step."""

PARTNER_FLAGS = {
    "hit_agent_rate": "collision_agent",
    "hit_traffic_rate": "collision_traffic",
    "hit_standing_rate": "collision_standing",
}
"""Column of :func:`collision_stats` -> the environment's info flag it is the rate of
(:data:`envs.sim.env.INFO_FLAGS`)."""

COLUMNS = (*BATCH_FIELDS, *PARTNER_FLAGS)
"""The table's columns: :func:`~training.mappo.batch_stats`, then :func:`collision_stats`."""


def collision_stats(data: TensorDictBase) -> dict[str, float]:
    """Of the agent-episodes that ended in ``data`` ``[*]``
    (:func:`~training.mappo.ended_episodes`), the fractions that ended colliding with another
    agent, with a background vehicle (an episode can count in both), and colliding while the
    agent stood (slower than :data:`envs.sim.env.STANDING_SPEED`); NaN where none ended."""
    ended = ended_episodes(data)
    info = data["next", GROUP, "info"]
    if not bool(ended.any()):
        return dict.fromkeys(PARTNER_FLAGS, float("nan"))
    return {
        column: float(info[flag][ended].float().mean()) for column, flag in PARTNER_FLAGS.items()
    }


def evaluate_policy(
    path: str | Path, steps: int, num_envs: int, seed: int, actions: str = "sample"
) -> dict[str, float]:
    """:func:`~training.mappo.batch_stats` and :func:`collision_stats` of the policy file at
    ``path`` driven ``steps`` steps on ``num_envs`` environments of its settings seeded with
    ``seed``; ``actions`` one of :data:`EVAL_ACTIONS`.

    Raises:
        ValueError: ``actions`` is not one of :data:`EVAL_ACTIONS`.
        training.checkpoint.CheckpointError: ``path`` is not a policy file that fits its
            settings (:func:`~training.marl_policy_file.load_policy`).
    """
    if actions not in EVAL_ACTIONS:
        raise ValueError(f"actions must be one of {', '.join(EVAL_ACTIONS)}, got {actions!r}")
    policy, env, _ = load_policy(path, num_envs)
    env.set_seed(seed)
    torch.manual_seed(seed)  # the action samples
    kept = []
    with torch.no_grad(), set_exploration_type(EVAL_ACTIONS[actions]):
        td = env.reset()
        for _ in tqdm(range(steps), desc=f"evaluate {Path(path).name}", leave=False):
            out, td = env.step_and_maybe_reset(policy(td))
            kept.append(out.select(*KEPT))
    env.close()
    data = torch.stack(kept)
    return {**batch_stats(data), **collision_stats(data)}


def evaluation_table(rows: list[tuple[str, dict[str, float]]]) -> str:
    """A markdown table of ``(policy file, figures)`` rows, :data:`COLUMNS` as columns."""
    lines = [
        "| policy | " + " | ".join(COLUMNS) + " |",
        "|---" * (len(COLUMNS) + 1) + "|",
    ]
    for name, stats in rows:
        cells = [f"{int(stats['episodes'])}"] + [f"{stats[c]:.3f}" for c in COLUMNS[1:]]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
