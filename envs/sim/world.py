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
from typing import NamedTuple

import numpy as np

from envs.sim.collision import box_axes, pair_overlaps
from envs.sim.conflicts import (
    CONFLICT_FIELDS,
    PairTables,
    conflict_table,
    pair_tables,
    yield_gaps,
)
from envs.sim.drivable import DrivableArea
from envs.sim.idm import IDMParams, idm_acceleration
from envs.sim.kinematics import bicycle_step
from envs.sim.paths import DS, PathSet, nearest_point


class Kind(enum.IntEnum):
    """How a vehicle slot is moved."""

    CONTROLLED = 0
    IDM = 1
    REPLAY = 2


_IDM = int(Kind.IDM)  # plain int: comparing arrays with an IntEnum member is slow
_CONTROLLED = int(Kind.CONTROLLED)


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
        yield_to_agents: whether IDM vehicles give way to controlled vehicles at conflict
            points (False: only to other background vehicles; they still brake for a
            controlled vehicle in their path, as for any obstacle).
        stuck_timeout: seconds an IDM vehicle may stand before it is taken off the map (the
            last resort against gridlock in dense traffic).
        footprint_in_path: whether an IDM vehicle's test of what is in its path reads the other
            vehicle's footprint across the path (half its length times ``|sin|`` of the angle
            between them plus half its width times ``|cos|``) instead of half its width: a car
            standing across the lane with only its front in it is then braked for.
    """

    dt: float = 0.1
    max_accel: float = 4.0
    max_steer: float = 0.6
    v_max: float = 25.0
    lookahead: float = 50.0
    goal_tolerance: float = 2.0
    patience: float = 10.0
    stuck_timeout: float = 20.0
    yield_to_agents: bool = True
    footprint_in_path: bool = True


class StepEvents(NamedTuple):
    """What happened in one step, per slot (``[V]`` arrays).

    Attributes:
        collided: bool, the vehicle's box overlaps another active vehicle's.
        offroad: bool, a controlled vehicle's centre left the drivable area.
        goal: bool, a controlled vehicle reached the end of its route.
        progress: metres gained along the path in this step.
        left: bool, an IDM vehicle reached its path's end (or stood longer than
            ``stuck_timeout``) and was removed.
        hit_controlled: bool, the vehicle's box overlaps a controlled vehicle's.
        hit_traffic: bool, the vehicle's box overlaps a non-controlled (IDM or replayed)
            vehicle's; both can be set, and ``collided == hit_controlled | hit_traffic``.
    """

    collided: np.ndarray
    offroad: np.ndarray
    goal: np.ndarray
    progress: np.ndarray
    left: np.ndarray
    hit_controlled: np.ndarray
    hit_traffic: np.ndarray


@dataclass(frozen=True, eq=False)
class _Population:
    """What a step needs that changes only when vehicles come or go: the ``O`` active slots
    and the ``B`` IDM slots among them, their static attributes and pairwise tables."""

    others: np.ndarray  # [O] active slots
    idm: np.ndarray  # [B] IDM slots
    at: np.ndarray  # [B] position of each IDM slot in ``others``
    path_o: np.ndarray  # [O]
    length_o: np.ndarray  # [O]
    width_o: np.ndarray  # [O]
    is_idm_o: np.ndarray  # [O] bool
    kind_o: np.ndarray  # [O] Kind values
    tables: PairTables  # giving way between the O vehicles
    idm_base: np.ndarray  # [B] flat index of each IDM path's first point (PathSet.stride)
    window: np.ndarray  # [W] point offsets of the obstacle search
    idm_last_point: np.ndarray  # [B] last point index of each IDM path
    idm_length: np.ndarray  # [B] metres, length of each IDM path
    idm_last_segment: np.ndarray  # [B] index of each IDM path's last segment
    own_lane: np.ndarray  # [B, O] metres, half the IDM vehicle's width + 0.3 (-inf: itself)
    half_lengths: np.ndarray  # [B, O] metres, half the two lengths
    idm_params: IDMParams  # [B] arrays
    half_o: np.ndarray  # [O, 2] metres, half length and half width
    reach2: np.ndarray  # [O, O] m², squared sum of half diagonals above the diagonal, else -inf

    @classmethod
    def build(cls, world: World) -> _Population:
        others = world.active_slots()
        kind_o = world.kind[others]
        is_idm_o = kind_o == _IDM
        at = is_idm_o.nonzero()[0]
        i = others[at]
        path_o = world.path[others]
        length_o, width_o = world.length[others], world.width[others]
        reach = 0.5 * np.hypot(length_o, width_o)
        stride = 8
        win = int(world.config.lookahead / (stride * DS)) + 1
        idm_path = path_o[at]
        r = world.conflicts.shape[0]
        pair_of_paths = path_o[:, None] * r + path_o[None, :]
        zone = world.conflicts.reshape(-1, CONFLICT_FIELDS).take(pair_of_paths, axis=0)
        order = np.arange(len(others))
        half_o = np.empty((len(others), 2))
        half_o[:, 0], half_o[:, 1] = length_o, width_o
        half_o *= 0.5
        tables = pair_tables(
            world.conflicts,
            path_o,
            np.ones(len(others), dtype=bool),
            world.idm["max_accel"][others],
            zone=zone,
        )
        return cls(
            others=others,
            idm=i,
            at=at,
            path_o=path_o,
            length_o=length_o,
            width_o=width_o,
            is_idm_o=is_idm_o,
            kind_o=kind_o,
            tables=tables,
            idm_base=idm_path * world.paths.stride,
            window=stride * np.arange(win),
            idm_last_point=world.paths.last_point[idm_path],
            idm_length=world.paths.length[idm_path],
            idm_last_segment=world.paths.last_segment[idm_path],
            own_lane=np.where(
                others[None, :] != i[:, None], 0.5 * width_o[at][:, None] + 0.3, -np.inf
            ),
            half_lengths=0.5 * (length_o[at][:, None] + length_o[None]),
            idm_params=IDMParams.from_table(world.idm, i),
            half_o=half_o,
            reach2=np.where(
                order[None, :] > order[:, None],  # above the diagonal
                (reach[:, None] + reach[None]) ** 2,
                -np.inf,
            ),
        )


@dataclass(frozen=True, eq=False)
class SlotTables:
    """What a step and the observations need of one set of ``C`` slots (the live agents) that
    changes only when vehicles come or go: their paths' tables and static attributes, and
    their places among the ``O`` active slots (see :meth:`World.slot_tables`)."""

    key: bytes  # the slots as int64 bytes
    path: np.ndarray  # [C] path index
    base: np.ndarray  # [C] flat index of each path's first point (PathSet.stride)
    last_segment: np.ndarray  # [C] index of each path's last segment
    last_point: np.ndarray  # [C] index of each path's last point
    route_length: np.ndarray  # [C] metres, length of each path
    goal_at: np.ndarray  # [C] metres, route length less the goal tolerance
    length: np.ndarray  # [C] metres
    width: np.ndarray  # [C] metres
    rows: np.ndarray  # [C] position of each slot in World.active_slots() (-1: inactive)
    pair_rows: np.ndarray  # [C, 1] rows * O: flat index of each row of an [O, O] array
    take_rows: np.ndarray  # [C, 1] O * arange(C): flat index of each row of a [C, O] array
    not_self: np.ndarray  # [C, O] bool, the column is another vehicle

    @classmethod
    def build(cls, world: World, slots: np.ndarray, key: bytes) -> SlotTables:
        paths = world.paths
        path = world.path[slots]
        total = paths.length[path]
        rows = world.active_rows(slots)
        o = len(world.active_slots())
        return cls(
            key=key,
            path=path,
            base=path * paths.stride,
            last_segment=paths.last_segment[path],
            last_point=paths.last_point[path],
            route_length=total,
            goal_at=total - world.config.goal_tolerance,
            length=world.length[slots],
            width=world.width[slots],
            rows=rows,
            pair_rows=(rows * o)[:, None],
            take_rows=(o * np.arange(len(slots)))[:, None],
            not_self=np.arange(o)[None, :] != rows[:, None],
        )


class World:
    """Vehicles on a set of paths.

    Args:
        paths: every path a vehicle may drive along.
        capacity: number of vehicle slots ``V``.
        config: physics settings.
        drivable: the drivable area for off-road tests (None: never off-road).
        conflicts: ``[R, R, 4]`` from :func:`~envs.sim.conflicts.conflict_table` (None: computed
            from ``paths``).
    """

    def __init__(
        self,
        paths: PathSet,
        capacity: int,
        config: WorldConfig | None = None,
        drivable: DrivableArea | None = None,
        conflicts: np.ndarray | None = None,
    ) -> None:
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
        self._active: np.ndarray | None = None  # cached active_slots()
        self._rows: np.ndarray | None = None  # cached inverse of active_slots(), [V]
        self._pop: _Population | None = None  # cached tables of the active vehicles
        self._slot_tables: SlotTables | None = None  # cached slot_tables()
        self._pairs: tuple[np.ndarray, np.ndarray] | None = None  # pair_offsets()
        self.idm = IDMParams.table(v)  # [V] records, fields named as IDMParams's
        self.next_track_id = 1
        self.generation = 0  # counts add() and remove() calls that changed the population
        self._action_high = np.array([self.config.max_accel, self.config.max_steer])
        self._action_low = -self._action_high
        self.frame = 0

    # ------------------------------------------------------------------ population
    def add(
        self,
        kind: Kind,
        path: np.ndarray,
        s: np.ndarray,
        speed: np.ndarray,
        length: np.ndarray,
        width: np.ndarray,
        idm: IDMParams | None = None,
        position: np.ndarray | None = None,
        heading: np.ndarray | None = None,
        track_id: np.ndarray | None = None,
    ) -> np.ndarray:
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
        free = (~self.active).nonzero()[0]
        if len(free) < n:
            raise ValueError(f"world capacity {self.capacity} exceeded: {n} new, {len(free)} free")
        slots = free[:n]
        s = np.asarray(s, dtype=np.float64)
        on_path, path_heading = self.paths.interpolate(path, s)
        pos = on_path if position is None else np.asarray(position, dtype=np.float64)
        hdg = path_heading if heading is None else np.asarray(heading, dtype=np.float64)
        if track_id is None:
            track_id = np.arange(self.next_track_id, self.next_track_id + n)
        self.next_track_id = max(self.next_track_id, max([0, *np.asarray(track_id).tolist()]) + 1)
        self.active[slots] = True
        self.kind[slots] = kind
        self.track_id[slots] = track_id
        self.position[slots] = pos
        self.heading[slots] = hdg
        self.speed[slots] = speed
        vel = np.empty((n, 2))
        vel[:, 0], vel[:, 1] = np.cos(hdg), np.sin(hdg)
        vel *= np.asarray(speed)[:, None]
        self.velocity[slots] = vel
        self.length[slots] = length
        self.width[slots] = width
        self.path[slots] = path
        self.s[slots] = s
        self.lateral[slots] = 0.0
        self.action[slots] = 0.0
        self.waited[slots] = 0.0
        self.blocked_at[slots] = np.inf
        self._active = self._rows = self._pop = self._pairs = self._slot_tables = None
        self.generation += 1
        # defaults also for agents: their max_accel enters the giving-way priorities
        (idm or IDMParams()).write(self.idm, slots)
        if kind == Kind.CONTROLLED and position is not None:
            self.s[slots], self.lateral[slots] = self.paths.project(path, pos, s)
        return slots

    def remove(self, slots: np.ndarray) -> None:
        """Free slots (``[N]`` int)."""
        if not len(slots):
            return  # nobody left: the cached tables stay valid
        self.active[slots] = False
        self.track_id[slots] = -1
        self._active = self._rows = self._pop = self._pairs = self._slot_tables = None
        self.generation += 1

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance in metres from each point (``[N, 2]``) to the nearest active vehicle centre
        (inf when there is none)."""
        act = self.active_slots()
        if not len(act):
            return np.full(len(points), np.inf)
        dx = points[:, 0:1] - self.position[act, 0]
        dy = points[:, 1:2] - self.position[act, 1]
        return np.sqrt((dx * dx + dy * dy).min(axis=1))

    # ------------------------------------------------------------------ dynamics
    def active_slots(self) -> np.ndarray:
        """``[O]`` int, the active slots in increasing order (cached until vehicles come or go;
        do not modify)."""
        if self._active is None:
            self._active = self.active.nonzero()[0]
        return self._active

    def active_rows(self, slots: np.ndarray) -> np.ndarray:
        """``[N]`` int, the positions of active ``slots`` (``[N]``) in :meth:`active_slots`."""
        if self._rows is None:
            self._rows = np.full(self.capacity, -1, dtype=np.int64)
            act = self.active_slots()
            self._rows[act] = np.arange(len(act))
        return self._rows[slots]

    def slot_tables(self, slots: np.ndarray) -> SlotTables:
        """The :class:`SlotTables` of ``slots`` (``[C]`` int; cached for the last ``slots`` until
        vehicles come or go; do not modify)."""
        slots = np.asarray(slots, dtype=np.int64)
        key = slots.tobytes()
        t = self._slot_tables
        if t is None or t.key != key:
            t = self._slot_tables = SlotTables.build(self, slots, key)
        return t

    def pair_offsets(self) -> tuple[np.ndarray, np.ndarray]:
        """Offsets between the active vehicles now, over :meth:`active_slots` (``O``):
        ``dxy [2, O, O]`` metres from the row vehicle to the column vehicle (``dx`` then ``dy``)
        and ``d2 [O, O]`` their squared distances, m² (cached until a step or a vehicle comes or
        goes; do not modify)."""
        if self._pairs is None:
            xy = self.position.take(self.active_slots(), axis=0).T  # [2, O]
            dxy = xy[:, None, :] - xy[:, :, None]
            sq = dxy * dxy
            self._pairs = (dxy, sq[0] + sq[1])
        return self._pairs

    def _collisions(self) -> tuple[np.ndarray, np.ndarray]:
        """Active vehicles whose box overlaps a controlled vehicle's and a non-controlled one's,
        ``[V]`` bool each (separating axes, :func:`~envs.sim.collision.pair_overlaps`, on the
        pairs closer than the sum of their half diagonals)."""
        by_controlled = np.zeros(self.capacity, dtype=bool)
        by_traffic = np.zeros(self.capacity, dtype=bool)
        pop = self._population()
        dxy, d2 = self.pair_offsets()
        f = (d2 < pop.reach2).ravel().nonzero()[0]  # the near pairs, flat over [O, O]
        if len(f):
            a, b = np.divmod(f, len(pop.others))  # [P] each, rows of ``others``
            offset = dxy.reshape(2, -1).take(f, axis=1).T  # [P, 2] from a to b
            slot_a, slot_b = pop.others[a], pop.others[b]
            overlap = pair_overlaps(
                offset,
                box_axes(self.heading[slot_a]),
                box_axes(self.heading[slot_b]),
                pop.half_o[a],
                pop.half_o[b],
            )
            slot_a, slot_b = slot_a[overlap], slot_b[overlap]
            controlled = self.kind == int(Kind.CONTROLLED)
            for mine, theirs in ((slot_a, slot_b), (slot_b, slot_a)):
                other_controlled = controlled[theirs]
                by_controlled[mine[other_controlled]] = True
                by_traffic[mine[~other_controlled]] = True
        return by_controlled, by_traffic

    def _population(self) -> _Population:
        """The per-population tables (rebuilt after :meth:`add` or :meth:`remove`)."""
        if self._pop is None:
            self._pop = _Population.build(self)
        return self._pop

    def _idm_accel(
        self, pop: _Population, pairs: tuple[np.ndarray, np.ndarray] | None = None
    ) -> np.ndarray:
        """IDM accelerations of the IDM slots ``pop.idm`` from the current state, ``[B]`` m/s².

        The obstacle ahead is the nearest active vehicle whose centre lies within half the two
        widths (+0.3 m; with ``footprint_in_path``, half this vehicle's width plus the other's
        footprint across the path) of the path ahead (sampled every ``8 * DS`` metres, then
        refined by projection on the path's tangent) and that is not giving way to this one,
        the vehicle it follows into a merge, or the stopping point before a crossing where it
        must give way (:func:`yield_gaps`), whichever is nearest. A vehicle that has stood for
        ``patience`` seconds stops giving way (this breaks the rare circular waits); it still
        stops for whatever is in its path.

        ``pairs`` is :meth:`pair_offsets` of the current positions when it is known.
        """
        paths, cfg = self.paths, self.config
        i, others, at = pop.idm, pop.others, pop.at
        # giving way, over the active slots only (compact arrays, ``O`` of them)
        waited_o = self.waited[others]
        s_o, speed_o = self.s[others], self.speed[others]
        yields = pop.is_idm_o & (waited_o < cfg.patience)
        ygap, fgap, fspeed, gives_way = yield_gaps(
            self.conflicts,
            pop.path_o,
            s_o,
            speed_o,
            pop.length_o,
            np.ones(len(others), dtype=bool),  # (not read: the tables are given)
            yields,
            waited_o,
            yielded_to=None if cfg.yield_to_agents else pop.kind_o != _CONTROLLED,
            blocked_at=self.blocked_at[others],
            tables=pop.tables,
        )
        s_i = s_o[at]
        k0 = nearest_point(s_i, pop.idm_last_point)  # IDM arc lengths are never negative
        idx = np.minimum(k0[:, None] + pop.window, pop.idm_last_point[:, None])  # [B, W]
        flat = pop.idm_base[:, None] + idx  # [B, W] into the flat path tables
        opos = self.position.take(others, axis=0)  # [O, 2]
        # nearest sample of each path to each vehicle: argmin over W of |a|^2 - 2 a.o (|o|^2 is
        # the same for every sample); one matrix product (of -2 a: scaling by 2 is exact)
        d2 = (
            paths.flat_square_norm.take(flat).reshape(-1, 1)
            + paths.flat_minus_two_points.take(flat.reshape(-1), axis=0) @ opos.T
        ).reshape(len(i), len(pop.window), -1)
        k = d2.argmin(axis=1)  # [B, O] nearest sample
        # [B, O] path point index: idx[b, k[b, o]], gathered by flat index (a quarter of the
        # cost of np.take_along_axis or 2-d fancy indexing)
        rows = np.arange(len(i))
        kidx = idx.take(len(pop.window) * rows[:, None] + k)
        # the sample's position and the cosine and sine of the path heading there, [4, B, O]
        g = paths.flat_direction.take(pop.idm_base[:, None] + kidx, axis=1)
        dk = opos.T[:, None, :] - g[:2]  # [2, B, O] from that sample to the vehicle
        on = dk * g[2:]  # cos dx, sin dy
        across = dk[::-1] * g[2:]  # cos dy, sin dx
        along = (kidx - k0[:, None]) * DS + on[0] + on[1]
        lateral = np.abs(across[0] - across[1])
        hdg_i = self.heading[i]
        if pairs is None:
            ox, oy = opos[:, 0], opos[:, 1]
            rel_x, rel_y = ox - ox[at][:, None], oy - oy[at][:, None]
        else:  # the same offsets, kept from the last step (positions change only in a step)
            rel_x, rel_y = pairs[0].take(at, axis=1)  # [B, O] each
        in_front = (rel_x * np.cos(hdg_i)[:, None] + rel_y * np.sin(hdg_i)[:, None]) > 0.0
        if cfg.footprint_in_path:
            # the other's half extent across the path: |sin| and |cos| of its heading against
            # the path's (g[2:] is the path's cosine and sine at the nearest sample)
            cos_o, sin_o = np.cos(self.heading[others]), np.sin(self.heading[others])
            sin_d = np.abs(sin_o * g[2] - cos_o * g[3])
            cos_d = np.abs(cos_o * g[2] + sin_o * g[3])
            across_o = 0.5 * (pop.length_o * sin_d + pop.width_o * cos_d)  # [B, O]
        else:
            across_o = 0.5 * pop.width_o  # [O]: half its width
        hit = (lateral < pop.own_lane + across_o) & in_front  # (never oneself: -inf there)
        hit = hit > gives_way.take(at, axis=1).T  # and not waiting for me: not in my way
        gap = np.where(hit, along - pop.half_lengths, np.inf)
        j = gap.argmin(axis=1)  # [B] the vehicle ahead (among ``others``)
        lead_gap = gap.min(axis=1)
        self.blocked_at[i] = lead_gap
        # its speed along my path where it is
        path_hdg = paths.flat_heading.take(pop.idm_base + kidx[rows, j])
        lead_speed = np.maximum(speed_o[j] * np.cos(self.heading[others[j]] - path_hdg), 0.0)
        ygap, fgap, fspeed = ygap[at], fgap[at], fspeed[at]
        use_follow = fgap < lead_gap
        gap = np.where(use_follow, fgap, lead_gap)
        lead_speed = np.where(use_follow, fspeed, lead_speed)  # a new array
        use_yield = ygap < gap
        gap = np.where(use_yield, ygap, gap)
        lead_speed[use_yield] = 0.0
        prm = pop.idm_params
        # the desired speed, lowered to what the curves ahead allow (at least 1 m/s)
        curve = paths.flat_curvature_speed.take(pop.idm_base + k0)
        desired = np.maximum(np.minimum(prm.desired_speed, curve), 1.0)
        return idm_acceleration(speed_o[at], desired, gap, lead_speed, prm)

    def step(
        self,
        controlled: np.ndarray,
        actions: np.ndarray,
        replay: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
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
        pairs, self._pairs = self._pairs, None  # offsets before the step, if known; all move
        pop = self._population()
        idm_slots = pop.idm
        progress = np.zeros(self.capacity)
        left = np.zeros(self.capacity, dtype=bool)

        # IDM: on rails (accelerations from the state before anyone moves)
        if len(idm_slots):
            i = idm_slots
            accel = self._idm_accel(pop, pairs)
            spd = np.maximum(self.speed[i] + accel * dt, 0.0)
            self.action[i, 0] = accel
            ds = spd * dt
            progress[i] = ds
            s_i = self.s[i] + ds
            self.s[i] = s_i
            self.speed[i] = spd
            waited = np.where(spd < 0.5, self.waited[i] + dt, 0.0)
            self.waited[i] = waited
            pos, hdg = paths.interpolate_flat(
                pop.idm_base, pop.idm_length, pop.idm_last_segment, s_i
            )
            self.position[i] = pos
            self.heading[i] = hdg
            # column by column: np.stack would cost about 10 us more (docs/envs.md, Speed)
            self.velocity[i, 0] = spd * np.cos(hdg)
            self.velocity[i, 1] = spd * np.sin(hdg)
            gone = (s_i >= pop.idm_length) | (waited > cfg.stuck_timeout)
            if np.count_nonzero(gone):
                left[i] = gone

        # controlled: bicycles
        c = np.asarray(controlled, dtype=np.int64)
        goal = np.zeros(self.capacity, dtype=bool)
        offroad = np.zeros(self.capacity, dtype=bool)
        if len(c):
            ct = self.slot_tables(c)
            # min/max: np.clip's Python wrapper is slower (docs/envs.md, Speed)
            act = np.minimum(np.maximum(actions, self._action_low), self._action_high)
            old = self.position.take(c, axis=0)
            pos, hdg, spd = bicycle_step(
                old, self.heading[c], self.speed[c], act[:, 0], act[:, 1], ct.length, dt, cfg.v_max
            )
            move = pos - old
            motion = np.arctan2(move[:, 1], move[:, 0])  # the direction of travel
            self.velocity[c, 0] = spd * np.cos(motion)
            self.velocity[c, 1] = spd * np.sin(motion)
            self.position[c] = pos
            self.heading[c], self.speed[c] = hdg, spd
            self.action[c] = act
            s_c = self.s[c]
            s_new, self.lateral[c] = paths.project_flat(ct.base, ct.last_segment, pos, s_c)
            progress[c] = s_new - s_c
            self.s[c] = s_new
            goal[c] = s_new >= ct.goal_at
            if self.drivable is not None:
                offroad[c] = ~self.drivable.contains(pos)

        if replay is not None:
            q, qpos, qhdg, qvel = replay
            self.position[q], self.velocity[q], self.heading[q] = qpos, qvel, qhdg
            self.speed[q] = np.linalg.norm(qvel, axis=-1)

        if len(idm_slots) and np.count_nonzero(left):
            self.remove(left.nonzero()[0])

        hit_controlled, hit_traffic = self._collisions()
        self.frame += 1
        collided = hit_controlled | hit_traffic
        return StepEvents(collided, offroad, goal, progress, left, hit_controlled, hit_traffic)
