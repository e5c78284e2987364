"""Episodes drawn with their forecasts, as GIFs.

::

    python -m hpnet_marl.render --env intersection_v0 --forecasts hpnet --steps 200 \
        --out episode.gif
    python -m hpnet_marl.render --policy runs/marl/marl_hpnet_seed0.pt --steps 200 \
        --out trained.gif

Each frame is the environment's own drawing (``render_mode="rgb_array"``, :mod:`envs.drawing`:
lanes grey, background vehicles blue, controlled agents red) with, drawn through its overlay hook
(``DrivingEnv.overlay(axes, env)``, map metres):

- every vehicle's ``K`` joint modes over the forecast horizon (the forecast the agents observe
  at that frame), one colour per mode, each mode's lines more opaque the more probable it is
  (alpha from 0.1 for probability 0 to 0.9 for the most probable mode; the oracle's one mode
  is drawn alone), a dot at each mode's end, and the modes' probabilities in the top left
  corner;
- the live controlled agents ringed in yellow with their name;
- a collision of a controlled agent marked with a red cross where it happened, kept for 2 s.

The agents are driven by the policy of ``--policy`` (a ``training/marl.py`` policy file: its
environment, task and forecasts are the file's; the mean action, no sampling), or else by
:func:`envs.lane_keeping.lane_keeping_policy`. Episodes restart when every agent is done.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib import colormaps
from matplotlib.collections import LineCollection
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from envs.lane_keeping import lane_keeping_policy
from hpnet_marl.policy_file import PolicyFileError, load_policy
from hpnet_marl.tasks import FORECASTS, TASKS, env_from_settings
from hpnet_marl.torchrl_env import ENVIRONMENTS
from hpnet_marl.transform import ForecastObservation
from hpnet_marl.unwrap import pettingzoo_env

GROUP = "agents"
MARK_FRAMES = 20
"""Frames a collision mark stays (2 s)."""


DEFAULT_ENV = "intersection_v0"
"""The environment drawn when neither ``--env`` nor a ``--policy`` file names one."""


def forecast_transform(env: Any) -> ForecastObservation | None:
    """The :class:`ForecastObservation` of a :func:`hpnet_marl.make_env` env (None: no
    forecasts)."""
    transform = getattr(env, "transform", None)
    parts = list(transform) if hasattr(transform, "__iter__") else [transform]
    return next((t for t in parts if isinstance(t, ForecastObservation)), None)


class ForecastOverlay:
    """The ``overlay(axes, env)`` hook that draws the forecasts, the agents and the collisions
    (module docstring).

    Args:
        transform: the env's forecast transform (None: no forecasts to draw).
    """

    def __init__(self, transform: ForecastObservation | None) -> None:
        self.transform = transform
        self.collisions: list[tuple[np.ndarray, int]] = []  # (position [2], frames left)

    def mark_collision(self, position: np.ndarray) -> None:
        self.collisions.append((np.asarray(position, dtype=float), MARK_FRAMES))

    def __call__(self, ax: Any, env: Any) -> None:
        forecast = None if self.transform is None else self.transform.provider.last_forecast
        if forecast is not None and forecast.trajectory.shape[1]:
            probs = forecast.probs
            top = max(float(probs.max()), 1e-9)
            colours = colormaps["tab10"]
            for k in np.argsort(probs, kind="stable"):  # the most probable drawn last, on top
                if probs[k] <= 0.0:
                    continue
                alpha = 0.1 + 0.8 * float(probs[k]) / top
                lines = forecast.trajectory[k][forecast.valid]  # [N, F, 2]
                colour = colours(int(k) % 10)
                ax.add_collection(
                    LineCollection(
                        list(lines), colors=[colour], alpha=alpha, linewidths=1.2, zorder=3
                    )
                )
                ax.scatter(
                    lines[:, -1, 0], lines[:, -1, 1], s=6, color=colour, alpha=alpha, zorder=3
                )
            for row, k in enumerate(np.argsort(-probs, kind="stable")):  # the legend
                ax.text(
                    0.01,
                    0.99 - 0.03 * row,
                    f"mode {k}: p = {probs[k]:.2f}",
                    transform=ax.transAxes,
                    fontsize=8,
                    va="top",
                    color=colours(int(k) % 10),
                )
        world = env.world
        for agent in env.agents:
            x, y = world.position[env._slot[agent]]
            ax.scatter(
                [x], [y], s=160, facecolors="none", edgecolors="gold", linewidths=2, zorder=4
            )
            ax.annotate(
                agent.removeprefix("agent_"),
                (x, y),
                xytext=(6, 6),
                textcoords="offset points",
                fontsize=7,
                zorder=5,
            )
        for position, _ in self.collisions:
            ax.scatter(
                [position[0]], [position[1]], s=220, marker="x", color="red", linewidths=3, zorder=6
            )
        self.collisions = [(p, n - 1) for p, n in self.collisions if n > 1]


def record(
    env: Any, steps: int, out: str | Path, policy: Callable | None = None, seed: int = 0
) -> int:
    """Drive ``env`` (a :func:`hpnet_marl.make_env` env with ``render_mode="rgb_array"``) for
    ``steps`` steps and write the frames, with the :class:`ForecastOverlay`, as a GIF. Returns
    the number of frames (``steps + 1``)."""
    from PIL import Image

    raw = pettingzoo_env(env).unwrapped
    overlay = ForecastOverlay(forecast_transform(env))
    raw.overlay = overlay  # the environment's drawing hook
    layout, wc = raw.config.observation, raw.config.world
    td = env.reset(seed=seed)
    frames = [raw.render()]
    names = env.base_env.group_map[GROUP]
    for _ in range(steps):
        td = _act(td, policy, layout, wc)
        before = {a: raw.world.position[raw._slot[a]].copy() for a in raw.agents}
        td, next_td = env.step_and_maybe_reset(td)
        collided = td["next", GROUP, "info", "collision"].reshape(-1).tolist()
        for name, hit in zip(names, collided, strict=True):
            if hit and name in before:
                overlay.mark_collision(raw.world.position[raw._slot[name]])
        frames.append(raw.render())
        td = next_td
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in frames]
    fps = raw.metadata.get("render_fps", 10)
    images[0].save(out, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return len(frames)


def _act(td: TensorDictBase, policy: Callable | None, layout: Any, wc: Any) -> TensorDictBase:
    if policy is not None:
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            return policy(td)
    obs = td[GROUP, "observation"].numpy()
    action = lane_keeping_policy(obs, layout, max_accel=wc.max_accel, max_steer=wc.max_steer)
    td[GROUP, "action"] = torch.as_tensor(action)
    return td


def build(args: argparse.Namespace) -> tuple[Any, Callable | None]:
    """The rendering env and the policy (None: the lane keeper) of the command line.

    Raises:
        PolicyFileError: a ``--policy`` file that is missing, unreadable, or of another
            environment or forecast setting than ``--env`` / ``--forecasts`` ask for.
    """
    if args.policy is not None:
        wanted = {} if args.env is None else {"env": args.env}
        if args.forecasts is not None:
            wanted["forecasts"] = args.forecasts
        policy, env, _ = load_policy(args.policy, wanted, render_mode="rgb_array")
        return env, policy
    settings = {
        "env": args.env or DEFAULT_ENV,
        "task": args.task,
        "forecasts": args.forecasts or "off",
        "checkpoint": args.checkpoint,
        "num_agents": args.num_agents,
        "num_neighbors": args.num_neighbors,
        "max_cycles": args.max_cycles,
    }
    return env_from_settings(settings, render_mode="rgb_array"), None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m hpnet_marl.render", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument(
        "--env",
        default=None,
        choices=ENVIRONMENTS,
        help=f"the environment (default: {DEFAULT_ENV}, or the --policy file's)",
    )
    parser.add_argument(
        "--forecasts",
        choices=FORECASTS,
        default=None,
        help="forecasts drawn (default: off, or the --policy file's)",
    )
    parser.add_argument("--checkpoint", default=None, help="HPNet checkpoint (--forecasts hpnet)")
    parser.add_argument(
        "--policy",
        default=None,
        metavar="PATH",
        help="a training/marl.py policy file to drive the agents",
    )
    parser.add_argument(
        "--task",
        default="default",
        choices=list(TASKS),
        help="the task (ignored with --policy: the file's)",
    )
    parser.add_argument("--num-agents", type=int, default=4)
    parser.add_argument("--num-neighbors", type=int, default=4)
    parser.add_argument("--max-cycles", type=int, default=None)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="episode.gif")
    args = parser.parse_args(argv)
    try:
        env, policy = build(args)
    except (PolicyFileError, ValueError, FileNotFoundError) as error:
        parser.error(str(error).splitlines()[0])
    n = record(env, args.steps, args.out, policy, args.seed)
    env.close()
    print(f"wrote {n} frames to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
