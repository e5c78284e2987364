"""The vectorised world state and its 10 Hz step.

All vehicles of a scene live in fixed-capacity slot arrays (``V`` slots, ``active`` marks the
used ones), in the style of dense-array simulators: one step is a handful of numpy operations
over all slots, with no Python loop over vehicles. Three kinds of vehicles share the arrays:

- ``CONTROLLED``: learning agents, kinematic bicycles (:mod:`envs.sim.kinematics`) driven by
  actions; their arc length along their route is tracked by projection.
- ``IDM``: background traffic on rails along its path: IDM car-following
  (:mod:`envs.sim.idm`) behind whatever occupies the path ahead, giving way at conflict points
  (:mod:`envs.sim.conflicts`), slowing for curves; leaves when it reaches its path's end (or,
  as a last resort against gridlock, after standing ``stuck_timeout`` seconds).
- ``REPLAY``: logged vehicles whose states are set from a recording each step.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from envs.sim.collision import box_overlaps
from envs.sim.conflicts import conflict_table, yield_gaps
from envs.sim.drivable import DrivableArea
from envs.sim.idm import idm_acceleration
from envs.sim.kinematics import bicycle_step
from envs.sim.paths import DS, PathSet


class Kind(enum.IntEnum):
    """How a vehicle slot is moved."""

    CONTROLLED = 0
    IDM = 1
    REPLAY = 2


_IDM = int(Kind.IDM)  # plain int: comparing arrays with an IntEnum member is slow


@dataclass(frozen=True)
class WorldConfig:
    """Physics settings.

    Attributes:
        dt: seconds per step (the datasets' 0.1 s).
        max_accel: m/s², bound of the acceleration action (both signs).
        max_steer: radians, bound of the steering action (both signs).
        v_max: m/s, speed cap of controlled vehicles.
        lookahead: metres of path an IDM vehicle scans for obstacles.
        goal_tolerance: metres before the route's end that count as the goal.
        patience: seconds an IDM vehicle stands (below 0.5 m/s) before it stops giving way.
        stuck_timeout: seconds an IDM vehicle may stand before it is taken off the map (the
            last resort against gridlock in dense traffic).
    """

    dt: float = 0.1
    max_accel: float = 4.0
    max_steer: float = 0.6
    v_max: float = 25.0
    lookahead: float = 50.0
    goal_tolerance: float = 2.0
    patience: float = 10.0
    stuck_timeout: float = 20.0


@dataclass(frozen=True)
class IDMParams:
    """IDM parameters of one or more vehicles (scalars or ``[N]`` arrays).

    Attributes:
        desired_speed: m/s.  time_headway: s.  min_gap: m.  max_accel: m/s².
        comfort_decel: m/s² (positive).
    """

    desired_speed: np.ndarray | float = 10.0
    time_headway: np.ndarray | float = 1.5
    min_gap: np.ndarray | float = 2.0
    max_accel: np.ndarray | float = 1.5
    comfort_decel: np.ndarray | float = 2.5


@dataclass(frozen=True)
class StepEvents:
    """What happened in one step, per slot (``[V]`` arrays).

    Attributes:
        collided: bool, the vehicle's box overlaps another active vehicle's.
        offroad: bool, a controlled vehicle's centre left the drivable area.
        goal: bool, a controlled vehicle reached the end of its route.
        progress: metres gained along the path in this step.
        left: bool, an IDM vehicle reached its path's end (or stood longer than
            ``stuck_timeout``) and was removed.
    """

    collided: np.ndarray
    offroad: np.ndarray
    goal: np.ndarray
    progress: np.ndarray
    left: np.ndarray


class World:
    """Vehicles on a set of paths.

    Args:
        paths: every path a vehicle may drive along.
        capacity: number of vehicle slots ``V``.
        config: physics settings.
        drivable: the drivable area for off-road tests (None: never off-road).
        conflicts: ``[R, R]`` conflict table (None: computed from ``paths``).
    """

    def __init__(self, paths: PathSet, capacity: int, config: WorldConfig | None = None,
                 drivable: DrivableArea | None = None, conflicts: np.ndarray | None = None) -> None:
        self.paths = paths
        self.config = config or WorldConfig()
        self.drivable = drivable
        self.conflicts = conflict_table(paths) if conflicts is None else conflicts
        self.capacity = capacity
        v = capacity
        self.active = np.zeros(v, dtype=bool)
        self.kind = np.zeros(v, dtype=np.int8)
        self.track_id = np.full(v, -1, dtype=np.int64)
        self.position = np.zeros((v, 2))
        self.heading = np.zeros(v)
        self.speed = np.zeros(v)
        self.velocity = np.zeros((v, 2))
        self.length = np.full(v, 4.5)
        self.width = np.full(v, 1.8)
        self.path = np.zeros(v, dtype=np.int64)
        self.s = np.zeros(v)
        self.lateral = np.zeros(v)
        self.action = np.zeros((v, 2))
        self.waited = np.zeros(v)  # seconds stood still
        self.blocked_at = np.full(v, np.inf)  # last step's gap to the vehicle ahead (IDM)
        self._zone: np.ndarray | None = None  # conflict zones between the active slots' paths
        self.idm = np.tile(np.array([10.0, 1.5, 2.0, 1.5, 2.5]), (v, 1))  # IDMParams per slot
        self.next_track_id = 1
        self.frame = 0

    # ------------------------------------------------------------------ population
    def add(self, kind: Kind, path: np.ndarray, s: np.ndarray, speed: np.ndarray,
            length: np.ndarray, width: np.ndarray, idm: IDMParams | None = None,
            position: np.ndarray | None = None, heading: np.ndarray | None = None,
            track_id: np.ndarray | None = None) -> np.ndarray:
        """Put ``N`` vehicles into free slots.

        Args:
            kind: how they move.
            path: ``[N]`` path indices.  s: ``[N]`` metres along them.  speed: ``[N]`` m/s.
            length, width: ``[N]`` metres.
            idm: their IDM parameters (IDM vehicles; default :class:`IDMParams`).
            position, heading: ``[N, 2]`` metres and ``[N]`` radians; default: on the path at ``s``.
            track_id: ``[N]`` ids; default: fresh ones from a counter.

        Returns:
            ``[N]`` the slots used.

        Raises:
            ValueError: fewer than ``N`` slots are free.
        """
        path = np.asarray(path, dtype=np.int64)
        n = len(path)
        free = np.flatnonzero(~self.active)
        if len(free) < n:
            raise ValueError(f"world capacity {self.capacity} exceeded: {n} new, {len(free)} free")
        slots = free[:n]
        s = np.asarray(s, dtype=np.float64)
        on_path, path_heading = self.paths.interpolate(path, s)
        pos = on_path if position is None else np.asarray(position, dtype=np.float64)
        hdg = path_heading if heading is None else np.asarray(heading, dtype=np.float64)
        if track_id is None:
            track_id = np.arange(self.next_track_id, self.next_track_id + n)
        self.next_track_id = max(self.next_track_id, int(np.max(track_id, initial=0)) + 1)
        self.active[slots] = True
        self.kind[slots] = kind
        self.track_id[slots] = track_id
        self.position[slots] = pos
        self.heading[slots] = hdg
        self.speed[slots] = speed
        self.velocity[slots] = np.asarray(speed)[:, None] * np.stack([np.cos(hdg), np.sin(hdg)], -1)
        self.length[slots] = length
        self.width[slots] = width
        self.path[slots] = path
        self.s[slots] = s
        self.lateral[slots] = 0.0
        self.action[slots] = 0.0
        self.waited[slots] = 0.0
        self.blocked_at[slots] = np.inf
        self._zone = None
        idm = idm or IDMParams()  # defaults also for agents: their max_accel enters priorities
        params = np.broadcast_arrays(idm.desired_speed, idm.time_headway, idm.min_gap,
                                     idm.max_accel, idm.comfort_decel, np.zeros(n))[:5]
        self.idm[slots] = np.stack(params, -1)
        if kind == Kind.CONTROLLED and position is not None:
            self.s[slots], self.lateral[slots] = self.paths.project(path, pos, s)
        return slots

    def remove(self, slots: np.ndarray) -> None:
        """Free slots (``[N]`` int)."""
        self.active[slots] = False
        self.track_id[slots] = -1
        self._zone = None

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance in metres from each point (``[N, 2]``) to the nearest active vehicle centre
        (inf when there is none)."""
        if not self.active.any():
            return np.full(len(points), np.inf)
        pos = self.position[self.active]
        return np.linalg.norm(points[:, None, :] - pos[None], axis=-1).min(axis=1)

    # ------------------------------------------------------------------ dynamics
    def _idm_accel(self, idm_slots: np.ndarray) -> np.ndarray:
        """IDM accelerations of the given slots from the current state, ``[B]`` m/s².

        The obstacle ahead is the nearest active vehicle whose centre lies within half the two
        widths (+0.3 m) of the path ahead (sampled every ``8 * DS`` metres, then refined by
        projection on the path's tangent) and that is not giving way to this one, the vehicle
        it follows into a merge, or the stopping point before a crossing where it must give
        way (:func:`yield_gaps`), whichever is nearest. A vehicle that has stood for
        ``patience`` seconds stops giving way (this breaks the rare circular waits); it still
        stops for whatever is in its path.
        """
        paths, cfg = self.paths, self.config
        i = idm_slots
        p = self.path[i]
        # giving way, over the active slots only (compact arrays, ``O`` of them)
        others = np.flatnonzero(self.active)
        at = np.searchsorted(others, i)  # where the IDM slots sit among them
        if self._zone is None:  # vehicles came or went since the last step
            po = self.path[others]
            self._zone = self.conflicts[po[:, None], po[None, :]]
        yields = (self.kind[others] == _IDM) & (self.waited[others] < cfg.patience)
        ygap, fgap, fspeed, gives_way = yield_gaps(
            self.conflicts, self.path[others], self.s[others], self.speed[others],
            self.length[others], np.ones(len(others), dtype=bool), yields, self.waited[others],
            self.idm[others, 3], self.blocked_at[others], zone=self._zone)
        stride = 8
        win = int(cfg.lookahead / (stride * DS)) + 1
        k0 = paths.index(p, self.s[i])
        idx = np.minimum(k0[:, None] + stride * np.arange(win)[None, :],
                         paths.num_points[p][:, None] - 1)  # [B, W]
        ahead_pts = paths.points[p[:, None], idx]  # [B, W, 2]
        opos = self.position[others]
        # nearest sample of each path to each vehicle: argmin over W of |a - o|^2, i.e. of
        # |a|^2 - 2 a.o (|o|^2 is the same for every sample); one matrix product
        flat = ahead_pts.reshape(-1, 2)
        d2 = ((flat * flat).sum(1)[:, None] - 2.0 * (flat @ opos.T)).reshape(len(i), win, -1)
        k = np.argmin(d2, axis=1)  # [B, O] nearest sample
        rows = np.arange(len(i))[:, None]
        kidx = idx[rows, k]  # [B, O] path point index
        hd = paths.heading[p[:, None], kidx]
        dk = opos[None] - ahead_pts[rows, k]  # [B, O, 2] from that sample to the vehicle
        c, s = np.cos(hd), np.sin(hd)
        along = (kidx - k0[:, None]) * DS + c * dk[..., 0] + s * dk[..., 1]
        lateral = np.abs(c * dk[..., 1] - s * dk[..., 0])
        rel = opos[None] - self.position[i][:, None]
        fwd_c, fwd_s = np.cos(self.heading[i])[:, None], np.sin(self.heading[i])[:, None]
        in_front = (rel[..., 0] * fwd_c + rel[..., 1] * fwd_s) > 0.0
        lane = 0.5 * (self.width[i][:, None] + self.width[others][None]) + 0.3
        hit = (lateral < lane) & in_front & (others[None, :] != i[:, None])
        hit &= ~gives_way.T[at]  # others waiting for me are not in my way
        gap = along - 0.5 * (self.length[i][:, None] + self.length[others][None])
        gap = np.where(hit, gap, np.inf)
        j = np.argmin(gap, axis=1)
        r = np.arange(len(i))
        lead_gap = gap[r, j]
        self.blocked_at[i] = lead_gap
        lead_speed = np.maximum(
            self.speed[others[j]] * np.cos(self.heading[others[j]] - hd[r, j]), 0.0)
        ygap, fgap, fspeed = ygap[at], fgap[at], fspeed[at]
        use_follow = fgap < lead_gap
        gap = np.where(use_follow, fgap, lead_gap)
        lead_speed = np.where(use_follow, fspeed, lead_speed)
        use_yield = ygap < gap
        gap = np.where(use_yield, ygap, gap)
        lead_speed = np.where(use_yield, 0.0, lead_speed)
        desired = np.minimum(self.idm[i, 0], paths.curvature_speed[p, k0])
        desired = np.maximum(desired, 1.0)
        return idm_acceleration(self.speed[i], desired, gap, lead_speed,
                                max_accel=self.idm[i, 3], comfort_decel=self.idm[i, 4],
                                time_headway=self.idm[i, 1], min_gap=self.idm[i, 2])

    def step(self, controlled: np.ndarray, actions: np.ndarray,
             replay: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
             ) -> StepEvents:
        """Advance every vehicle by ``dt``.

        Args:
            controlled: ``[C]`` slots of the controlled vehicles the actions are for.
            actions: ``[C, 2]`` acceleration (m/s²) and steering angle (radians), finite;
                clipped to ``[-max_accel, max_accel]`` and ``[-max_steer, max_steer]``.
            replay: ``(slots [Q], position [Q, 2], heading [Q], velocity [Q, 2])`` new states of
                replayed vehicles, or None.

        Returns:
            The step's events; IDM vehicles that reached their path's end have been removed.
        """
        cfg, paths = self.config, self.paths
        dt = cfg.dt
        idm_slots = np.flatnonzero(self.active & (self.kind == _IDM))
        accel = self._idm_accel(idm_slots) if len(idm_slots) else np.zeros(0)
        progress = np.zeros(self.capacity)

        # controlled: bicycles
        c = np.asarray(controlled, dtype=np.int64)
        if len(c):
            act = np.empty((len(c), 2))
            act[:, 0] = np.minimum(np.maximum(actions[:, 0], -cfg.max_accel), cfg.max_accel)
            act[:, 1] = np.minimum(np.maximum(actions[:, 1], -cfg.max_steer), cfg.max_steer)
            pos, hdg, spd = bicycle_step(self.position[c], self.heading[c], self.speed[c],
                                         act[:, 0], act[:, 1], self.length[c], dt, cfg.v_max)
            move = pos - self.position[c]
            motion = np.arctan2(move[:, 1], move[:, 0])
            self.velocity[c, 0] = spd * np.cos(motion)
            self.velocity[c, 1] = spd * np.sin(motion)
            self.position[c], self.heading[c], self.speed[c] = pos, hdg, spd
            self.action[c] = act
            s_new, self.lateral[c] = paths.project(self.path[c], pos, self.s[c])
            progress[c] = s_new - self.s[c]
            self.s[c] = s_new

        # IDM: on rails
        if len(idm_slots):
            i = idm_slots
            spd = np.maximum(self.speed[i] + accel * dt, 0.0)
            self.action[i, 0] = accel
            progress[i] = spd * dt
            self.s[i] += spd * dt
            self.speed[i] = spd
            self.waited[i] = np.where(spd < 0.5, self.waited[i] + dt, 0.0)
            self.position[i], self.heading[i] = paths.interpolate(self.path[i], self.s[i])
            self.velocity[i, 0] = spd * np.cos(self.heading[i])
            self.velocity[i, 1] = spd * np.sin(self.heading[i])

        if replay is not None:
            q, qpos, qhdg, qvel = replay
            self.position[q], self.heading[q], self.velocity[q] = qpos, qhdg, qvel
            self.speed[q] = np.linalg.norm(qvel, axis=-1)

        left = np.zeros(self.capacity, dtype=bool)
        left[idm_slots] = ((self.s[idm_slots] >= paths.length[self.path[idm_slots]])
                           | (self.waited[idm_slots] > cfg.stuck_timeout))
        if left.any():
            self.remove(np.flatnonzero(left))

        act = np.flatnonzero(self.active)
        collided = np.zeros(self.capacity, dtype=bool)
        collided[act] = box_overlaps(self.position[act], self.heading[act], self.length[act],
                                     self.width[act], np.ones(len(act), dtype=bool)).any(axis=1)
        is_c = np.zeros(self.capacity, dtype=bool)
        is_c[c] = True
        offroad = np.zeros(self.capacity, dtype=bool)
        if self.drivable is not None and len(c):
            offroad[c] = ~self.drivable.contains(self.position[c])
        goal = is_c & (self.s >= paths.length[self.path] - cfg.goal_tolerance)
        self.frame += 1
        return StepEvents(collided=collided, offroad=offroad, goal=goal, progress=progress,
                          left=left)
