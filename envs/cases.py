"""Case files of the INTERACTION multi-agent challenge, read into and written from Scenes.

A case file holds many 4-second cases of one scenario, one row per case, agent and frame:

- ``train/<scenario>_train.csv`` and ``val/<scenario>_val.csv``: the columns
  :data:`CASE_COLUMNS` (40 frames per case: 10 observed, 30 to forecast);
- ``test_multi-agent/<scenario>_obs.csv``: the same plus :data:`FLAG_COLUMNS`
  (``track_to_predict``, ``interesting_agent``; the 10 observed frames only).

Pedestrian/bicycle rows leave ``psi_rad``, ``length`` and ``width`` empty (any value there is
ignored): their heading is the direction of travel within the case and their size 1 m
(:mod:`envs.tracks`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from envs.errors import InteractionDataError
from envs.lanegraph import LaneGraph
from envs.scene import Agents, AgentType, Scene
from envs.tracks import (
    PEDESTRIAN_COLUMNS,
    SHAPE_COLUMNS,
    TRACK_COLUMNS,
    TrackTable,
    build_track_table,
    check_constant,
    read_csv_columns,
)

CASE_COLUMNS = ("case_id", *TRACK_COLUMNS)
"""Columns of the train/val case files, in the files' order."""

FLAG_COLUMNS = ("track_to_predict", "interesting_agent")
"""The extra columns of the test case files."""

MAX_CASE_FRAMES = 10_000
"""Longest case read (frames; the challenge's have 40): a longer span is taken for bad input."""

CASE_FILE_NAME = re.compile(r"^(?P<scenario>.+?)_(?P<kind>train|val|obs)(?:_\d+)?\.csv$")
"""Names of the official case files: ``<scenario>_train.csv``, ``<scenario>_val.csv``,
``<scenario>_obs.csv`` (test), optionally numbered (``..._train_0.csv``)."""


def scenario_of(path: str | Path) -> str:
    """The scenario named by a case file's name (:data:`CASE_FILE_NAME`):
    ``DR_USA_Roundabout_FT_val.csv`` -> ``DR_USA_Roundabout_FT``; other names: the stem."""
    match = CASE_FILE_NAME.match(Path(path).name)
    return match["scenario"] if match else Path(path).stem


