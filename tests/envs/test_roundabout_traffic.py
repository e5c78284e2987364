"""roundabout_v0's background traffic flows: its entries merge into the ring and the ring's
curve speed is read at the ring's radius (both slowed the traffic to a crawl before)."""

from __future__ import annotations

import numpy as np

from envs import roundabout_v0
from envs.builders import procedural_map_data
from envs.lane_keeping import lane_keeping_policy
from envs.sim.world import Kind


def test_every_conflict_on_the_roundabout_is_a_merge() -> None:
    conflicts = procedural_map_data("roundabout").conflicts
    kinds = conflicts[..., 2][np.isfinite(conflicts[..., 0])]
    assert len(kinds) > 100 and (kinds == 1.0).all()


def test_the_ring_s_curve_speed_is_read_at_its_radius() -> None:
    # the outer radius is 20 m, the lane 3.5 m wide: the centre line's radius is 18.25 m, and
    # sqrt(2.5 m/s^2 * 18.25 m) = 6.75 m/s is its speed limit at the paths' lateral accel
    paths = procedural_map_data("roundabout").paths
    on_ring = []
    for r in range(paths.num_paths):
        real = slice(0, paths.num_points[r])
        radius = np.linalg.norm(paths.points[r, real], axis=-1)
        on_ring.append(paths.curvature_speed[r, real][np.abs(radius - 18.25) < 0.3])
    limit = np.concatenate(on_ring)
    # 6.24 m/s (the entries' and exits' tighter curves come within the 20 m read ahead);
    # 3.72 m/s when a vertex every 2 m read as a kink
    assert np.median(limit) > 6.0


def test_background_traffic_keeps_moving_beside_one_lane_keeper() -> None:
    # 12 background vehicles at desired 6-11 m/s: 4.4 m/s on average over these 600 steps
    # (3.2 before the two fixes), below the desired speeds for the curves (about 6.2 m/s on
    # the ring, 4.3 in the entries) and the queues at the entries
    env = roundabout_v0.parallel_env(num_agents=1, max_cycles=300)
    speeds = []
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        for _ in range(200):
            if not env.agents:
                break
            agents = list(env.agents)
            act = lane_keeping_policy(
                np.stack([obs[a] for a in agents]), env.config.observation, plan="route"
            )
            obs, *_ = env.step(dict(zip(agents, act, strict=True)))
            world = env.world
            slots = world.active_slots()
            speeds.append(world.speed[slots[world.kind[slots] == Kind.IDM]].mean())
    assert np.mean(speeds) > 4.0
