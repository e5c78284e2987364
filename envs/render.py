"""Headless rendering of the driving environments (a matplotlib Agg canvas, no display or
global backend needed) and episode GIFs.

``env.render()`` with ``render_mode="rgb_array"`` returns an ``[H, W, 3]`` uint8 frame: the
vehicle lanelets in grey, background vehicles as blue boxes, controlled agents as red boxes
(a line marks each box's front). An ``overlay(axes, env)`` callable given to the environment is
called after each frame is drawn, in map metres, e.g. to draw forecasts.

Command line::

    python -m envs.render --scenario intersection --steps 100 --out episode.gif

drives the agents with :func:`lane_keeping_policy` and writes a GIF at the environments'
10 frames per second (``--scenario`` intersection, roundabout, merge, or interaction with
``--root``).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from tqdm import tqdm

from envs.sim.collision import box_corners
from envs.sim.observation import ObservationLayout
from envs.sim.world import Kind

_FIGURES: dict[int, tuple[Figure, Any]] = {}


def _figure(env: Any, size_px: int) -> tuple[Figure, Any]:
    key = id(env)
    if key not in _FIGURES:
        fig = Figure(figsize=(size_px / 100, size_px / 100), dpi=100)
        FigureCanvasAgg(fig)
        ax = fig.add_axes((0, 0, 1, 1))
        _FIGURES[key] = (fig, ax)
    return _FIGURES[key]


def close_figure(env: Any) -> None:
    """Forget the figure kept for ``env`` (no-op when it has none)."""
    _FIGURES.pop(id(env), None)


def render_frame(
    env: Any, overlay: Callable[[Any, Any], None] | None = None, size_px: int = 600
) -> np.ndarray:
    """Draw the current state of a :class:`~envs.sim.env.DrivingEnv`.

    Args:
        env: the environment.
        overlay: ``overlay(axes, env)`` drawing extra things in map metres.
        size_px: frame width and height in pixels.

    Returns:
        ``[size_px, size_px, 3]`` uint8 RGB.
    """
    fig, ax = _figure(env, size_px)
    ax.clear()
    ax.set_axis_off()
    ax.set_facecolor("white")
    graph = env.scenario.lane_graph
    ids = graph.vehicle_ids if graph.vehicle_ids is not None else tuple(graph.lanelets)
    polys = [
        np.concatenate([graph.lanelets[i].left_bound, graph.lanelets[i].right_bound[::-1]])
        for i in ids
    ]
    ax.add_collection(
        PolyCollection(polys, facecolors="#d9d9d9", edgecolors="#bdbdbd", linewidths=0.5)
    )
    w = env.world
    act = np.flatnonzero(w.active)
    corners = box_corners(w.position[act], w.heading[act], w.length[act], w.width[act])
    controlled = w.kind[act] == Kind.CONTROLLED
    colours = np.where(controlled[:, None], [[0.85, 0.15, 0.15]], [[0.2, 0.4, 0.75]])
    ax.add_collection(
        PolyCollection(list(corners), facecolors=colours, edgecolors="black", linewidths=0.4)
    )
    ax.add_collection(LineCollection(list(corners[:, [0, 3]]), colors="white", linewidths=1.0))
    allpts = np.concatenate(polys)
    lo, hi = allpts.min(0), allpts.max(0)
    centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) + 2.0
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    if overlay is not None:
        overlay(ax, env)
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def lane_keeping_policy(
    obs: np.ndarray,
    layout: ObservationLayout,
    speed: float = 8.0,
    max_accel: float = 4.0,
    max_steer: float = 0.6,
    horizon: float = 2.0,
    clearance: float = 5.0,
) -> np.ndarray:
    """A simple scripted driver for demos and benchmarks: pure pursuit on the observed lane
    point 8 m ahead, a proportional speed controller, and full braking when a neighbour,
    extrapolated at constant velocity over ``horizon`` seconds, comes within ``clearance``
    metres of where the agent will be (if it is not behind the agent).

    Args:
        obs: ``[C, size]`` observations.
        layout: their layout.
        speed: target speed, m/s.
        max_accel, max_steer: action bounds.
        horizon: seconds of look-ahead.  clearance: metres.

    Returns:
        ``[C, 2]`` float32 actions.
    """
    f = layout.split(obs)
    target = f["lane_points"][:, min(3, layout.num_lane_points - 1)]  # about 8 m ahead
    dist2 = np.maximum((target**2).sum(-1), 1e-6)
    steer = np.arctan(2.0 * target[:, 1] / dist2 * f["length"])
    t = np.arange(1, round(horizon / 0.1) + 1)[None, None, :] * 0.1  # [1, 1, H] seconds
    ego_x = f["speed"][:, None, None] * t  # straight ahead in the ego frame
    nx = f["neighbours_x"][..., None] + f["neighbours_vx"][..., None] * t
    ny = f["neighbours_y"][..., None] + f["neighbours_vy"][..., None] * t
    close = ((nx - ego_x) ** 2 + ny**2 < clearance**2) & (nx > ego_x - 1.0)
    danger = (close & (f["neighbours_valid"][..., None] > 0)).any(axis=(1, 2))
    accel = np.where(danger, -max_accel, speed - f["speed"])
    return np.stack(
        [np.clip(accel, -max_accel, max_accel), np.clip(steer, -max_steer, max_steer)], -1
    ).astype(np.float32)


def make_env(scenario: str, root: str | None) -> Any:
    """A rendering environment for the command line."""
    if scenario == "interaction":
        from envs import interaction_v0

        return interaction_v0.parallel_env(root=root, render_mode="rgb_array")
    import importlib

    module = importlib.import_module(f"envs.{scenario}_v0")
    return module.parallel_env(render_mode="rgb_array")


def record_gif(env: Any, steps: int, out: str | Path, seed: int = 0) -> int:
    """Run ``env`` for up to ``steps`` steps with :func:`lane_keeping_policy`, resetting when
    every agent is done, and write the frames as a GIF. Returns the number of frames."""
    from PIL import Image

    obs, _ = env.reset(seed=seed)
    layout = env.config.observation
    wc = env.config.world
    frames = [env.render()]
    for _ in tqdm(range(steps), desc="render", unit="step"):
        if not env.agents:
            obs, _ = env.reset()
        agents = list(env.agents)
        act = lane_keeping_policy(
            np.stack([obs[a] for a in agents]),
            layout,
            max_accel=wc.max_accel,
            max_steer=wc.max_steer,
        )
        obs, *_ = env.step(dict(zip(agents, act, strict=True)))
        frames.append(env.render())
    images = [Image.fromarray(f) for f in frames]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fps = env.metadata.get("render_fps", 10)
    images[0].save(out, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return len(frames)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--scenario",
        default="intersection",
        choices=["intersection", "roundabout", "merge", "interaction"],
    )
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--out", default="episode.gif")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--root", default=None, help="INTERACTION root (scenario interaction)")
    args = parser.parse_args(argv)
    env = make_env(args.scenario, args.root)
    n = record_gif(env, args.steps, args.out, args.seed)
    print(f"wrote {n} frames to {args.out}")


if __name__ == "__main__":
    main()