def scene_from_tracks(
    table: TrackTable,
    frame_ids: np.ndarray,
    *,
    scenario: str,
    lane_graph: LaneGraph,
    case_id: int | None = None,
    predict: Mapping[str, bool] | None = None,
    interest: Mapping[str, bool] | None = None,
) -> Scene:
    """A Scene of the rows of ``table`` that fall on ``frame_ids``.

    Agents are the tracks with a row on one of the frames, in order of first appearance in
    ``table``; rows on other frames are ignored.

    Args:
        table: track rows; at most one row per (track, frame).
        frame_ids: ``[T]`` int, consecutive increasing frame ids of the scene.
        scenario: the scenario (and map) name.
        lane_graph: the scenario's map.
        case_id: the case id, if any.
        predict: track id -> ``track_to_predict``; when None, the challenge's rule: vehicles
            observed on all ``T`` frames.
        interest: track id -> ``interesting_agent``; False for all when None.
    Raises:
        ValueError: ``frame_ids`` not consecutive, or ``predict``/``interest`` missing a track.
    """
    frame_ids = np.asarray(frame_ids, dtype=np.int64)
    if frame_ids.ndim != 1 or frame_ids.size == 0 or np.any(np.diff(frame_ids) != 1):
        raise ValueError(
            f"scene_from_tracks: frame_ids must be consecutive increasing, got {frame_ids}"
        )
    step = table.frame_id - frame_ids[0]
    inside = np.flatnonzero((step >= 0) & (step < frame_ids.size))
    ids, first, agent_of_row = np.unique(
        table.track_id[inside], return_index=True, return_inverse=True
    )
    rank = np.empty(ids.size, dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(ids.size)
    agent = rank[agent_of_row]
    frame = step[inside]
    count, frames = ids.size, frame_ids.size
    track_ids = tuple(str(t) for t in ids[np.argsort(first, kind="stable")])

    def per_frame(*columns: np.ndarray) -> np.ndarray:
        out = np.zeros((count, frames, len(columns)))
        out[agent, frame] = np.stack([c[inside] for c in columns], axis=-1)
        return out

    def per_agent(column: np.ndarray, dtype: type) -> np.ndarray:
        out = np.zeros(count, dtype=dtype)
        out[agent] = column[inside]
        return out

    valid = np.zeros((count, frames), dtype=bool)
    valid[agent, frame] = True
    agent_type = per_agent(table.agent_type, np.int8)
    if predict is None:
        predict_flags = (agent_type == AgentType.CAR) & valid.all(axis=1)
    else:
        predict_flags = np.array([_flag(predict, t, "predict") for t in track_ids], dtype=bool)
    if interest is None:
        interest_flags = np.zeros(count, dtype=bool)
    else:
        interest_flags = np.array([_flag(interest, t, "interest") for t in track_ids], dtype=bool)
    agents = Agents(
        track_ids=track_ids,
        agent_type=agent_type,
        position=per_frame(table.x, table.y),
        velocity=per_frame(table.vx, table.vy),
        heading=per_frame(table.psi_rad)[..., 0],
        valid=valid,
        length=per_agent(table.length, np.float64),
        width=per_agent(table.width, np.float64),
        predict=predict_flags,
        interest=interest_flags,
    )
    return Scene(
        scenario=scenario,
        lane_graph=lane_graph,
        agents=agents,
        frame_ids=frame_ids,
        case_id=case_id,
    )


def _flag(flags: Mapping[str, bool], track: str, name: str) -> bool:
    if track not in flags:
        raise ValueError(f"scene_from_tracks: {name} has no flag for track {track!r}")
    return bool(flags[track])


def read_cases(
    path: str | Path, lane_graph: LaneGraph, *, scenario: str | None = None
) -> list[Scene]:
    """Read a multi-agent case file into one Scene per ``case_id``, in order of first appearance.

    Each scene spans the case's frames from its first to its last ``frame_id``, dense, with a
    valid mask. ``predict``/``interest`` come from ``track_to_predict``/``interesting_agent``
    when the file has them (test files); otherwise ``predict`` marks the vehicles observed on
    all frames of the case, as the challenge does, and ``interest`` is False.

    Args:
        path: the case file.
        lane_graph: the scenario's map, shared by the scenes.
        scenario: the scenario name; by default from the file name (:func:`scenario_of`).
    Raises:
        InteractionDataError: bad input of any kind (see :func:`envs.tracks.build_track_table`),
            a case id that is not an integer, only one of the flag columns, or flags that change
            between rows of one track of a case.
    """
    path = Path(path)
    data = read_csv_columns(path, ("case_id", *PEDESTRIAN_COLUMNS), (*SHAPE_COLUMNS, *FLAG_COLUMNS))
    present = [name for name in FLAG_COLUMNS if data.has(name)]
    if len(present) == 1:
        missing = next(name for name in FLAG_COLUMNS if not data.has(name))
        raise InteractionDataError(
            path, f"the file has {present[0]} but not this column", line=1, field=missing
        )
    case_id = data.ints("case_id", minimum=None)
    track_id = data.track_ids()
    track_index = np.unique(track_id, return_inverse=True)[1].reshape(-1)
    order = np.lexsort((track_index, case_id))
    starts = np.r_[True, (np.diff(case_id[order]) != 0) | (np.diff(track_index[order]) != 0)]
    group = np.empty(len(order), dtype=np.int64)
    group[order] = np.cumsum(starts) - 1

    def key_label(row: int) -> str:
        return f"{case_id[row]}, {track_id[row]}"

    table = build_track_table(data, group, "(case_id, track_id)", key_label)
    flags = {name: data.flags(name) for name in present}
    for name, values in flags.items():
        check_constant(data, group, values, name, "(case_id, track_id)", key_label)
    scenes = []
    by_case = np.argsort(case_id, kind="stable")
    bounds = np.flatnonzero(np.diff(case_id[by_case])) + 1
    case_rows = np.split(by_case, bounds) if len(by_case) else []
    for rows in sorted(case_rows, key=lambda rows: rows[0]):
        case = case_id[rows[0]]
        low, high = int(table.frame_id[rows].min()), int(table.frame_id[rows].max())
        if high - low >= MAX_CASE_FRAMES:
            row = int(rows[np.argmax(table.frame_id[rows])])
            problem = (
                f"case {case} spans frames {low}..{high}: expected at most {MAX_CASE_FRAMES} frames"
            )
            raise data.error(problem, row, "frame_id")
        frames = np.arange(low, high + 1)
        case_flags = {
            name: dict(zip(track_id[rows].tolist(), values[rows].tolist(), strict=True))
            for name, values in flags.items()
        }
        scenes.append(
            scene_from_tracks(
                table.take(rows),
                frames,
                scenario=scenario or scenario_of(path),
                lane_graph=lane_graph,
                case_id=int(case),
                predict=case_flags.get("track_to_predict"),
                interest=case_flags.get("interesting_agent"),
            )
        )
    return scenes


def write_cases(path: str | Path, scenes: Sequence[Scene], with_flags: bool) -> None:
    """Write ``scenes`` as one case file in the official format.

    Rows go case by case, agent by agent (scene order), frame by frame, valid frames only.
    ``case_id`` is written as ``1.0`` as in the official files, ``timestamp_ms`` as
    ``frame_id * dt`` in ms, floats with the shortest text that reads back to the same value
    (so :func:`read_cases` returns equal scenes), pedestrians' ``psi_rad``, ``length`` and
    ``width`` empty.

    Args:
        path: the file to write (parent folders are created).
        scenes: scenes of one scenario, each with a distinct integer ``case_id``.
        with_flags: add ``track_to_predict`` and ``interesting_agent`` (the test files' format).
    Raises:
        ValueError: a scene without ``case_id``, a repeated ``case_id``, or scenes of two scenarios.
    """
    ids = [scene.case_id for scene in scenes]
    if any(case is None for case in ids):
        raise ValueError("write_cases: every scene needs a case_id")
    if len(set(ids)) != len(ids):
        raise ValueError(f"write_cases: repeated case_id in {ids}")
    if len({scene.scenario for scene in scenes}) > 1:
        raise ValueError(
            f"write_cases: scenes of several scenarios {sorted({s.scenario for s in scenes})}"
        )
    header = [*CASE_COLUMNS, *(FLAG_COLUMNS if with_flags else ())]
    lines = [",".join(header)]
    for scene in scenes:
        lines.extend(_case_lines(scene, with_flags))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _case_lines(scene: Scene, with_flags: bool) -> list[str]:
    """The case's rows as text (Python floats, whose ``repr`` reads back to the same value)."""
    agents = scene.agents
    names = {AgentType.CAR: "car", AgentType.PEDESTRIAN_BICYCLE: "pedestrian/bicycle"}
    case = repr(float(scene.case_id))
    frames = [(str(f), str(round(f * scene.dt * 1000))) for f in scene.frame_ids.tolist()]
    lines = []
    for n, track in enumerate(agents.track_ids):
        kind = AgentType(int(agents.agent_type[n]))
        flags = f",{int(agents.predict[n])},{int(agents.interest[n])}" if with_flags else ""
        size = f"{float(agents.length[n])!r},{float(agents.width[n])!r}"
        steps = np.flatnonzero(agents.valid[n])
        states = np.concatenate(
            [agents.position[n, steps], agents.velocity[n, steps], agents.heading[n, steps, None]],
            1,
        ).tolist()
        for t, (x, y, vx, vy, psi) in zip(steps.tolist(), states, strict=True):
            frame, stamp = frames[t]
            shape = f"{psi!r},{size}" if kind == AgentType.CAR else ",,"
            lines.append(
                f"{case},{track},{frame},{stamp},{names[kind]},{x!r},{y!r},{vx!r},{vy!r},{shape}{flags}"
            )
    return lines
