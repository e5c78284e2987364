"""Speed of the driving environments: agent-steps per second, no rendering.

::

    python benchmarks/envs.py [--seconds 10] [--agents 8] [--background 20]

For each procedural environment (and ``interaction_v0`` when ``$HPNET_INTERACTION_ROOT`` is
set) it runs ``--agents`` controlled agents among ``--background`` background vehicles, driven
by :func:`envs.render.lane_keeping_policy` (so they live long), and times ``env.step`` and the
resets that episodes need; the policy is not timed. An agent-step is one agent acting once
(0.1 s of simulated time here). With highway-env installed (the ``bench`` extra), it measures
``intersection-multi-agent-v1`` in the same run (4 controlled vehicles, continuous actions,
policy frequency 5, i.e. 0.2 s per agent-step, its default simulation frequency 15 Hz) and
prints the ratio of agent-steps per second.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

# Run as a script, this file's folder comes first on sys.path and its name would hide the
# ``envs`` package: drop the folder.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from envs.render import lane_keeping_policy  # noqa: E402
from envs.sim.traffic import TrafficConfig  # noqa: E402


def bench_env(env, seconds: float, seed: int = 0) -> tuple[float, int, float]:
    """Run ``env`` for about ``seconds`` of timed stepping.

    Returns:
        ``(agent-steps per second, agent-steps, mean vehicles on the map)``.
    """
    layout, wc = env.config.observation, env.config.world
    timed = 0.0
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=seed)
    timed += time.perf_counter() - t0
    agent_steps, vehicles, steps = 0, 0, 0
    while timed < seconds:
        if not env.agents:
            t0 = time.perf_counter()
            obs, _ = env.reset()
            timed += time.perf_counter() - t0
        agents = list(env.agents)
        act = lane_keeping_policy(np.stack([obs[a] for a in agents]), layout,
                                  max_accel=wc.max_accel, max_steer=wc.max_steer)
        actions = dict(zip(agents, act, strict=True))
        t0 = time.perf_counter()
        obs, *_ = env.step(actions)
        timed += time.perf_counter() - t0
        agent_steps += len(agents)
        vehicles += int(env.world.active.sum())
        steps += 1
    return agent_steps / timed, agent_steps, vehicles / max(steps, 1)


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
        env = gym.make("intersection-multi-agent-v1", config={
            "controlled_vehicles": agents, "policy_frequency": 5,
            "action": {"type": "MultiAgentAction",
                       "action_config": {"type": "ContinuousAction"}},
        })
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
        base = module.raw_env().config.traffic
        traffic = TrafficConfig(background_vehicles=args.background,
                                desired_speed=base.desired_speed, agent_speed=base.agent_speed)
        env = module.parallel_env(num_agents=args.agents, traffic=traffic, max_cycles=300)
        results[module.metadata["name"]] = bench_env(env, args.seconds)
    root = os.environ.get("HPNET_INTERACTION_ROOT")
    if root:
        from envs import interaction_v0

        for background in ("log", "idm"):
            env = interaction_v0.parallel_env(root=root, num_agents=args.agents,
                                              background=background)
            results[f"interaction_v0 ({background})"] = bench_env(env, args.seconds)
    highway = bench_highway(args.seconds)
    load = os.getloadavg()
    print(f"{os.cpu_count()} CPUs, load average {load[0]:.1f} (1 min), {load[1]:.1f} (5 min): "
          "other processes share the CPUs; ratios are measured in the same run")
    print(f"{'environment':<26} {'agent-steps/s':>14} {'agent-steps':>12} {'vehicles':>9}"
          f"{'  x highway-env' if highway else ''}")
    for name, (rate, n, veh) in results.items():
        ratio = f"  {rate / highway:>12.0f}x" if highway else ""
        print(f"{name:<26} {rate:>14.0f} {n:>12d} {veh:>9.1f}{ratio}")
    if highway:
        print(f"{'highway-env intersection-multi-agent-v1 (4 agents)':<26} {highway:.1f} "
              f"agent-steps/s")
    else:
        print("highway-env not installed (pip install -e '.[bench]'): no baseline measured")


if __name__ == "__main__":
    main()
