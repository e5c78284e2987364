"""How close the streamed forecasts are to what the background traffic really does, on a task.

On ``intersection_v0`` with a task's config (default: the crossing task), the controlled agents
drive by the oracle's own rule (:func:`hpnet_marl.oracle.route_following_actions`), so the
oracle's forecast of every background vehicle is its exact future. At every frame after a
10-frame warm-up, HPNet's stream (the shipped checkpoint for the environment) and the
constant-velocity stream forecast the scene, and each background vehicle's forecast is scored
against the oracle's: minFDE (best mode's error at the last of the ``F`` frames, metres), minADE
(best mode's mean error), the most probable mode's FDE and the modes' spread at the last frame
(mean distance of the mode endpoints from their mean, metres). Run::

    OMP_NUM_THREADS=1 python benchmarks/forecast_accuracy.py [--episodes 3] [--steps 120]
        [--checkpoint PATH]

``--checkpoint`` scores another HPNet checkpoint (a file from ``training/joint.py`` or
``training/export.py``, or a shipped name) in place of the shipped one.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

# Run as a file, this script's folder comes first on sys.path, and benchmarks/envs.py would
# stand in for the envs package: drop the folder from the path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
from envs import intersection_v0
from hpnet_marl.forecaster import ConstantVelocityForecaster
from hpnet_marl.oracle import OracleForecaster, route_following_actions
from hpnet_marl.streams import JointForecast
from hpnet_marl.tasks import DEFAULT_REWARD, TASKS, make_forecaster, task_config, task_steps

WARMUP_FRAMES = 10
"""Frames before scoring starts (HPNet's history window fills up)."""


def score(forecast: JointForecast, truth: JointForecast, index: int, row: int) -> list[float]:
    """minFDE, minADE, most probable mode's FDE and endpoint spread (metres) of vehicle
    ``index`` of ``forecast`` against row ``row`` of the oracle's ``truth``."""
    true = truth.trajectory[0, row]  # [F, 2]
    paths = forecast.trajectory[:, index]  # [K, F, 2]
    error = np.linalg.norm(paths - true[None], axis=-1)  # [K, F]
    ends = paths[:, -1]
    spread = np.linalg.norm(ends - ends.mean(0), axis=-1).mean()
    top = int(np.argmax(forecast.probs))
    return [error[:, -1].min(), error.mean(-1).min(), error[top, -1], spread]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="crossing", choices=sorted(TASKS))
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--steps", type=int, default=120, help="frames per episode at most")
    parser.add_argument("--num-agents", type=int, default=4)
    parser.add_argument("--seed", type=int, default=200, help="episode e is seeded seed + e")
    parser.add_argument(
        "--checkpoint",
        default=None,
        help="HPNet checkpoint file or shipped name (default: shipped)",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    forecasters = {
        "hpnet": make_forecaster("hpnet", args.checkpoint, "intersection_v0"),
        "cv": ConstantVelocityForecaster(),
    }
    scores: dict[str, list[list[float]]] = {name: [] for name in forecasters}
    for episode in range(args.episodes):
        config = task_config(
            args.task,
            "intersection_v0",
            num_agents=args.num_agents,
            max_cycles=task_steps(args.task),
        )
        config.setdefault("reward", DEFAULT_REWARD)
        env = intersection_v0.parallel_env(**config)
        env.reset(seed=args.seed + episode)
        raw = env.unwrapped
        streams = {name: forecaster.stream() for name, forecaster in forecasters.items()}
        oracle = OracleForecaster().stream()
        oracle.bind(raw)
        controlled = {raw.agent_track_id(agent) for agent in env.agents}
        for frame in range(args.steps):
            if not env.agents:
                break
            scene = raw.current_scene(num_frames=1)
            truth = oracle.step(scene)
            rows = {track: row for row, track in enumerate(truth.track_ids)}
            for name, stream in streams.items():
                forecast = stream.step(scene)
                if frame < WARMUP_FRAMES:
                    continue
                for index, track in enumerate(forecast.track_ids):
                    if track not in controlled and track in rows:
                        scores[name].append(score(forecast, truth, index, rows[track]))
            actions = route_following_actions(raw.world, raw._slots)  # [live agents, 2]
            env.step(dict(zip(env.agents, actions, strict=True)))
    for name, rows in scores.items():
        min_fde, min_ade, top_fde, spread = np.mean(rows, axis=0)
        print(
            f"{name}: {len(rows)} background vehicle-frames, minFDE {min_fde:.2f} m, "
            f"minADE {min_ade:.2f} m, most probable mode's FDE {top_fde:.2f} m, "
            f"mode spread {spread:.2f} m"
        )


if __name__ == "__main__":
    main()
