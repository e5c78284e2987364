"""Plausible synthetic scenes for tests and benchmarks.

:func:`random_lane_graph` builds a small road directly as a :class:`envs.LaneGraph`: ``num_lanes``
parallel lanes that follow one straight or circular reference path, each a chain of
``num_segments`` lanelets with successor / predecessor / left / right relations.
:func:`random_scene` puts cars on it that drive along their lanes with smooth lateral wander and
position noise, and a few pedestrians that walk across; some agents enter late or leave early.
:func:`random_batch` turns several such scenes into a collated scene batch
(:mod:`prediction.batch`). Everything is drawn from the ``numpy.random.Generator`` passed in, so
a seed reproduces a scene exactly.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

import numpy as np
from tensordict import TensorDict

from envs.lanegraph import LaneGraph, Lanelet
from envs.scene import DT, Agents, AgentType, Scene

_POINT_SPACING = 2.0
"""Metres between two centerline vertices of a synthetic lanelet."""


def _reference_path(
    s: np.ndarray, start: np.ndarray, yaw0: float, curvature: float
) -> tuple[np.ndarray, np.ndarray]:
    """Points and unit left normals of a circular arc (a straight line when curvature is 0).

    Args:
        s: ``[...]`` arc lengths along the path, metres.
        start: ``[2]`` the path's start point, metres.
        yaw0: direction at the start, radians.
        curvature: 1 / radius in 1/m, positive turning left.

    Returns:
        ``([..., 2] points, [..., 2] unit normals pointing left of the driving direction)``.
    """
    yaw = yaw0 + curvature * s
    if abs(curvature) < 1e-9:
        dx, dy = s * np.cos(yaw0), s * np.sin(yaw0)
    else:
        dx = (np.sin(yaw) - np.sin(yaw0)) / curvature
        dy = (np.cos(yaw0) - np.cos(yaw)) / curvature
    points = start + np.stack([dx, dy], axis=-1)
    normals = np.stack([-np.sin(yaw), np.cos(yaw)], axis=-1)
    return points, normals


def _lane_offset(lane: int, num_lanes: int, lane_width: float) -> float:
    """Lateral offset of lane ``lane`` (0 = rightmost) from the reference path, metres."""
    return (lane - (num_lanes - 1) / 2.0) * lane_width


@dataclass(frozen=True, eq=False)
class Road:
    """The reference path of a synthetic road and its lane layout.

    Attributes:
        start: ``[2]`` start point of the reference path, metres.
        yaw0: direction at the start, radians.
        curvature: 1/m, positive turning left (0 straight).
        num_lanes: parallel lanes.
        lane_width: metres.
        length: reference-path length, metres.
    """

    start: np.ndarray
    yaw0: float
    curvature: float
    num_lanes: int
    lane_width: float
    length: float


@dataclass(frozen=True, eq=False)
class SyntheticLaneGraph(LaneGraph):
    """A :class:`LaneGraph` that also knows its synthetic :class:`Road`, so agents can follow it."""

    road: Road = field(kw_only=True)


def _lanelet_id(lane: int, segment: int) -> int:
    return 1000 + 100 * lane + segment


def random_lane_graph(
    rng: np.random.Generator,
    *,
    num_lanes: int = 3,
    num_segments: int = 4,
    segment_length: float = 30.0,
    lane_width: float = 3.5,
    curvature: float | None = None,
    name: str = "synthetic",
) -> SyntheticLaneGraph:
    """A road of parallel lanes along one reference path, as a :class:`LaneGraph`.

    Lane ``k`` (0 = rightmost) is a chain of ``num_segments`` lanelets with ids
    ``1000 + 100 k + j`` (``j`` = segment); lane ``k + 1`` is its left neighbour.

    Args:
        rng: the random source (start point, direction and, when not given, curvature).
        num_lanes: parallel lanes, at least 1.
        num_segments: lanelets per lane, at least 1.
        segment_length: reference-path length of one lanelet, metres.
        lane_width: metres.
        curvature: 1/m (0 straight); drawn uniformly in ``[-0.01, 0.01]`` when None.
        name: the map name.
    """
    if num_lanes < 1 or num_segments < 1:
        raise ValueError(
            f"num_lanes and num_segments must be >= 1, got {num_lanes}, {num_segments}"
        )
    kappa = float(rng.uniform(-0.01, 0.01)) if curvature is None else float(curvature)
    start = rng.uniform(-500.0, 500.0, size=2)
    yaw0 = float(rng.uniform(-np.pi, np.pi))
    per_segment = max(2, round(segment_length / _POINT_SPACING) + 1)
    lanelets: dict[int, Lanelet] = {}
    for lane in range(num_lanes):
        offset = _lane_offset(lane, num_lanes, lane_width)
        for seg in range(num_segments):
            s = np.linspace(seg * segment_length, (seg + 1) * segment_length, per_segment)
            ref, normal = _reference_path(s, start, yaw0, kappa)
            center = ref + offset * normal
            lanelet_id = _lanelet_id(lane, seg)
            lanelets[lanelet_id] = Lanelet(
                id=lanelet_id,
                centerline=center,
                left_bound=center + 0.5 * lane_width * normal,
                right_bound=center - 0.5 * lane_width * normal,
                length=float(np.linalg.norm(np.diff(center, axis=0), axis=1).sum()),
                type="lanelet",
                subtype="road",
                successors=(_lanelet_id(lane, seg + 1),) if seg + 1 < num_segments else (),
                predecessors=(_lanelet_id(lane, seg - 1),) if seg > 0 else (),
                left=_lanelet_id(lane + 1, seg) if lane + 1 < num_lanes else None,
                right=_lanelet_id(lane - 1, seg) if lane > 0 else None,
            )
    road = Road(start, yaw0, kappa, num_lanes, lane_width, num_segments * segment_length)
    return SyntheticLaneGraph(name=name, lanelets=lanelets, road=road)


def _held_heading(velocity: np.ndarray, min_speed: float = 0.5) -> np.ndarray:
    """``[N, T]`` direction of ``[N, T, 2]`` velocities, held while slower than ``min_speed``
    (the first moving frame's direction before it; 0 for an agent that never moves)."""
    heading = np.arctan2(velocity[..., 1], velocity[..., 0])
    moving = np.hypot(velocity[..., 0], velocity[..., 1]) >= min_speed
    frames = np.arange(heading.shape[1])
    last = np.maximum.accumulate(np.where(moving, frames, -1), axis=1)
    first = np.argmax(moving, axis=1)[:, None]
    source = np.where(last >= 0, last, first)
    held = np.take_along_axis(heading, source, axis=1)
    return np.where(moving.any(axis=1, keepdims=True), held, 0.0)


def random_scene(
    rng: np.random.Generator,
    num_agents: int,
    num_frames: int = 40,
    *,
    lane_graph: SyntheticLaneGraph | None = None,
    pedestrian_fraction: float = 0.1,
    partial_fraction: float = 0.2,
    position_noise: float = 0.05,
    scenario: str = "synthetic",
    case_id: int | None = 0,
) -> Scene:
    """A scene of ``num_agents`` agents over ``num_frames`` frames on a synthetic road.

    Cars drive along a lane (speed 3-12 m/s with a small constant acceleration, stopping at 0,
    and a smooth lateral wander of up to 0.4 m); pedestrians walk at about 1.3 m/s across the
    road. Velocities and headings are those of the smooth motion (headings held while slower
    than 0.5 m/s); positions then get Gaussian noise. About ``partial_fraction`` of the agents
    enter late or leave early (but every agent is observed for at least 2 frames, and agent 0
    at every frame).
    Agents observed at every frame are ``predict``-ed; agent 0 is always one of them.

    Args:
        rng: the random source.
        num_agents: at least 1.
        num_frames: at least 2.
        lane_graph: a map made by :func:`random_lane_graph` (a new one is drawn when None).
        pedestrian_fraction: probability of each agent (but agent 0) being a pedestrian.
        partial_fraction: probability of each agent (but agent 0) not being observed throughout.
        position_noise: standard deviation of the position noise, metres.
        scenario: the scene's scenario name.
        case_id: the scene's case id.
    """
    if num_agents < 1 or num_frames < 2:
        raise ValueError(
            f"need num_agents >= 1 and num_frames >= 2, got {num_agents}, {num_frames}"
        )
    graph = random_lane_graph(rng) if lane_graph is None else lane_graph
    road = graph.road
    start, yaw0, kappa = road.start, road.yaw0, road.curvature
    num_lanes, lane_width, road_length = road.num_lanes, road.lane_width, road.length
    t = np.arange(num_frames) * DT
    duration = t[-1]

    is_ped = rng.random(num_agents) < pedestrian_fraction
    is_ped[0] = False
    position = np.zeros((num_agents, num_frames, 2))
    for n in range(num_agents):
        if is_ped[n]:
            s_cross = rng.uniform(0.2, 0.8) * road_length
            centre, normal = _reference_path(np.array(s_cross), start, yaw0, kappa)
            direction = normal * rng.choice([-1.0, 1.0])
            speed = rng.uniform(1.0, 1.6)
            lateral = -0.5 * num_lanes * lane_width - 2.0 + speed * t
            position[n] = centre + lateral[:, None] * direction
        else:
            speed = rng.uniform(3.0, 12.0)
            accel = rng.uniform(-1.0, 1.0)
            v = np.maximum(speed + accel * t, 0.0)
            s0 = rng.uniform(0.0, max(road_length - 12.0 * duration, 1.0))
            s = s0 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * DT)])
            lane = int(rng.integers(num_lanes))
            wander = 0.4 * np.sin(rng.uniform(0.2, 1.0) * t + rng.uniform(0, 2 * np.pi))
            ref, normal = _reference_path(s, start, yaw0, kappa)
            offset = _lane_offset(lane, num_lanes, lane_width) + wander
            position[n] = ref + offset[:, None] * normal
    velocity = np.gradient(position, DT, axis=1)
    heading = _held_heading(velocity)
    position += rng.normal(0.0, position_noise, size=position.shape)

    valid = np.ones((num_agents, num_frames), dtype=bool)
    partial = rng.random(num_agents) < partial_fraction
    partial[0] = False
    for n in np.flatnonzero(partial):
        first = int(rng.integers(0, num_frames - 1))
        last = int(rng.integers(first + 1, num_frames))
        valid[n, :first] = False
        valid[n, last + 1 :] = False
    position[~valid] = 0.0
    velocity[~valid] = 0.0
    heading[~valid] = 0.0

    car_ids = iter(range(1, num_agents + 1))
    ped_ids = iter(range(1, num_agents + 1))
    track_ids = tuple(f"P{next(ped_ids)}" if p else str(next(car_ids)) for p in is_ped)
    length = np.where(is_ped, 1.0, rng.uniform(4.0, 5.2, size=num_agents))
    width = np.where(is_ped, 1.0, rng.uniform(1.7, 2.1, size=num_agents))
    agents = Agents(
        track_ids=track_ids,
        agent_type=np.where(is_ped, AgentType.PEDESTRIAN_BICYCLE, AgentType.CAR).astype(np.int8),
        position=position,
        velocity=velocity,
        heading=heading,
        valid=valid,
        length=length,
        width=width,
        predict=valid.all(axis=1),
        interest=np.zeros(num_agents, dtype=bool),
    )
    return Scene(
        scenario=scenario,
        lane_graph=graph,
        agents=agents,
        frame_ids=np.arange(1, num_frames + 1, dtype=np.int64),
        case_id=case_id,
    )


