"""Scenes to scene-batch tensors: :func:`scene_to_sample` and :func:`collate_scenes`.

The keys, shapes, dtypes and frames are those of :mod:`prediction.batch`. Per-map work
(resampling every lanelet's centerline, the lane relation matrix) is done once per
:class:`envs.LaneGraph` object and reused for every scene on that map.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree
from tensordict import NonTensorStack, TensorDict
from torch.nn.utils.rnn import pad_sequence

from envs.lanegraph import LaneGraph
from envs.scene import Scene
from prediction.batch import (
    FUTURE_STEPS,
    HISTORY_STEPS,
    LANE_POINTS,
    LANE_SUBTYPES,
    RELATION_LEFT,
    RELATION_PREDECESSOR,
    RELATION_RIGHT,
    RELATION_SUCCESSOR,
)

_OTHER_SUBTYPE = LANE_SUBTYPES.index("other")

SAMPLE_VERSION = 2
"""Version of what :func:`scene_to_sample` computes; bump it when its output changes, so that
preprocessing caches (:mod:`prediction.dataset`) are rebuilt. 2: ``lane.left_bound`` and
``lane.right_bound`` added."""

_TARGET_FRAMES = (
    torch.arange(HISTORY_STEPS)[:, None] + 1 + torch.arange(FUTURE_STEPS)[None, :]
)  # [T, F]: frame index of future step f of history step t


def future_targets(
    position: torch.Tensor, valid: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The targets of every history step: frames ``t+1 .. t+FUTURE_STEPS`` of step ``t``.

    Args:
        position: ``[N, T_all, 2]`` scene-frame positions, ``T_all >= HISTORY_STEPS +
            FUTURE_STEPS``.
        valid: ``[N, T_all]`` bool.

    Returns:
        ``([N, HISTORY_STEPS, FUTURE_STEPS, 2] target, [N, HISTORY_STEPS, FUTURE_STEPS] valid)``.
    """
    return position[:, _TARGET_FRAMES], valid[:, _TARGET_FRAMES]


@dataclass(frozen=True)
class LaneTable:
    """Every lanelet of one map as arrays, in the map's lanelet order (``L`` lanelets).

    Attributes:
        points: ``[L, LANE_POINTS, 2]`` float64, centerline resampled by arc length, map metres.
        left_bound: ``[L, LANE_POINTS, 2]`` float64, the left bound resampled likewise (in the
            driving direction, as :class:`envs.lanegraph.Lanelet` stores it), map metres.
        right_bound: ``[L, LANE_POINTS, 2]`` float64, the right bound likewise.
        position: ``[L, 2]`` float64, centerline point at half length, map metres.
        heading: ``[L]`` float64, centerline direction at that point, radians.
        length: ``[L]`` float64, metres (the lanelet's ``length``).
        type: ``[L]`` int64, :data:`LANE_SUBTYPES` index.
        relation: ``[L, L]`` int64, relation codes of :mod:`prediction.batch`.
        vertices: ``[V, 2]`` float64, every centerline vertex of every lanelet, map metres.
        vertex_lane: ``[V]`` int64, the lanelet index of each vertex.
    """

    points: np.ndarray
    left_bound: np.ndarray
    right_bound: np.ndarray
    position: np.ndarray
    heading: np.ndarray
    length: np.ndarray
    type: np.ndarray
    relation: np.ndarray
    vertices: np.ndarray
    vertex_lane: np.ndarray


_TABLES: weakref.WeakKeyDictionary[LaneGraph, LaneTable] = weakref.WeakKeyDictionary()


