"""Environment steps per second of ``intersection_v0`` with forecast observations.

    python benchmarks/forecast_env.py --agents 8 --steps 200 --threads 1
    python benchmarks/forecast_env.py --agents 4 --steps 100 --num-envs 8

Four settings of the torchrl env of :func:`hpnet_marl.torchrl_env.make_env`, run one after the
other with the same seed and random actions (episodes restart when every agent is done):
no forecasts, constant-velocity forecasts, HPNet streaming (one frame of model work per step)
and HPNet recomputing its 10-frame window at every step. HPNet is the packaged default
checkpoint (``--checkpoint`` names another: a shipped one, or a file) when it exists, else a
randomly initialised model of ``configs/model/small.yaml``
(the speed does not depend on the weights). A step's time is that of ``step_and_maybe_reset``
(the forecasts come with the step); drawing the random actions (``rand_action``, standing in for
a policy) is timed apart and printed beside it, with the steps/s it would leave. Prints steps/s,
ms/step, the mean number of vehicles in the scene (counted outside the timing), and each
setting's speed as a ratio of the no-forecast baseline.

With ``--num-envs N`` a second table follows: ``N`` environments side by side
(:func:`hpnet_marl.torchrl_env.make_batched_env`, one forecaster call a step for all of them)
with no forecasts, constant velocity, HPNet streaming and the oracle, ``--steps`` batched steps
each (``N`` frames a step), the same seeded random actions in every setting: frames per second
(actions drawn outside the timing, as above), the process's CPU milliseconds per frame (steadier
than wall time on a machine shared with other jobs), and each setting's wall and CPU time as a
ratio of the no-forecast one's. The process keeps freed memory for reuse
(:func:`prediction.allocator.keep_freed_memory`, as ``training/marl.py`` does); ``--malloc
default`` measures with glibc's own thresholds.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch
from tqdm import tqdm

# Run as a file, this script's folder comes first on sys.path, and benchmarks/envs.py would
# stand in for the envs package: drop the folder from the path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
from hpnet_marl.checkpoint import DEFAULT_CHECKPOINT, SHIPPED_CHECKPOINTS
from hpnet_marl.forecaster import ConstantVelocityForecaster, HPNetForecaster
from hpnet_marl.oracle import OracleForecaster
from hpnet_marl.torchrl_env import make_batched_env, make_env
from hpnet_marl.unwrap import pettingzoo_env
from prediction import HPNet, HPNetConfig
from prediction.allocator import keep_freed_memory

ROOT = Path(__file__).resolve().parents[1]


def hpnet_forecaster(checkpoint: str | None) -> tuple[HPNetForecaster, str]:
    """The forecaster of ``checkpoint`` (a shipped checkpoint's name or a file), else the
    procedural default when it exists, else random weights of the small config."""
    if checkpoint in SHIPPED_CHECKPOINTS:
        return HPNetForecaster.pretrained(checkpoint), f"shipped checkpoint {checkpoint!r}"
    if checkpoint is not None:
        return HPNetForecaster.from_checkpoint(checkpoint), f"checkpoint {checkpoint}"
    if DEFAULT_CHECKPOINT.is_file():
        return HPNetForecaster.default(), f"default checkpoint {DEFAULT_CHECKPOINT.name}"
    config = HPNetConfig.from_yaml(ROOT / "configs" / "model" / "small.yaml")
    return HPNetForecaster(HPNet(config)), "random weights, configs/model/small.yaml"


def measure(name: str, forecaster, streaming: bool, args: argparse.Namespace) -> float:
    """Seconds per environment step (``step_and_maybe_reset``, forecasts included) over
    ``args.steps`` steps after ``args.warmup``; prints them with the time of drawing the random
    actions (``rand_action``, the stand-in for a policy), which is not counted."""
    env = make_env("intersection_v0", forecaster, streaming=streaming, num_agents=args.agents)
    env.set_seed(args.seed)
    torch.manual_seed(args.seed)  # rand_action draws from torch's generator: the same actions
    td = env.reset()
    vehicles = 0
    raw = pettingzoo_env(env).unwrapped
    for _ in range(args.warmup):
        _, td = env.step_and_maybe_reset(env.rand_action(td))
    stepping = acting = 0.0
    for _ in tqdm(range(args.steps), desc=name, leave=False):
        start = time.perf_counter()
        td = env.rand_action(td)
        drawn = time.perf_counter()
        _, td = env.step_and_maybe_reset(td)
        stepping += time.perf_counter() - drawn
        acting += drawn - start
        vehicles += len(raw.vehicle_states()["track_id"])  # counted outside the timing
    seconds = stepping / args.steps
    env.close()
    print(
        f"{name:<22} {1.0 / seconds:8.1f} steps/s  {1000 * seconds:8.1f} ms/step  "
        f"{vehicles / args.steps:5.1f} vehicles  (+{1000 * acting / args.steps:.2f} ms/step "
        f"drawing random actions: {args.steps / (stepping + acting):.1f} steps/s with it)"
    )
    return seconds


def measure_batched(name: str, forecaster, args: argparse.Namespace) -> tuple[float, float]:
    """Wall and CPU (this process) seconds per batched step (``step_and_maybe_reset`` of
    ``args.num_envs`` environments, forecasts included, actions drawn outside the timing) over
    ``args.steps`` steps after ``args.warmup``; prints frames/s and CPU ms per frame."""
    env = make_batched_env(
        "intersection_v0", forecaster, num_envs=args.num_envs, num_agents=args.agents
    )
    env.set_seed(args.seed)
    torch.manual_seed(args.seed)
    td = env.reset()
    for _ in range(args.warmup):
        _, td = env.step_and_maybe_reset(env.rand_action(td))
    stepping = cpu = 0.0
    for _ in tqdm(range(args.steps), desc=name, leave=False):
        td = env.rand_action(td)
        start, start_cpu = time.perf_counter(), time.process_time()
        _, td = env.step_and_maybe_reset(td)
        stepping += time.perf_counter() - start
        cpu += time.process_time() - start_cpu
    seconds, cpu_seconds = stepping / args.steps, cpu / args.steps
    env.close()
    print(
        f"{name:<22} {args.num_envs / seconds:8.1f} frames/s  {1000 * seconds:8.1f} ms per step "
        f"of {args.num_envs} envs  {1000 * cpu_seconds / args.num_envs:6.2f} CPU ms/frame"
    )
    return seconds, cpu_seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=8)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--num-envs",
        type=int,
        default=None,
        help="also time this many environments side by side (off, cv, hpnet, oracle)",
    )
    parser.add_argument(
        "--checkpoint",
        default=None,
        help=f"a shipped checkpoint ({', '.join(sorted(SHIPPED_CHECKPOINTS))}) "
        "or a checkpoint file; default: the procedural one",
    )
    parser.add_argument(
        "--malloc",
        choices=["keep", "default"],
        default="keep",
        help="keep: glibc keeps freed memory for reuse (prediction.allocator, as training/marl.py "
        "does); default: glibc's own thresholds",
    )
    args = parser.parse_args()
    kept = args.malloc == "keep" and keep_freed_memory()
    torch.set_num_threads(args.threads)
    hpnet, source = hpnet_forecaster(args.checkpoint)
    print(
        f"intersection_v0, {args.agents} agents, {args.steps} steps, {args.threads} thread(s), "
        f"malloc {'keeps freed memory' if kept else 'defaults'}; "
        f"HPNet: {source}"
    )
    settings = [
        ("no forecasts", None, True),
        ("constant velocity", ConstantVelocityForecaster(), True),
        ("HPNet streaming", hpnet, True),
        ("HPNet window (10)", hpnet, False),
    ]
    times = {name: measure(name, f, streaming, args) for name, f, streaming in settings}
    base = times["no forecasts"]
    print(
        "speed relative to no forecasts: "
        + ", ".join(f"{name} {base / t:.3f}" for name, t in times.items())
    )
    print(
        f"HPNet streaming is {times['HPNet window (10)'] / times['HPNet streaming']:.2f}x "
        "the speed of recomputing the window"
    )
    if args.num_envs is None:
        return
    print(
        f"{args.num_envs} environments side by side (make_batched_env), {args.steps} steps "
        f"({args.num_envs * args.steps} frames) each"
    )
    batched = [
        ("off", None),
        ("cv", ConstantVelocityForecaster()),
        ("hpnet", hpnet),
        ("oracle", OracleForecaster()),
    ]
    times = {name: measure_batched(name, f, args) for name, f in batched}
    (wall_off, cpu_off) = times["off"]
    print(
        "wall time relative to off: "
        + ", ".join(f"{name} {wall / wall_off:.2f}" for name, (wall, _) in times.items())
    )
    print(
        "CPU time relative to off: "
        + ", ".join(f"{name} {cpu / cpu_off:.2f}" for name, (_, cpu) in times.items())
    )


if __name__ == "__main__":
    main()
