"""The oracle forecaster: the simulator's own future of every vehicle, in the forecast layout.

At every frame the :class:`OracleStream` copies the simulator's state (the world's arrays and
the environment's random generator; the map and its tables are shared, read-only) and rolls the
copy forward ``F`` steps (30, 3 s) with the simulator's own rules. What moves whom in that
rollout is what "oracle" means here:

- **Background (IDM) vehicles** follow their own model, as in the real episode: car following,
  giving way at conflict points, leaving at their path's end; new background vehicles spawn
  from the copied random generator exactly as the environment would spawn them. So their
  oracle future *is* their real future whenever the controlled agents drive as assumed below
  (a test checks it against a logged episode).
- **Controlled agents** have no fixed future: theirs is the learning policy's, which samples
  actions. In the rollout they follow one fixed rule, :func:`route_following_actions`: pure
  pursuit on their route's centerline the lane keeper's look-ahead
  (:data:`envs.lane_keeping.LOOK_AHEAD`, 6 m) ahead, at their current speed
  (acceleration 0).
  Their oracle forecast is therefore "where this agent goes if it keeps its speed along its
  route", and the background vehicles' forecasts are their reactions to agents driving so.
  An agent that collides, leaves the road or reaches its goal in the rollout is taken off the
  map there, as the environment does.

A vehicle that leaves the map within the horizon (its path's end, a crash) keeps its last
position for the rest of the forecast. The forecast has ``K`` modes (default 6, the HPNet layout):
mode 0 is the rollout with probability 1, the others have probability 0 (and, in the observation,
zero trajectories: :func:`hpnet_marl.observation.neighbour_forecasts` empties every mode of
probability 0), so a policy reads the oracle through the same spec as HPNet's forecasts.

Use it like any forecaster::

    env = make_env("intersection_v0", OracleForecaster(), num_agents=4)

It needs the live :class:`envs.sim.env.DrivingEnv` (its world, its scenario and its random
generator are copied each frame: :func:`copy_state`), which the forecast provider hands it at
every episode start
(:meth:`OracleStream.bind`). Numpy only: nothing here touches torch.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from envs.lane_keeping import LOOK_AHEAD
from envs.scene import Scene
from envs.sim.world import Kind, World
from hpnet_marl.streams import JointForecast


def route_following_actions(world: World, slots: np.ndarray) -> np.ndarray:
    """The oracle's rule for controlled vehicles: ``[C, 2]`` actions (acceleration 0,
    pure-pursuit steering ``atan(2 L y / d^2)`` to the point :data:`~envs.lane_keeping.LOOK_AHEAD`
    metres ahead of
    the vehicle's projection on its route, ``(x, y)`` in its frame, ``d`` its distance).

    Args:
        world: the world.
        slots: ``[C]`` controlled slots.
    """
    slots = np.asarray(slots, dtype=np.int64)
    out = np.zeros((len(slots), 2))
    if not len(slots):
        return out
    path = world.path[slots]
    s = np.minimum(world.s[slots] + LOOK_AHEAD, world.paths.length[path])
    target, _ = world.paths.interpolate(path, s)
    d = target - world.position[slots]
    cos, sin = np.cos(world.heading[slots]), np.sin(world.heading[slots])
    x, y = cos * d[:, 0] + sin * d[:, 1], -sin * d[:, 0] + cos * d[:, 1]
    out[:, 1] = np.arctan(2.0 * y * world.length[slots] / np.maximum(x * x + y * y, 1e-6))
    return out


def copy_state(obj: Any, shared: tuple[str, ...] = ()) -> Any:
    """A shallow copy of ``obj`` with each of its numpy array attributes copied (except those
    named in ``shared``): enough to step a copy of a :class:`~envs.sim.world.World` or a
    scenario without touching the original, whose other attributes (paths, maps, logs, the
    cached tables) the simulator only reads or replaces, never changes in place."""
    out = copy.copy(obj)
    for name, value in vars(obj).items():
        if isinstance(value, np.ndarray) and name not in shared:
            setattr(out, name, value.copy())
    return out


def copy_world(world: World) -> World:
    """A copy of ``world`` that can be stepped without touching it: every state array copied,
    the paths, drivable area, conflict table and the cached tables (read-only) shared."""
    return copy_state(world, shared=("conflicts",))


def simulate_future(env: Any, horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll a copy of ``env``'s simulator ``horizon`` steps forward (module docstring).

    Args:
        env: a :class:`envs.sim.env.DrivingEnv` after ``reset`` (``unwrapped``).
        horizon: ``F`` steps.

    Returns:
        ``track_ids [N]`` (int64, the vehicles on the map now, by slot), ``positions [N, F, 2]``
        metres (map frame; a vehicle gone keeps its last position) and ``present [N, F]`` bool
        (the vehicle was still on the map at that step).
    """
    world = copy_world(env.world)
    rng = copy.deepcopy(env._rng)
    scenario = copy_state(env.scenario)  # a log replay's cursor and slot tables move
    slots_now = np.flatnonzero(world.active)
    track_ids = world.track_id[slots_now].copy()
    positions = np.empty((len(slots_now), horizon, 2))
    present = np.zeros((len(slots_now), horizon), dtype=bool)
    last = world.position[slots_now].copy()
    agents = np.asarray(env._slots, dtype=np.int64).copy()
    for f in range(horizon):
        ev = world.step(agents, route_following_actions(world, agents), scenario.replay(world))
        # as DrivingEnv.step: ended agents and crashed background vehicles leave the map
        term = ev.collided[agents] | ev.offroad[agents] | ev.goal[agents]
        gone = agents[term]
        if np.count_nonzero(ev.collided):
            crashed = ev.collided & world.active & (world.kind == int(Kind.IDM))
            gone = np.concatenate([gone, crashed.nonzero()[0]])
        world.remove(gone)
        agents = agents[~term]
        scenario.maintain(world, rng)
        here = world.active[slots_now] & (world.track_id[slots_now] == track_ids)
        last = np.where(here[:, None], world.position[slots_now], last)
        positions[:, f] = last
        present[:, f] = here
    return track_ids, positions, present


