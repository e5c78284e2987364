"""Named forecast settings and tasks: what ``--forecasts`` and ``--task`` of ``training/marl.py``
and ``python -m hpnet_marl.render`` mean.

Forecasts (:func:`make_forecaster`): ``off`` (none), ``cv`` (:class:`ConstantVelocityForecaster`),
``hpnet`` (:class:`HPNetForecaster`: a checkpoint path, a shipped checkpoint's name, or by default
the shipped one for the environment)
and ``oracle`` (:class:`~hpnet_marl.oracle.OracleForecaster`, the simulator's own future).

Tasks (:data:`TASKS`): environment config overrides under a name. ``default`` changes nothing.
``crossing`` is ``intersection_v0`` set up so that a vehicle has to choose a gap in crossing
traffic (why each value, ``docs/marl.md``):

- agents start 35-50 m along their routes, 15-30 m before the first conflict point
  (66-67 m along every route), at 5-9 m/s: they meet the crossing traffic within 2-5 s;
- 16 background vehicles (14 by default) at desired speeds of 8-13 m/s: gaps come and go;
- 250 steps (25 s): time to wait for a gap and still drive the 100 m to the goal at 7 m/s;
- reward: 0.2 per metre of progress, 20 for arriving, 20 for a collision, 10 for leaving the
  road. Crossing pays 40 in all; a collision costs what arrival would have paid and more, so
  rushing into a gap that is not there loses, and waiting only costs time (the discount).

``priority_crossing`` is ``crossing`` with background traffic that has the right of way: it does
not give way to the agents at the conflict points (``WorldConfig(yield_to_agents=False)``; it
still brakes for an agent in its path, too late to stop if the agent cut in). On ``crossing`` an
agent that reaches a conflict point first is given way to, so the gap it must read is mostly
the one the traffic leaves it anyway; here it must find the gap in the traffic's own future,
which the oracle knows exactly (that future does not depend on the agents' actions until they
are in its path).

``roundabout_entry`` is the same idea on ``roundabout_v0``: the entry's conflict point is 62 m
along every route, so agents start 12-27 m before it; 12 background vehicles; 500 steps (50 s),
as the routes are longer (148-233 m) and the ring's curves hold the traffic to about 6 m/s on
it and 4.4 m/s on average (300 steps timed out four of five scripted agent-episodes); the same
reward. The ring is the main road there
(:func:`envs.sim.conflicts.joining_paths`): its traffic follows an agent only once the agent
has entered the ring, so an agent must merge into a gap the ring's traffic leaves, while the
cars entering give way to the agents already on the ring.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from torchrl.envs import TransformedEnv

from envs.sim.reward import RewardWeights
from envs.sim.traffic import TrafficConfig
from envs.sim.world import WorldConfig
from hpnet_marl.checkpoint import SHIPPED_CHECKPOINTS
from hpnet_marl.forecaster import ConstantVelocityForecaster, HPNetForecaster
from hpnet_marl.oracle import OracleForecaster
from hpnet_marl.torchrl_env import ENVIRONMENTS, make_env

FORECASTS = ("off", "cv", "hpnet", "oracle")


def _crossing_traffic(**change: Any) -> TrafficConfig:
    values = {
        "background_vehicles": 16,
        "desired_speed": (8.0, 13.0),
        "agent_speed": (5.0, 9.0),
        "agent_start": (35.0, 50.0),
    }
    values.update(change)
    return TrafficConfig(**values)


CROSSING_REWARD = RewardWeights(progress=0.2, goal=20.0, collision=20.0, offroad=10.0, comfort=0.05)
"""The reward of the gap-choice tasks (module docstring)."""

TASKS: dict[str, dict[str, Any]] = {
    "default": {},
    "crossing": {
        "env": "intersection_v0",
        "max_cycles": 250,
        "traffic": _crossing_traffic(),
        "reward": CROSSING_REWARD,
    },
    "priority_crossing": {
        "env": "intersection_v0",
        "max_cycles": 250,
        "traffic": _crossing_traffic(),
        "reward": CROSSING_REWARD,
        "world": WorldConfig(yield_to_agents=False),
    },
    "roundabout_entry": {
        "env": "roundabout_v0",
        "max_cycles": 500,
        "traffic": _crossing_traffic(background_vehicles=12),
        "reward": CROSSING_REWARD,
    },
}
"""Task name -> config overrides (``env`` names the environment the task needs)."""


def check_forecasts(forecasts: str) -> None:
    """Raises ``ValueError`` unless ``forecasts`` is one of :data:`FORECASTS`."""
    if forecasts not in FORECASTS:
        raise ValueError(f"--forecasts must be one of {', '.join(FORECASTS)}, got {forecasts!r}")


def check_task(task: str, env_name: str) -> None:
    """Raises ``ValueError`` for an unknown task, environment, or a task of another env."""
    if env_name not in ENVIRONMENTS:
        raise ValueError(f"--env must be one of {', '.join(ENVIRONMENTS)}, got {env_name!r}")
    if task not in TASKS:
        raise ValueError(f"--task must be one of {', '.join(TASKS)}, got {task!r}")
    needed = TASKS[task].get("env", env_name)
    if needed != env_name:
        raise ValueError(f"--task {task} is a task of {needed}, not of --env {env_name}")


def check_checkpoint(forecasts: str, checkpoint: str | None) -> None:
    """Raises ``FileNotFoundError`` for an HPNet checkpoint path that is not a file, and
    ``ValueError`` for a checkpoint given with forecasts other than ``hpnet``."""
    if checkpoint is None:
        return
    if forecasts != "hpnet":
        raise ValueError(f"--checkpoint is for --forecasts hpnet, not {forecasts}")
    if checkpoint in SHIPPED_CHECKPOINTS:
        return
    if not Path(checkpoint).is_file():
        raise FileNotFoundError(
            f"--checkpoint {checkpoint}: no such file (nor one of the "
            f"shipped checkpoints {sorted(SHIPPED_CHECKPOINTS)})"
        )


def make_forecaster(
    forecasts: str, checkpoint: str | None = None, env_name: str | None = None
) -> Any | None:
    """The forecaster of a forecast setting (module docstring); None for ``off``.

    Raises:
        ValueError: an unknown setting.  FileNotFoundError: a missing checkpoint.
    """
    check_forecasts(forecasts)
    check_checkpoint(forecasts, checkpoint)
    if forecasts == "off":
        return None
    if forecasts == "cv":
        return ConstantVelocityForecaster()
    if forecasts == "oracle":
        return OracleForecaster()
    if checkpoint is None:
        return HPNetForecaster.default(env_name)
    if checkpoint in SHIPPED_CHECKPOINTS:
        return HPNetForecaster.pretrained(checkpoint)
    return HPNetForecaster.from_checkpoint(checkpoint)


def task_config(task: str, env_name: str, **overrides: Any) -> dict[str, Any]:
    """The environment config of ``task`` on ``env_name`` with ``overrides`` on top (None
    values are left out), without the ``env`` key."""
    check_task(task, env_name)
    config = {k: v for k, v in TASKS[task].items() if k != "env"}
    config.update({k: v for k, v in overrides.items() if v is not None})
    return config


def settings_env(settings: Mapping[str, Any]) -> str:
    """The environment a run's settings name (``intersection_v0`` for runs from before the
    field existed)."""
    return settings.get("env", "intersection_v0")


DEFAULT_REWARD = RewardWeights(progress=0.3, goal=10.0, collision=10.0, offroad=5.0, comfort=0.05)
"""The reward of the ``default`` task in ``training/marl.py`` (the environment's, with progress
raised to 0.3 per metre)."""
DEFAULT_MAX_CYCLES = 200
"""Episode steps of the ``default`` task in ``training/marl.py``."""
REWARD_TERMS = ("progress", "goal", "collision", "offroad", "comfort")


def task_reward(task: str, **given: float | None) -> RewardWeights:
    """The task's reward weights (:data:`DEFAULT_REWARD` for ``default``), each of ``given``
    (``progress=...``; None: the task's) replacing its term."""
    base = TASKS[task].get("reward", DEFAULT_REWARD)
    return replace(base, **{k: v for k, v in given.items() if v is not None})


def task_steps(task: str, max_cycles: int | None = None) -> int:
    """``max_cycles``, or the task's episode steps, or :data:`DEFAULT_MAX_CYCLES`."""
    if max_cycles is not None:
        return max_cycles
    return TASKS[task].get("max_cycles", DEFAULT_MAX_CYCLES)


def env_from_settings(
    settings: Mapping[str, Any], forecaster: Any | None = None, **make_env_kwargs: Any
) -> TransformedEnv:
    """The torchrl env of a ``training/marl.py`` run's settings (its ``Args`` as a dict, as a
    policy file stores them): ``env``, ``task``, ``forecasts``, ``checkpoint``, ``streaming``,
    ``num_agents``, ``max_cycles``, ``num_neighbors`` and ``reward_*``; missing keys take the
    defaults of runs from before they existed. ``forecaster``: use this one instead of making
    the settings' one; ``make_env_kwargs`` go to :func:`hpnet_marl.make_env`: its ``num_envs``,
    or the environment's config (e.g. ``render_mode``)."""
    name, task = settings_env(settings), settings.get("task", "default")
    if forecaster is None:
        forecaster = make_forecaster(
            settings.get("forecasts", "off"), settings.get("checkpoint"), name
        )
    reward = task_reward(task, **{k: settings.get(f"reward_{k}") for k in REWARD_TERMS})
    config = task_config(
        task,
        name,
        num_agents=settings.get("num_agents", 4),
        max_cycles=task_steps(task, settings.get("max_cycles")),
        reward=reward,
        **make_env_kwargs,
    )
    return make_env(
        name,
        forecaster,
        num_neighbors=settings.get("num_neighbors", 4),
        streaming=settings.get("streaming", True),
        **config,
    )
