"""Policy files of MAPPO runs: written after every batch, read back as a working policy, and
used to warm-start a run (``--init-from``).

A policy file is a checkpoint of :func:`training.checkpoint.save_checkpoint`: ``policy`` and
``critic`` (``state_dict`` s) and ``args`` (the run's :class:`~training.marl_settings.Args` as a
dict). Reading one outside training, without ``training``, is :mod:`hpnet_marl.policy_file`'s
job; this module adds the checks of a training run (the checkpoint format, whether a file can
seed a run) and shares the rest with it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictSequential
from torchrl.envs import TransformedEnv
from torchrl.modules import ProbabilisticActor

from hpnet_marl.policy_file import check_policy_settings, policy_state, trained_policy
from hpnet_marl.tasks import check_checkpoint
from training.checkpoint import load_checkpoint, save_checkpoint
from training.marl_settings import Args, build_env

INPUT_FIELDS = ("forecasts", "num_neighbors", "forecast_stride", "forecast_modes")
"""The :class:`Args` fields that set the policy input's layout."""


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


def save_policy(
    path: str | Path, policy: ProbabilisticActor, critic: TensorDictSequential, args: Args
) -> None:
    """Write the policy and critic weights and the run's :class:`Args` to ``path``
    atomically (:func:`training.checkpoint.save_checkpoint`)."""
    save_checkpoint(
        path,
        {
            "policy": policy.state_dict(),
            "critic": critic.state_dict(),
            "args": dataclasses.asdict(args),
        },
    )


def read_policy_file(path: str | Path) -> dict[str, Any]:
    """The :func:`save_policy` dict at ``path``, its ``args`` completed for files from before
    some settings existed (:func:`hpnet_marl.policy_file.policy_state`).

    Raises:
        training.checkpoint.CheckpointError: missing, unreadable, not a checkpoint of this
            format, or not a policy checkpoint.
    """
    return policy_state(load_checkpoint(path), path)


def load_policy(
    path: str | Path, num_envs: int = 1
) -> tuple[ProbabilisticActor, TransformedEnv, Args]:
    """The trained policy of a :func:`save_policy` file, with a new environment built from the
    run's :class:`Args` (its forecasts included, :func:`~training.marl_settings.build_env`;
    ``num_envs`` environments side by side, whatever the run's ``--num-envs``) and those args.

    Raises:
        training.checkpoint.CheckpointError: ``path`` is missing, unreadable or not a policy
            checkpoint, or its weights do not fit its settings.
    """
    state = read_policy_file(path)
    args = Args(**state["args"])
    env = build_env(dataclasses.replace(args, num_envs=num_envs))
    return trained_policy(env, state, path), env, args


def check_init_from(path: str | Path, args: Args) -> dict[str, Any]:
    """The policy file at ``path`` if it can seed a run of ``args`` (:func:`warm_start`).

    Raises:
        training.checkpoint.CheckpointError: missing, unreadable, not a policy file.
        ValueError: one that cannot seed this run (:func:`warm_start`).
    """
    state = read_policy_file(path)
    source = Args(**state["args"])
    check_policy_settings(dataclasses.asdict(source), {"env": args.env}, f"--init-from {path}")
    shape = (
        "policy",
        "hidden",
        "heads",
        "set_pooling",
        "base_driver",
        "driver_forecasts",
        "driver_plan",
        "driver_look_ahead",
        "driver_horizon",
    )
    if any(getattr(source, f) != getattr(args, f) for f in shape):
        raise ValueError(
            f"--init-from {path}: a {source.policy} policy of hidden width {source.hidden} "
            f"({_structure(source)}), this run's is {args.policy} of {args.hidden} "
            f"({_structure(args)})"
        )
    if args.policy == "mlp" and source.num_agents != args.num_agents:
        raise ValueError(
            f"--init-from {path}: saved with {source.num_agents} agents, this run has "
            f"{args.num_agents} (the mlp critic's input depends on it; the set policy's not)"
        )
    same_input = all(getattr(source, f) == getattr(args, f) for f in INPUT_FIELDS)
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


def _structure(args: Args) -> str:
    """A run's attention and base-driver settings as the --init-from mismatch words them."""
    horizon = "the plan's" if args.driver_horizon is None else f"{args.driver_horizon:g} s"
    return (
        f"{args.heads} heads, {args.set_pooling} pooling, base driver {args.base_driver}, driver "
        f"forecasts {args.driver_forecasts}, driver plan {args.driver_plan}, look-ahead "
        f"{args.driver_look_ahead:g} m, horizon {horizon}"
    )
