"""Render an episode of a driving environment as a GIF, headless.

Drawing is :mod:`envs.drawing`'s, the driver :mod:`envs.lane_keeping`'s::

    python -m envs.render --scenario intersection --steps 100 --out episode.gif

drives the agents with :func:`~envs.lane_keeping.lane_keeping_policy` and writes a GIF at the
environments' 10 frames per second. ``--scenario`` is a short name of
:data:`envs.registry.ENVIRONMENTS`: intersection, roundabout, merge, or interaction (with
``--root``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from envs.lane_keeping import lane_keeping_policy
from envs.registry import ENVIRONMENTS, by_short_name
from envs.sim.env import DrivingEnv


def rendering_env(scenario: str, root: str | None = None) -> DrivingEnv:
    """The ``rgb_array`` environment of short name ``scenario`` (``root``: the INTERACTION
    folder of ``interaction``, default ``$HPNET_INTERACTION_ROOT``)."""
    entry = by_short_name(scenario)
    config = {} if entry.procedural else {"root": root}
    return entry.module().parallel_env(render_mode="rgb_array", **config)


def record_gif(env: DrivingEnv, steps: int, out: str | Path, seed: int = 0) -> int:
    """Run ``env`` for up to ``steps`` steps with :func:`lane_keeping_policy`, resetting when
    every agent is done, and write the frames as a GIF. Returns the number of frames."""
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
        choices=[entry.short_name for entry in ENVIRONMENTS.values()],
    )
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--out", default="episode.gif")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--root", default=None, help="INTERACTION root (scenario interaction)")
    args = parser.parse_args(argv)
    env = rendering_env(args.scenario, args.root)
    n = record_gif(env, args.steps, args.out, args.seed)
    print(f"wrote {n} frames to {args.out}")


if __name__ == "__main__":
    main()
