"""Speed of the driving environments: agent-steps per second, no rendering.

::

    python benchmarks/envs.py [--seconds 10] [--agents 8] [--background 20]

For each procedural environment (and ``interaction_v0`` when ``$HPNET_INTERACTION_ROOT`` is
set) it runs ``--agents`` controlled agents among ``--background`` background vehicles, driven
by :func:`envs.lane_keeping.lane_keeping_policy` (so they live longer than with random
actions), and times ``env.step`` and the resets that episodes need; the policy is not timed.
Agents leave when they crash, go off-road or arrive, so the live agents per step are printed
too. An agent-step is one agent acting once (0.1 s of simulated time here). With highway-env
installed (the ``bench`` extra), it measures ``intersection-multi-agent-v1`` in the same run (4
controlled vehicles, continuous actions, policy frequency 5, i.e. 0.2 s per agent-step, at its
default simulation frequency of 15 Hz) and prints the ratio of agent-steps per second.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

# Run as a file, this script's folder comes first on sys.path, and benchmarks/envs.py would
# stand in for the envs package: drop the folder from the path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
from envs.lane_keeping import lane_keeping_policy


def bench_env(env, seconds: float, seed: int = 0) -> dict[str, float]:
    """Run ``env`` for about ``seconds`` of timed stepping (``env.step`` and resets).

    Returns:
        ``agent_steps_s`` (wall clock), ``cpu_agent_steps_s`` (this process's CPU time, which
        other processes on the machine do not inflate), ``steps_s``, ``agents`` (mean live
        agents per step), ``vehicles`` (mean vehicles on the map), ``agent_steps``.
    """
    layout, wc = env.config.observation, env.config.world
    wall = cpu = 0.0

    def timed(fn, *args):
        nonlocal wall, cpu
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn(*args)
        wall += time.perf_counter() - w0
        cpu += time.process_time() - c0
        return out

    obs, _ = timed(env.reset, seed)
    agent_steps = vehicles = steps = 0
    while wall < seconds:
        if not env.agents:
            obs, _ = timed(env.reset)
        agents = list(env.agents)
        act = lane_keeping_policy(
            np.stack([obs[a] for a in agents]),
            layout,
            max_accel=wc.max_accel,
            max_steer=wc.max_steer,
        )
        obs, *_ = timed(env.step, dict(zip(agents, act, strict=True)))
        agent_steps += len(agents)
        vehicles += int(env.world.active.sum())
        steps += 1
    return {
        "agent_steps_s": agent_steps / wall,
        "cpu_agent_steps_s": agent_steps / cpu,
        "steps_s": steps / wall,
        "agents": agent_steps / steps,
        "vehicles": vehicles / steps,
        "agent_steps": agent_steps,
    }


def bench_highway(seconds: float, agents: int = 4) -> float | None:
    """Agent-steps per second of highway-env's ``intersection-multi-agent-v1``, or None when
    highway-env is not installed."""
    try:
        import gymnasium as gym
        import highway_env  # noqa: F401
    except ImportError:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(
            "intersection-multi-agent-v1",
            config={
                "controlled_vehicles": agents,
                "policy_frequency": 5,
                "action": {
                    "type": "MultiAgentAction",
                    "action_config": {"type": "ContinuousAction"},
                },
            },
        )
        env.reset(seed=0)
        timed, agent_steps = 0.0, 0
        while timed < seconds:
            action = tuple(env.action_space.sample())
            t0 = time.perf_counter()
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
            timed += time.perf_counter() - t0
            agent_steps += agents
    return agent_steps / timed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="timed seconds per env")
    parser.add_argument("--agents", type=int, default=8)
    parser.add_argument("--background", type=int, default=20)
    args = parser.parse_args()
    from envs import intersection_v0, merge_v0, roundabout_v0

    results = {}
    for module in (intersection_v0, roundabout_v0, merge_v0):
        base = module.parallel_env.config_class().traffic  # the module's own speeds and starts
        traffic = dataclasses.replace(base, background_vehicles=args.background)
        env = module.parallel_env(num_agents=args.agents, traffic=traffic, max_cycles=300)
        results[module.metadata["name"]] = bench_env(env, args.seconds)
    root = os.environ.get("HPNET_INTERACTION_ROOT")
    if root:
        from envs import interaction_v0

        for background in ("log", "idm"):
            env = interaction_v0.parallel_env(
                root=root, num_agents=args.agents, background=background
            )
            results[f"interaction_v0 ({background})"] = bench_env(env, args.seconds)
    highway = bench_highway(args.seconds)
    load = os.getloadavg()
    print(
        f"{os.cpu_count()} CPUs, load average {load[0]:.1f} (1 min), {load[1]:.1f} (5 min): "
        "other processes share the CPUs; ratios are measured in the same run"
    )
    head = (
        f"{'environment':<24} {'agent-steps/s':>13} {'(cpu time)':>10} {'steps/s':>8} "
        f"{'agents':>6} {'vehicles':>8}"
    )
    print(head + ("  x highway-env" if highway else ""))
    for name, r in results.items():
        ratio = f"  {r['agent_steps_s'] / highway:>12.0f}x" if highway else ""
        print(
            f"{name:<24} {r['agent_steps_s']:>13.0f} {r['cpu_agent_steps_s']:>10.0f} "
            f"{r['steps_s']:>8.0f} {r['agents']:>6.1f} {r['vehicles']:>8.1f}{ratio}"
        )
    if highway:
        print(
            f"{'highway-env intersection-multi-agent-v1 (4 agents)':<26} {highway:.1f} "
            f"agent-steps/s"
        )
    else:
        print("highway-env not installed (pip install -e '.[bench]'): no baseline measured")


if __name__ == "__main__":
    main()
