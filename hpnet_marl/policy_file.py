"""Policy files of ``training/marl.py`` read back outside training (``python -m
hpnet_marl.render --policy PATH``), with one clear error for a file that does not fit.

A policy file is a checkpoint of :func:`training.checkpoint.save_checkpoint` (read here with
:func:`prediction.checkpoint_file.read_checkpoint`: weights only, its digest checked):
``policy`` and ``critic`` (``state_dict`` s) and ``args`` (the run's settings as a dict).
Files from before the ``policy``, ``env``, ``task``, ``heads`` and ``set_pooling`` settings
existed are read as ``mlp`` policies of ``intersection_v0``'s default task.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from torchrl.envs import EnvBase
from torchrl.modules import ProbabilisticActor

from hpnet_marl.policy import NetworkConfig, build_networks
from hpnet_marl.tasks import env_from_settings
from prediction.checkpoint_file import CheckpointError, read_checkpoint

OLD_DEFAULTS = {
    "policy": "mlp",
    "env": "intersection_v0",
    "task": "default",
    "heads": 4,
    "set_pooling": "attention",
    "base_driver": False,
    "driver_forecasts": False,
    "driver_neighbours": 0,
    "driver_plan": "straight",
    "driver_look_ahead": 8.0,
    "driver_horizon": None,
}
"""Settings a policy file from before they existed implies."""

LAYOUT_FIELDS = (
    "policy",
    "forecasts",
    "num_neighbors",
    "forecast_stride",
    "forecast_modes",
    "hidden",
    "heads",
    "set_pooling",
    "base_driver",
    "driver_forecasts",
    "driver_neighbours",
    "driver_plan",
    "driver_look_ahead",
    "driver_horizon",
)
"""The settings that fix a policy's input layout, its weights' shapes and its actor's
structure (``base_driver``, ``driver_forecasts``, ``driver_neighbours``, ``driver_plan``,
``driver_look_ahead``, ``driver_horizon``)."""


class PolicyFileError(CheckpointError):
    """A policy file that is missing, unreadable, or does not fit the environment asked for (a
    :class:`~prediction.checkpoint_file.CheckpointError`, hence a ``ValueError``)."""


def with_old_defaults(settings: Mapping[str, Any]) -> dict[str, Any]:
    """``settings`` with :data:`OLD_DEFAULTS` for the keys it lacks."""
    return {**OLD_DEFAULTS, **settings}


def read_policy_file(path: str | Path) -> dict[str, Any]:
    """The dict of a policy file, its ``args`` completed by :func:`with_old_defaults`.

    Raises:
        PolicyFileError: missing, unreadable, or without ``policy`` and ``args``.
    """
    path = Path(path)
    if not path.is_file():
        raise PolicyFileError(f"{path}: no such policy file")
    try:
        state = read_checkpoint(path)  # weights only, its digest checked where it has one
    except CheckpointError as error:
        raise PolicyFileError(str(error).splitlines()[0]) from error
    return policy_state(state, path)


def policy_state(state: dict[str, Any], path: str | Path) -> dict[str, Any]:
    """``state``, a checkpoint's dict read from ``path``, as a policy file's: its ``args``
    completed by :func:`with_old_defaults`.

    Raises:
        PolicyFileError: without ``policy`` and ``args``.
    """
    if "policy" not in state or "args" not in state:
        raise PolicyFileError(f"{path}: not a MAPPO policy checkpoint (no 'policy' or 'args')")
    state["args"] = with_old_defaults(state["args"])
    return state


def check_policy_settings(
    saved: Mapping[str, Any], wanted: Mapping[str, Any], path: str | Path
) -> None:
    """Raises :class:`PolicyFileError` when the file's environment or input layout differs
    from what is asked for (only the keys in ``wanted`` are compared).

    Args:
        saved: the file's settings (:func:`read_policy_file`'s ``args``).
        wanted: the settings asked for, e.g. ``{"env": "roundabout_v0", "forecasts": "cv"}``.
        path: the file, for the message.
    """
    saved = with_old_defaults(saved)
    if "env" in wanted and wanted["env"] != saved["env"]:
        raise PolicyFileError(
            f"{path}: a policy of {saved['env']}, not of {wanted['env']} (its observations "
            "and routes are another environment's)"
        )
    differ = [f for f in LAYOUT_FIELDS if f in wanted and wanted[f] != saved.get(f)]
    if differ:
        pairs = ", ".join(f"{f} {saved.get(f)!r} (asked: {wanted[f]!r})" for f in differ)
        raise PolicyFileError(f"{path}: another observation layout or network: {pairs}")


def network_config(settings: Mapping[str, Any]) -> NetworkConfig:
    """The :class:`~hpnet_marl.policy.NetworkConfig` of a run's settings."""
    s = with_old_defaults(settings)
    return NetworkConfig(
        policy=s["policy"],
        forecasts=s.get("forecasts", "off") != "off",
        forecast_stride=s.get("forecast_stride", 5),
        forecast_scale=s.get("forecast_scale", 10.0),
        forecast_modes=s.get("forecast_modes", 0),
        hidden=s.get("hidden", 128),
        init_scale=s.get("init_scale", 0.3),
        heads=s["heads"],
        pooling=s["set_pooling"],
        base_driver=s["base_driver"],
        driver_forecasts=s["driver_forecasts"],
        driver_neighbours=s["driver_neighbours"],
        driver_plan=s["driver_plan"],
        driver_look_ahead=s["driver_look_ahead"],
        driver_horizon=s["driver_horizon"],
    )


def load_policy(
    path: str | Path, wanted: Mapping[str, Any] | None = None, **env_kwargs: Any
) -> tuple[ProbabilisticActor, EnvBase, dict[str, Any]]:
    """The trained policy of a policy file, a new environment built from its settings, and the
    settings.

    Args:
        path: the file.
        wanted: settings the file must have (:func:`check_policy_settings`).
        **env_kwargs: environment config for :func:`hpnet_marl.tasks.env_from_settings`
            (e.g. ``render_mode="rgb_array"``).

    Raises:
        PolicyFileError: see :func:`read_policy_file`, :func:`check_policy_settings`, or weights
            that do not fit the network the settings describe.
    """
    state = read_policy_file(path)
    settings = state["args"]
    check_policy_settings(settings, wanted or {}, path)
    env = env_from_settings(settings, **env_kwargs)
    return trained_policy(env, state, path), env, settings


def trained_policy(env: EnvBase, state: Mapping[str, Any], path: str | Path) -> ProbabilisticActor:
    """The policy its settings (``state["args"]``) describe, built for ``env``, with the file's
    weights (``state["policy"]``).

    Raises:
        PolicyFileError: weights that do not fit that policy.
    """
    policy, _ = build_networks(env, network_config(state["args"]))
    try:
        policy.load_state_dict(state["policy"])
    except RuntimeError as error:
        raise PolicyFileError(
            f"{path}: its weights do not fit the policy its settings "
            f"describe ({str(error).splitlines()[0]})"
        ) from error
    return policy
