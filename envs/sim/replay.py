"""Logged traffic: the scenario of ``interaction_v0`` (a real INTERACTION map and recording).

At reset, ``num_agents`` logged vehicles present at the start frame become controlled agents
(kinematic bicycles started from their logged state); each one's route is its own logged path
from there to the end of its track, and reaching that end is its goal. The other vehicles are
either replayed from the log (``background="log"``: they appear, move and leave exactly as
recorded, whatever the agents do) or driven by IDM along their own logged paths from their
logged state (``background="idm"``: they react to the agents, follow each other and give way at
the points where their paths cross; a vehicle appearing later in the log enters at its first
logged state once that spot is clear). Vehicles that stay within 2 m of where they are over the
whole rest of their track (parked, or waiting to the end) are always replayed.
Only vehicles are simulated; pedestrians and bicycles are left out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.lanegraph import LaneGraph
from envs.sim.drivable import DrivableArea
from envs.sim.paths import PathSet, segment_lengths
from envs.sim.world import IDMParams, Kind, World, WorldConfig

MIN_PATH = 2.0
"""Metres a track must still travel to be given an IDM path (else it is replayed)."""


@dataclass(frozen=True, eq=False)
class LogData:
    """A recording as dense arrays over ``K`` vehicle tracks and ``F`` consecutive frames.

    Attributes:
        scenario: the location name.
        lane_graph: its map.
        drivable: the map's drivable raster.
        track_ids: ``[K]`` int64 (vehicle ids of INTERACTION are integers).
        first_frame: the ``frame_id`` of frame index 0.
        position: ``[K, F, 2]`` metres.  heading: ``[K, F]`` rad.  velocity: ``[K, F, 2]`` m/s.
        valid: ``[K, F]`` bool.
        length, width: ``[K]`` metres.
        last: ``[K]`` frame index of each track's last valid frame.
    """

    scenario: str
    lane_graph: LaneGraph
    drivable: DrivableArea
    track_ids: np.ndarray
    first_frame: int
    position: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    valid: np.ndarray
    length: np.ndarray
    width: np.ndarray
    last: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.valid.shape[1])


def logged_path(log: LogData, track: int, start: int) -> np.ndarray:
    """The polyline a track drives from frame index ``start`` to its last frame, ``[P, 2]``
    metres; steps shorter than 5 cm (standstill jitter) are dropped, and a path shorter than
    1 m is extended along the heading to 1 m."""
    end = int(log.last[track])
    pts = log.position[track, start : end + 1][log.valid[track, start : end + 1]]
    pts = np.concatenate([pts[:1], pts[1:][segment_lengths(pts) > 0.05]])
    if len(pts) < 2 or np.linalg.norm(pts[-1] - pts[0]) < 1.0:
        h = log.heading[track, start]
        pts = np.stack([pts[0], pts[0] + np.array([np.cos(h), np.sin(h)])])
    return pts


class LogScenario:
    """Scenario: controlled agents take over logged vehicles; the rest replay or run IDM.

    Args:
        log: the recording.
        num_agents: controlled agents.
        background: ``"log"`` or ``"idm"``.
        start_frame: the ``frame_id`` to start at, or None for a random eligible frame.
        min_frames: a vehicle can be taken over only if it is logged for this many frames from
            the start frame on (the agents' routes are their logged paths).
        max_cycles: episode length, to know which later vehicles may appear.
        world: physics settings.
    """

    def __init__(
        self,
        log: LogData,
        num_agents: int,
        background: str,
        start_frame: int | None,
        min_frames: int,
        max_cycles: int,
        world: WorldConfig,
    ) -> None:
        if background not in ("log", "idm"):
            raise ValueError(f"background must be 'log' or 'idm', got {background!r}")
        self.log = log
        self.name = log.scenario
        self.lane_graph = log.lane_graph
        self.num_agents = num_agents
        self.background = background
        self.min_frames = min_frames
        self.max_cycles = max_cycles
        self.world_config = world
        # eligible[k, f]: track k is logged on all of frames f .. f + min_frames - 1
        v = log.valid.astype(np.int64)
        csum = np.concatenate([np.zeros((len(v), 1), np.int64), np.cumsum(v, 1)], 1)
        span = np.minimum(np.arange(log.num_frames) + min_frames, log.num_frames)
        self.eligible = (csum[:, span] - csum[:, :-1]) == min_frames
        if start_frame is not None:
            index = start_frame - log.first_frame
            if not 0 <= index < log.num_frames:
                raise ValueError(
                    f"start_frame {start_frame} is outside the recording's frames "
                    f"{log.first_frame}..{log.first_frame + log.num_frames - 1}"
                )
        self.start_frame = start_frame
        self._top_speed = np.max(np.linalg.norm(log.velocity, axis=-1), axis=1)  # [K] m/s
        # per episode (set by reset), indexed by track row of the log:
        self.start = 0  # frame index of the reset
        self.replayed = np.zeros(0, dtype=np.int64)  # tracks replayed from the log
        self.slot_of = np.zeros(0, dtype=np.int64)  # world slot of each track, -1 if none
        self.path_of = np.zeros(0, dtype=np.int64)  # path index of agents and IDM tracks
        self.idm_first = np.zeros(0, dtype=np.int64)  # frame an IDM track enters, -1 entered
        self._next_due = 0  # the earliest idm_first still waiting to enter
        self._generation = -1  # world.generation when the slots were last checked
        self._here = np.zeros((0, 0), dtype=bool)  # [replayed, frame - start] logged there
        self._same = [False]  # per frame - start: the same replayed tracks as the frame before
        self._current: tuple[np.ndarray, np.ndarray] | None = None  # replayed tracks, slots

    def _start_index(self, rng: np.random.Generator) -> int:
        if self.start_frame is not None:
            return self.start_frame - self.log.first_frame
        counts = self.eligible.sum(0)
        good = np.flatnonzero(counts >= self.num_agents)
        if not len(good):
            good = np.flatnonzero(counts == counts.max())
        return int(rng.choice(good))

    def reset(self, rng: np.random.Generator) -> tuple[World, np.ndarray]:
        log = self.log
        f = self.start = self._start_index(rng)
        present = np.flatnonzero(log.valid[:, f])
        eligible = present[self.eligible[present, f]]
        moved = np.array(
            [np.linalg.norm(log.position[k, log.last[k]] - log.position[k, f]) for k in eligible]
        )
        movers = eligible[moved >= MIN_PATH] if np.any(moved >= MIN_PATH) else eligible
        agents = rng.permutation(movers)[: self.num_agents]
        if len(agents) < self.num_agents:  # movers are preferred; the others fill up
            rest = rng.permutation(np.setdiff1d(eligible, movers))
            agents = np.concatenate([agents, rest[: self.num_agents - len(agents)]])
        others = np.setdiff1d(present, agents)
        horizon = min(f + self.max_cycles + 1, log.num_frames)
        later = np.flatnonzero(log.valid[:, f + 1 : horizon].any(1) & ~log.valid[:, f])
        first = f + 1 + np.argmax(log.valid[later, f + 1 : horizon], axis=1)
        idm_tracks = np.zeros(0, dtype=np.int64)
        idm_first = np.zeros(0, dtype=np.int64)
        if self.background == "idm":
            cand = np.concatenate([others, later])
            cand_first = np.concatenate([np.full(len(others), f), first])
            travel = np.array(
                [
                    np.linalg.norm(log.position[k, log.last[k]] - log.position[k, s])
                    for k, s in zip(cand, cand_first, strict=True)
                ]
            )
            movable = travel >= MIN_PATH
            idm_tracks, idm_first = cand[movable], cand_first[movable]
        polylines = [logged_path(log, int(k), f) for k in agents]
        polylines += [
            logged_path(log, int(k), int(s)) for k, s in zip(idm_tracks, idm_first, strict=True)
        ]
        if not polylines:
            raise ValueError(
                f"interaction_v0: no vehicle to control at frame "
                f"{f + log.first_frame} of {log.scenario}"
            )
        paths = PathSet.from_polylines(polylines)
        world = World(paths, len(log.track_ids) + 1, self.world_config, log.drivable)
        self.slot_of = np.full(len(log.track_ids), -1, dtype=np.int64)
        self.path_of = np.full(len(log.track_ids), -1, dtype=np.int64)
        self.path_of[agents] = np.arange(len(agents))
        self.path_of[idm_tracks] = len(agents) + np.arange(len(idm_tracks))
        self.idm_first = np.full(len(log.track_ids), -1, dtype=np.int64)
        self.idm_first[idm_tracks] = idm_first
        self.replayed = np.setdiff1d(
            np.arange(len(log.track_ids)), np.concatenate([agents, idm_tracks])
        )
        speed = np.linalg.norm(log.velocity[agents, f], axis=-1)
        slots = world.add(
            Kind.CONTROLLED,
            self.path_of[agents],
            np.zeros(len(agents)),
            speed,
            log.length[agents],
            log.width[agents],
            position=log.position[agents, f],
            heading=log.heading[agents, f],
            track_id=log.track_ids[agents],
        )
        self.slot_of[agents] = slots
        # which replayed tracks are logged at each frame of the episode, and where that set
        # changes (the replay has nothing to add or remove in between)
        frames = np.arange(f, f + self.max_cycles + 2)
        frames = frames[frames < log.num_frames]
        self._here = log.valid[self.replayed[:, None], frames[None, :]]
        self._same = [False, *(self._here[:, 1:] == self._here[:, :-1]).all(0).tolist()]
        self._current = None
        self._enter_idm(world, f)
        self._sync_replay(world, f, apply=False)
        self._generation = world.generation
        return world, slots

    def _enter_idm(self, world: World, f: int) -> None:
        """Add the IDM tracks whose first frame is ``f`` (or overdue) where their spot is clear."""
        log = self.log
        due = ((self.idm_first >= 0) & (self.idm_first <= f) & (self.slot_of < 0)).nonzero()[0]
        if len(due):
            start = self.idm_first[due]
            clear = world.clearance(log.position[due, start]) >= 0.5 * (log.length[due] + 4.5)
            if np.count_nonzero(clear):
                self._enter(world, due[clear], start[clear])
        waiting = self.idm_first[self.idm_first >= 0]
        self._next_due = int(waiting.min()) if len(waiting) else log.num_frames + self.max_cycles

    def _enter(self, world: World, due: np.ndarray, start: np.ndarray) -> None:
        """Add IDM tracks ``due`` at their frames ``start`` (``[N]`` each)."""
        log = self.log
        speed = np.linalg.norm(log.velocity[due, start], axis=-1)
        idm = IDMParams(desired_speed=np.maximum(self._top_speed[due], 3.0))
        self.slot_of[due] = world.add(
            Kind.IDM,
            self.path_of[due],
            np.zeros(len(due)),
            speed,
            log.length[due],
            log.width[due],
            idm=idm,
            track_id=log.track_ids[due],
        )
        self.idm_first[due] = -1  # entered

    def _sync_replay(
        self, world: World, f: int, apply: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """Make the replayed vehicles those logged at frame index ``f``."""
        log = self.log
        rep = self.replayed
        j = f - self.start
        if apply and self._current is not None and j < len(self._same) and self._same[j]:
            cur, slots = self._current  # nobody to add or remove
            return (
                slots,
                log.position[:, f].take(cur, axis=0),
                log.heading[:, f].take(cur),
                log.velocity[:, f].take(cur, axis=0),
            )
        if j < self._here.shape[1]:
            here = self._here[:, j]
        else:
            here = log.valid[rep, f] if f < log.num_frames else np.zeros(len(rep), dtype=bool)
        gone = rep[~here & (self.slot_of[rep] >= 0)]
        if len(gone):
            world.remove(self.slot_of[gone])
            self.slot_of[gone] = -1
        new = rep[here & (self.slot_of[rep] < 0)]
        if len(new):
            self.slot_of[new] = world.add(
                Kind.REPLAY,
                np.zeros(len(new), dtype=np.int64),
                np.zeros(len(new)),
                np.linalg.norm(log.velocity[new, f], axis=-1),
                log.length[new],
                log.width[new],
                position=log.position[new, f],
                heading=log.heading[new, f],
                track_id=log.track_ids[new],
            )
            world.velocity[self.slot_of[new]] = log.velocity[new, f]
        if not apply:
            return None
        cur = rep[here]
        self._current = cur, self.slot_of[cur]
        g = min(f, log.num_frames - 1)  # past the recording's end nobody is replayed
        return (self._current[1], log.position[cur, g], log.heading[cur, g], log.velocity[cur, g])

    def replay(self, world: World) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        f = self.start + world.frame + 1
        if world.generation != self._generation:
            # slots freed by the world (IDM vehicles that left, terminated agents) are forgotten
            stale = self.slot_of >= 0
            stale[stale] = world.track_id[self.slot_of[stale]] != self.log.track_ids[stale]
            self.slot_of[stale] = -1
        if self.background == "idm" and f >= self._next_due:
            self._enter_idm(world, f)
        out = self._sync_replay(world, f, apply=True)
        self._generation = world.generation
        return out

    def maintain(self, world: World, rng: np.random.Generator) -> None:
        return None
