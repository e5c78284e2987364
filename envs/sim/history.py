"""A bounded ring buffer of the world's last frames, and the Scene built from it."""

from __future__ import annotations

import numpy as np

from envs.angles import wrap_angle
from envs.lanegraph import LaneGraph
from envs.scene import DT, Agents, AgentType, Scene
from envs.sim.world import World


class History:
    """The last ``frames`` states of every slot of a :class:`World`.

    Memory is ``O(frames * capacity)`` however long an episode runs.

    Args:
        capacity: the world's slot count ``V``.
        frames: ``H``, frames kept.
    """

    def __init__(self, capacity: int, frames: int) -> None:
        self.frames = frames
        self.position = np.zeros((frames, capacity, 2))
        self.velocity = np.zeros((frames, capacity, 2))
        self.heading = np.zeros((frames, capacity))
        self.track_id = np.full((frames, capacity), -1, dtype=np.int64)
        self.frame_id = np.full(frames, -1, dtype=np.int64)
        self.count = 0

    def record(self, world: World) -> None:
        """Store the world's current state as the newest frame."""
        k = self.count % self.frames
        self.position[k] = world.position
        self.velocity[k] = world.velocity
        self.heading[k] = world.heading
        self.track_id[k] = world.track_id  # -1 in every free slot (World.add / remove keep it)
        self.frame_id[k] = world.frame
        self.count += 1

    def scene(self, world: World, lane_graph: LaneGraph, num_frames: int, scenario: str) -> Scene:
        """The last ``num_frames`` frames of every vehicle active now, as a :class:`Scene`.

        Agents are ordered by slot; frames before a vehicle appeared (or before the episode
        began) are invalid and zero. ``predict`` is True for all, ``interest`` False.

        Raises:
            ValueError: ``num_frames`` is not in ``1 .. frames``.
        """
        if not 1 <= num_frames <= self.frames:
            raise ValueError(f"num_frames must be in 1..{self.frames}, got {num_frames}")
        slots = np.flatnonzero(world.active)
        ids = world.track_id[slots]
        newest = self.count - 1
        ring = (np.arange(newest - num_frames + 1, newest + 1)) % self.frames  # [T]
        have = np.arange(newest - num_frames + 1, newest + 1) >= 0
        valid = (self.track_id[ring][:, slots] == ids[None, :]) & have[:, None]  # [T, N]
        valid = valid.T
        pos = np.where(valid[..., None], self.position[ring][:, slots].transpose(1, 0, 2), 0.0)
        vel = np.where(valid[..., None], self.velocity[ring][:, slots].transpose(1, 0, 2), 0.0)
        # (-pi, pi], the Scene's range: the mirror image of wrap_angle's
        hdg = np.where(valid, -wrap_angle(-self.heading[ring][:, slots].T), 0.0)
        frame_ids = self.frame_id[newest % self.frames] - np.arange(num_frames - 1, -1, -1)
        n = len(slots)
        agents = Agents(
            track_ids=tuple(str(t) for t in ids),
            agent_type=np.full(n, AgentType.CAR, dtype=np.int8),
            position=pos,
            velocity=vel,
            heading=hdg,
            valid=valid,
            length=world.length[slots].copy(),
            width=world.width[slots].copy(),
            predict=np.ones(n, dtype=bool),
            interest=np.zeros(n, dtype=bool),
        )
        return Scene(
            scenario=scenario,
            lane_graph=lane_graph,
            agents=agents,
            frame_ids=frame_ids.astype(np.int64),
            dt=DT,
        )
