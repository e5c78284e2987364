"""envs.lane_keeping: the scripted driver's look-ahead keeps it on the road through the turns."""

from __future__ import annotations

import numpy as np
import pytest

from envs import intersection_v0
from envs.lane_keeping import LOOK_AHEAD, lane_keeping_policy
from envs.sim.observation import ObservationLayout
from envs.sim.traffic import TrafficConfig


def _offroad_endings(look_ahead: float, episodes: int = 6) -> tuple[int, int]:
    """(agent-episodes that left the road, agent-episodes) of the lane keeper alone on an empty
    ``intersection_v0`` (4 agents a time, no traffic to brake for, 8 m/s wanted)."""
    env = intersection_v0.parallel_env(
        num_agents=4, traffic=TrafficConfig(background_vehicles=0), max_cycles=250
    )
    offroad = ended = 0
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        while env.agents:
            agents = list(env.agents)
            stacked = np.stack([obs[a] for a in agents])
            act = lane_keeping_policy(
                stacked, env.config.observation, plan="route", look_ahead=look_ahead
            )
            obs, _, term, trunc, info = env.step(dict(zip(agents, act, strict=True)))
            for a in agents:
                if term[a] or trunc[a]:
                    ended += 1
                    offroad += info[a]["offroad"]
    return offroad, ended


def test_steering_6_m_ahead_takes_the_turns_that_8_m_cut() -> None:
    cut, ended = _offroad_endings(8.0)
    kept, ended_again = _offroad_endings(LOOK_AHEAD)
    assert LOOK_AHEAD == 6.0 and ended == ended_again == 24
    assert cut >= 2  # the old look-ahead leaves the road in the right turns
    assert kept == 0


@pytest.mark.parametrize("look_ahead", [0.0, -1.0, 20.5])
def test_a_look_ahead_beyond_the_observed_lane_points_is_refused(look_ahead: float) -> None:
    layout = ObservationLayout()
    obs = np.zeros((1, layout.size), dtype=np.float32)
    with pytest.raises(ValueError, match=r"look_ahead must be in \(0, 20\] metres"):
        lane_keeping_policy(obs, layout, look_ahead=look_ahead)