def random_batch(
    rng: np.random.Generator,
    batch_size: int = 2,
    num_agents: int | tuple[int, int] = 8,
    num_frames: int = 40,
    **scene_kwargs: object,
) -> TensorDict:
    """A collated scene batch (``batch_size=[batch_size]``) of :func:`random_scene` scenes.

    Args:
        rng: the random source.
        batch_size: scenes.
        num_agents: agents per scene, or an inclusive ``(low, high)`` range to draw from (so
            the batch has agent padding).
        num_frames: frames per scene (40 gives targets).
        scene_kwargs: passed on to :func:`random_scene`.
    """
    from prediction.data import collate_scenes, scene_to_sample

    samples = []
    for b in range(batch_size):
        n = (
            int(rng.integers(num_agents[0], num_agents[1] + 1))
            if isinstance(num_agents, tuple)
            else num_agents
        )
        kwargs = {"case_id": b, **scene_kwargs}
        samples.append(scene_to_sample(random_scene(rng, n, num_frames, **kwargs)))
    return collate_scenes(samples)


def two_map_scenes(num_scenes: int, num_agents: int, num_frames: int, seed: int = 2) -> list[Scene]:
    """``num_scenes`` fully observed scenes of ``num_agents`` agents over ``num_frames`` frames,
    alternately on two synthetic maps (the default road of :func:`random_lane_graph`, and one of 2
    lanes and 5 segments): the batched-streaming scenes of the benchmarks."""
    rng = np.random.default_rng(seed)
    graphs = [random_lane_graph(rng), random_lane_graph(rng, num_lanes=2, num_segments=5)]
    return [
        random_scene(rng, num_agents, num_frames, lane_graph=graphs[b % 2], partial_fraction=0.0)
        for b in range(num_scenes)
    ]


def stream_case(text: str) -> tuple[int, int]:
    """``"BxN"`` (``B`` streams of :func:`two_map_scenes` with ``N`` agents each) as ``(B, N)``:
    the ``--cases`` type of the streaming benchmarks.

    Raises:
        argparse.ArgumentTypeError: not two positive integers joined by ``x``.
    """
    try:
        batch, agents = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"a case is BxN (streams x agents), e.g. 8x16; got {text!r}"
        ) from None
    if batch < 1 or agents < 1:
        raise argparse.ArgumentTypeError(f"a case needs B, N >= 1; got {text!r}")
    return batch, agents