class OracleStream:
    """The oracle's per-environment stream (module docstring).

    Args:
        num_modes: ``K`` of the forecast (mode 0 the rollout, the rest probability 0).
        horizon: ``F``.
    """

    num_frames = 1

    def __init__(self, num_modes: int = 6, horizon: int = 30) -> None:
        if num_modes < 1 or horizon < 1:
            raise ValueError(f"num_modes and horizon must be >= 1, got {num_modes}, {horizon}")
        self.num_modes = num_modes
        self.horizon = horizon
        self.env: Any | None = None
        self._probs = np.zeros(num_modes, dtype=np.float32)
        self._probs[0] = 1.0

    def bind(self, env: Any) -> None:
        """Take the simulator to roll forward (``env.unwrapped``, a ``DrivingEnv``).

        Raises:
            TypeError: ``env`` is not a simulator environment of :mod:`envs`.
        """
        raw = getattr(env, "unwrapped", env)
        missing = [n for n in ("world", "scenario", "_rng", "_slots") if not hasattr(raw, n)]
        if missing:
            raise TypeError(
                f"the oracle forecaster needs an envs simulator environment (envs.sim.env."
                f"DrivingEnv); {type(raw).__name__} has no {', '.join(missing)}"
            )
        self.env = raw

    def reset(self) -> None:
        """Nothing cached between frames."""

    def step(self, scene: Scene) -> JointForecast:
        if self.env is None:
            raise RuntimeError("OracleStream.step before bind(env): the oracle needs the simulator")
        track_ids, positions, _ = simulate_future(self.env, self.horizon)
        trajectory = np.broadcast_to(positions, (self.num_modes, *positions.shape))
        return JointForecast(
            track_ids=tuple(str(t) for t in track_ids),
            trajectory=trajectory.astype(np.float32),
            probs=self._probs.copy(),
            valid=np.ones(len(track_ids), dtype=bool),
        )

    def cache_len(self) -> int:
        return 0


class OracleForecaster:
    """The oracle as a forecaster for :class:`hpnet_marl.ForecastObservation`,
    :class:`hpnet_marl.ForecastWrapper` and :func:`hpnet_marl.make_env` (module docstring).
    Not a scene-batch module: it reads the live simulator, not a batch of scenes.

    Args:
        num_modes: ``K`` (default 6, HPNet's: the same observation spec).
        horizon: ``F`` (default 30 frames, 3 s).
    """

    def __init__(self, num_modes: int = 6, horizon: int = 30) -> None:
        OracleStream(num_modes, horizon)  # check the arguments now
        self.num_modes = num_modes
        self.horizon = horizon

    def stream(self, streaming: bool = True) -> OracleStream:
        """A new stream (``streaming`` is irrelevant: every frame is a fresh rollout)."""
        return OracleStream(self.num_modes, self.horizon)