def resample_polyline(line: np.ndarray, fractions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points at given fractions of a polyline's arc length, and its direction there.

    Args:
        line: ``[P, 2]`` vertices, ``P >= 1``.
        fractions: ``[S]`` values in ``[0, 1]``.

    Returns:
        ``([S, 2] points, [S] directions in radians)``. The direction is that of the segment
        the point lies on (the following segment at a vertex, the last one at the end); a
        polyline of zero length gives its first point and direction 0.
    """
    seg = np.diff(line, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    keep = seg_len > 0
    if not keep.any():
        return np.repeat(line[:1], len(fractions), axis=0), np.zeros(len(fractions))
    seg, seg_len, seg_start = seg[keep], seg_len[keep], line[:-1][keep]
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    s = np.clip(fractions, 0.0, 1.0) * cum[-1]
    idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg_len) - 1)
    alpha = (s - cum[idx]) / seg_len[idx]
    points = seg_start[idx] + alpha[:, None] * seg[idx]
    return points, np.arctan2(seg[idx, 1], seg[idx, 0])


def lane_table(graph: LaneGraph) -> LaneTable:
    """The :class:`LaneTable` of a map (map metres), computed on first use and cached per graph
    object (weakly: it goes when the graph does)."""
    table = _TABLES.get(graph)
    if table is not None:
        return table
    lanelets = list(graph.lanelets.values())
    count = len(lanelets)
    index = {lanelet.id: i for i, lanelet in enumerate(lanelets)}
    fractions = np.append(np.linspace(0.0, 1.0, LANE_POINTS), 0.5)
    points = np.zeros((count, LANE_POINTS, 2))
    bounds = np.zeros((2, count, LANE_POINTS, 2))  # left, right
    position = np.zeros((count, 2))
    heading = np.zeros(count)
    relation = np.zeros((count, count), dtype=np.int64)
    for i, lanelet in enumerate(lanelets):
        pts, directions = resample_polyline(np.asarray(lanelet.centerline, float), fractions)
        points[i], position[i], heading[i] = pts[:-1], pts[-1], directions[-1]
        for side, line in enumerate((lanelet.left_bound, lanelet.right_bound)):
            bounds[side, i] = resample_polyline(np.asarray(line, float), fractions[:-1])[0]
        for other in lanelet.predecessors:
            if other in index:
                relation[i, index[other]] = RELATION_PREDECESSOR
                relation[index[other], i] = RELATION_SUCCESSOR
        for other in lanelet.successors:
            if other in index:
                relation[i, index[other]] = RELATION_SUCCESSOR
                relation[index[other], i] = RELATION_PREDECESSOR
    # Neighbours last, so they win over a (rare) simultaneous predecessor/successor relation.
    for i, lanelet in enumerate(lanelets):
        if lanelet.left in index:
            relation[i, index[lanelet.left]] = RELATION_LEFT
        if lanelet.right in index:
            relation[i, index[lanelet.right]] = RELATION_RIGHT
    subtypes = {name: k for k, name in enumerate(LANE_SUBTYPES)}
    vertices = [np.asarray(lanelet.centerline, float).reshape(-1, 2) for lanelet in lanelets]
    table = LaneTable(
        points=points,
        left_bound=bounds[0],
        right_bound=bounds[1],
        position=position,
        heading=heading,
        length=np.array([lanelet.length for lanelet in lanelets], dtype=float),
        type=np.array([subtypes.get(x.subtype, _OTHER_SUBTYPE) for x in lanelets], np.int64),
        relation=relation,
        vertices=np.concatenate(vertices) if vertices else np.zeros((0, 2)),
        vertex_lane=np.repeat(np.arange(count), [len(v) for v in vertices]).astype(np.int64),
    )
    _TABLES[graph] = table
    return table


_lane_table = lane_table  # the name prediction/streaming.py imports; use lane_table


def _track_id_number(track_id: str, scene: Scene) -> int:
    """``"12"`` -> 12, ``"P4"`` -> -4."""
    text = track_id.strip()
    try:
        return -int(text[1:]) if text[:1] in ("P", "p") else int(text)
    except ValueError:
        raise ValueError(
            f"scene {scene.scenario!r} case {scene.case_id}: track id {track_id!r} is neither "
            "an integer nor 'P' followed by an integer"
        ) from None


def _scene_origin(scene: Scene, last_history: int) -> np.ndarray:
    """``[2]`` float64: mean valid position at frame ``last_history`` (or, when no agent is
    observed then, over all valid history frames)."""
    agents = scene.agents
    at_last = agents.valid[:, last_history]
    if at_last.any():
        return agents.position[at_last, last_history].mean(axis=0)
    history = agents.valid[:, : last_history + 1]
    if history.any():
        return agents.position[:, : last_history + 1][history].mean(axis=0)
    raise ValueError(
        f"scene {scene.scenario!r} case {scene.case_id}: no agent is observed in the "
        f"first {last_history + 1} frames, so the scene has no origin"
    )


def _select_lanes(
    table: LaneTable, history_positions: np.ndarray, lane_radius: float | None
) -> np.ndarray:
    """Indices of the lanelets with a centerline vertex within ``lane_radius`` of a position.

    Args:
        table: the map.
        history_positions: ``[Q, 2]`` valid agent history positions, map metres.
        lane_radius: metres; None selects every lanelet.
    """
    count = table.length.shape[0]
    if lane_radius is None or math.isinf(lane_radius) or len(table.vertices) == 0:
        return np.arange(count)
    if len(history_positions) == 0:
        return np.zeros(0, dtype=np.int64)
    distance, _ = cKDTree(history_positions).query(
        table.vertices, k=1, distance_upper_bound=lane_radius
    )
    near = np.zeros(count, dtype=bool)
    near[table.vertex_lane[distance <= lane_radius]] = True
    return np.flatnonzero(near)


def scene_to_sample(
    scene: Scene, *, lane_radius: float | None = 100.0, with_future: bool | None = None
) -> TensorDict:
    """One scene as a scene-batch sample (``batch_size=[]``, keys of :mod:`prediction.batch`).

    The scene frame's origin is the mean position of the agents observed at the last history
    frame (frame ``HISTORY_STEPS - 1``, or the last frame of a shorter scene). Lanes are the
    map's lanelets (in map order) that have a centerline vertex within ``lane_radius`` metres of
    any valid agent position of the history frames.

    Args:
        scene: the scene; all of its ``T_all`` frames are kept.
        lane_radius: metres; None keeps every lanelet of the map.
        with_future: whether to build ``agent.target`` / ``agent.target_valid`` (history step
            ``t`` gets frames ``t+1 .. t+FUTURE_STEPS``). None: when the scene has at least
            ``HISTORY_STEPS + FUTURE_STEPS`` frames.

    Raises:
        ValueError: ``with_future`` asked of a scene that is too short, a track id that is not
            a number (or ``P`` + number), or a scene with no agent observed in its history.
    """
    agents = scene.agents
    num_frames = agents.num_frames
    needed = HISTORY_STEPS + FUTURE_STEPS
    if with_future is None:
        with_future = num_frames >= needed
    if with_future and num_frames < needed:
        raise ValueError(
            f"scene {scene.scenario!r} case {scene.case_id}: targets need {needed} frames, "
            f"the scene has {num_frames}"
        )
    last_history = min(HISTORY_STEPS, num_frames) - 1
    origin = _scene_origin(scene, last_history)
    valid = np.asarray(agents.valid, dtype=bool)
    position = np.where(valid[..., None], agents.position - origin, 0.0).astype(np.float32)
    velocity = np.where(valid[..., None], agents.velocity, 0.0).astype(np.float32)
    heading = np.where(valid, agents.heading, 0.0).astype(np.float32)

    agent = {
        "position": torch.from_numpy(position),
        "velocity": torch.from_numpy(velocity),
        "heading": torch.from_numpy(heading),
        "valid": torch.from_numpy(valid.copy()),
        "length": torch.from_numpy(np.asarray(agents.length, np.float32)),
        "width": torch.from_numpy(np.asarray(agents.width, np.float32)),
        "type": torch.from_numpy(np.asarray(agents.agent_type, np.int64)),
        "track_id": torch.tensor(
            [_track_id_number(x, scene) for x in agents.track_ids], dtype=torch.int64
        ),
        "mask": torch.ones(agents.num_agents, dtype=torch.bool),
        "predict": torch.from_numpy(np.asarray(agents.predict, bool).copy()),
        "interest": torch.from_numpy(np.asarray(agents.interest, bool).copy()),
    }
    if with_future:
        agent["target"], agent["target_valid"] = future_targets(agent["position"], agent["valid"])

    table = lane_table(scene.lane_graph)
    history_valid = valid[:, : last_history + 1]
    history_positions = np.asarray(agents.position)[:, : last_history + 1][history_valid]
    sel = _select_lanes(table, history_positions, lane_radius)
    lane = {
        "position": torch.from_numpy((table.position[sel] - origin).astype(np.float32)),
        "heading": torch.from_numpy(table.heading[sel].astype(np.float32)),
        "length": torch.from_numpy(table.length[sel].astype(np.float32)),
        "type": torch.from_numpy(table.type[sel]),
        "points": torch.from_numpy((table.points[sel] - origin).astype(np.float32)),
        "left_bound": torch.from_numpy((table.left_bound[sel] - origin).astype(np.float32)),
        "right_bound": torch.from_numpy((table.right_bound[sel] - origin).astype(np.float32)),
        "mask": torch.ones(len(sel), dtype=torch.bool),
        "relation": torch.from_numpy(table.relation[np.ix_(sel, sel)]),
    }
    sample = TensorDict(
        {
            "origin": torch.from_numpy(np.asarray(origin, np.float64)),
            "case_id": torch.tensor(-1 if scene.case_id is None else scene.case_id),
            "agent": TensorDict(agent, batch_size=[agents.num_agents]),
            "lane": TensorDict(lane, batch_size=[len(sel)]),
        },
        batch_size=[],
    )
    sample["scenario"] = scene.scenario
    return sample


def _pad_relations(relations: list[torch.Tensor], size: int) -> torch.Tensor:
    """Zero-padded stack ``[B, size, size]`` of square ``[m_b, m_b]`` relation matrices."""
    out = relations[0].new_zeros((len(relations), size, size))
    for b, relation in enumerate(relations):
        m = relation.shape[0]
        out[b, :m, :m] = relation
    return out


def collate_scenes(samples: list[TensorDict]) -> TensorDict:
    """Samples of :func:`scene_to_sample` as one scene batch (``batch_size=[B]``).

    Agents are padded to the largest ``N``, lanes to the largest ``M``; padding is zero
    (``mask`` False, relation 0 = none). Usable as a DataLoader ``collate_fn``.

    Raises:
        ValueError: no samples, samples with different ``T_all``, or with and without targets.
    """
    if not samples:
        raise ValueError("collate_scenes: got no samples")
    frames = {int(s["agent", "valid"].shape[-1]) for s in samples}
    if len(frames) > 1:
        raise ValueError(f"collate_scenes: samples have different frame counts {sorted(frames)}")
    agent_keys = sorted(samples[0]["agent"].keys())
    lane_keys = sorted(set(samples[0]["lane"].keys()) - {"relation"})
    for i, sample in enumerate(samples):
        if sorted(sample["agent"].keys()) != agent_keys:
            raise ValueError(
                f"collate_scenes: sample {i} has agent keys {sorted(sample['agent'].keys())}, "
                f"sample 0 has {agent_keys} (mixing samples with and without targets?)"
            )
    num_agents = max(s["agent"].batch_size[0] for s in samples)
    num_lanes = max(s["lane"].batch_size[0] for s in samples)
    agent = {
        key: pad_sequence([s["agent", key] for s in samples], batch_first=True)
        for key in agent_keys
    }
    lane = {
        key: pad_sequence([s["lane", key] for s in samples], batch_first=True) for key in lane_keys
    }
    lane["relation"] = _pad_relations([s["lane", "relation"] for s in samples], num_lanes)
    batch_size = len(samples)
    batch = TensorDict(
        {
            "origin": torch.stack([s["origin"] for s in samples]),
            "case_id": torch.stack([s["case_id"] for s in samples]),
            "agent": TensorDict(agent, batch_size=[batch_size, num_agents]),
            "lane": TensorDict(lane, batch_size=[batch_size, num_lanes]),
        },
        batch_size=[batch_size],
    )
    batch["scenario"] = NonTensorStack(*[s["scenario"] for s in samples])
    return batch
