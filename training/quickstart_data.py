"""The quickstart's data: recorded traffic on a procedural map, as INTERACTION case files.

:func:`ensure_quickstart_data` fills ``<output>/data`` once, laid out as the official release
(``maps/<map>.osm``, ``train/<map>_train.csv``, ``val/<map>_val.csv``), and reuses it on the
next run. It records with the project's simulator (``python -m envs.generate``) when that module
exists; otherwise it falls back to :func:`write_route_cases`, which drives vehicles along routes
of the procedural map itself. ``<output>/data/quickstart.json`` says which generator made the data
and with which settings.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm import tqdm

from envs.cases import write_cases
from envs.lanegraph import LaneGraph
from envs.maps import load_lane_graph
from envs.procedural import BUILDERS, write_osm
from envs.scene import CASE_FRAMES, DT, HISTORY_FRAMES, Agents, AgentType, Scene

if TYPE_CHECKING:
    from training.config import TrainConfig

CASES_PER_EPISODE = 20
"""Cases the fallback generator writes per requested episode."""

VAL_FRACTION = 0.2
"""Share of the fallback generator's cases written to ``val``."""

MARKER = "quickstart.json"


def ensure_quickstart_data(root: Path, config: TrainConfig) -> dict[str, Any]:
    """Generate the quickstart's data into ``root`` unless it is already there; return its record.

    The data is written into a temporary folder beside ``root`` and renamed into place when
    complete, so an interrupted generation leaves nothing half-written.

    Raises:
        ValueError: ``root`` holds data generated with other settings (the message says which),
            or holds files but no record of how they were made.
    """
    wanted = {
        "scenario": config.quickstart_scenario,
        "episodes": config.quickstart_episodes,
        "seed": config.quickstart_seed,
    }
    marker = root / MARKER
    if marker.is_file():
        record = json.loads(marker.read_text())
        settings = {k: record.get(k) for k in wanted}
        if settings != wanted:
            raise ValueError(
                f"{root} holds quickstart data made with {settings}, the config asks for "
                f"{wanted}; delete that folder or choose another output=DIR"
            )
        print(f"quickstart: reusing the data in {root} ({record['generator']})")
        return record
    if root.exists() and any(root.iterdir()):
        raise ValueError(f"{root} holds files but no {MARKER}; delete it or choose another output")
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{root.name}.", dir=root.parent))
    try:
        if simulator_available():
            if wanted["episodes"] < 2:
                raise ValueError(
                    f"quickstart_episodes: the simulator records at least 2 "
                    f"episodes (train and val), got {wanted['episodes']}"
                )
            generator = "envs.generate (the project's simulator)"
            command = [
                sys.executable,
                "-m",
                "envs.generate",
                "--scenario",
                wanted["scenario"],
                "--episodes",
                str(wanted["episodes"]),
                "--out",
                str(tmp),
                "--seed",
                str(wanted["seed"]),
            ]
            print(f"quickstart: recording {wanted['episodes']} simulator episodes into {root}")
            subprocess.run(command, check=True)
        else:
            generator = "training.quickstart_data.write_route_cases (envs.generate is missing)"
            print(
                f"quickstart: envs.generate is not available; generating route-following "
                f"traffic into {root}"
            )
            write_route_cases(
                tmp, wanted["scenario"], wanted["episodes"] * CASES_PER_EPISODE, wanted["seed"]
            )
        record = {**wanted, "generator": generator}
        (tmp / MARKER).write_text(json.dumps(record, indent=2) + "\n")
        if root.exists():
            root.rmdir()  # empty (checked above)
        os.replace(tmp, root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return record


def simulator_available() -> bool:
    """Whether the project's simulator recorder ``envs.generate`` is installed."""
    return importlib.util.find_spec("envs.generate") is not None


def route_polylines(graph: LaneGraph) -> list[np.ndarray]:
    """Every entry-to-exit route of a map as one ``[P, 2]`` centerline polyline, metres."""
    routes = []
    for entry in graph.entry_lanelets():
        for exit_id in graph.exit_lanelets():
            ids = graph.route(entry, exit_id)
            if not ids:
                continue
            parts = [graph.lanelets[ids[0]].centerline]
            parts += [graph.lanelets[i].centerline[1:] for i in ids[1:]]
            routes.append(np.concatenate(parts))
    if not routes:
        raise ValueError(f"map {graph.name!r}: no route from an entry to an exit lanelet")
    return routes


def _along(polyline: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points ``[..., 2]`` and unit left normals at arc lengths ``s`` along ``polyline``."""
    seg = np.diff(polyline, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    s = np.clip(s, 0.0, cum[-1])
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    u = (s - cum[i]) / np.maximum(seg_len[i], 1e-9)
    points = polyline[i] + u[..., None] * seg[i]
    direction = seg[i] / np.maximum(seg_len[i], 1e-9)[..., None]
    return points, np.stack([-direction[..., 1], direction[..., 0]], axis=-1)


def route_scene(
    rng: np.random.Generator, graph: LaneGraph, routes: list[np.ndarray], case_id: int
) -> Scene:
    """One 40-frame case of 3-8 vehicles driving along random routes of ``graph``.

    Each vehicle starts somewhere on its route at 2-12 m/s and keeps one of three behaviours for
    the case: cruise (acceleration within ±0.3 m/s²), speed up (0.5-1.5 m/s²) or brake
    (1-3 m/s², never reversing); a smooth lateral wander of up to 0.3 m and 3 cm position noise
    are added; headings follow the route. A vehicle whose route ends leaves the case (invalid
    from then on).
    """
    count = int(rng.integers(3, 9))
    t = np.arange(CASE_FRAMES) * DT
    position = np.zeros((count, CASE_FRAMES, 2))
    heading = np.zeros((count, CASE_FRAMES))
    valid = np.ones((count, CASE_FRAMES), dtype=bool)
    for n in range(count):
        route = routes[int(rng.integers(len(routes)))]
        length = float(np.hypot(*np.diff(route, axis=0).T).sum())
        speed = rng.uniform(2.0, 12.0)
        behaviour = rng.integers(3)
        accel = (rng.uniform(-0.3, 0.3), rng.uniform(0.5, 1.5), -rng.uniform(1.0, 3.0))[behaviour]
        v = np.maximum(speed + accel * t, 0.0)
        s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * DT)])
        s = s + rng.uniform(0.0, max(length - s[-1] - 5.0, 1.0))
        points, normal = _along(route, s)
        wander = 0.3 * np.sin(rng.uniform(0.3, 1.0) * t + rng.uniform(0.0, 2 * np.pi))
        position[n] = points + wander[:, None] * normal
        heading[n] = np.arctan2(-normal[:, 0], normal[:, 1])  # the route's direction
        valid[n] = s <= length
        if not valid[n, HISTORY_FRAMES - 1]:
            valid[n] = False
    position += rng.normal(0.0, 0.03, size=position.shape)
    keep = valid[:, HISTORY_FRAMES - 1]
    keep[0] = True
    valid[0] = True
    position, valid, heading = position[keep], valid[keep], heading[keep]
    velocity = np.gradient(position, DT, axis=1)
    position[~valid] = velocity[~valid] = 0.0
    heading[~valid] = 0.0
    count = len(position)
    agents = Agents(
        track_ids=tuple(str(i + 1) for i in range(count)),
        agent_type=np.full(count, AgentType.CAR, dtype=np.int8),
        position=position,
        velocity=velocity,
        heading=heading,
        valid=valid,
        length=rng.uniform(4.0, 5.2, size=count),
        width=rng.uniform(1.7, 2.1, size=count),
        predict=valid.all(axis=1),
        interest=np.zeros(count, dtype=bool),
    )
    return Scene(
        scenario=graph.name,
        lane_graph=graph,
        agents=agents,
        frame_ids=np.arange(1, CASE_FRAMES + 1, dtype=np.int64),
        case_id=case_id,
    )


def write_route_cases(root: Path, kind: str, num_cases: int, seed: int) -> None:
    """Write a procedural map and route-following cases as an official-layout root.

    ``root/maps/quickstart_<kind>.osm``, ``root/train/quickstart_<kind>_train.csv`` and
    ``root/val/quickstart_<kind>_val.csv`` (the last :data:`VAL_FRACTION` of the cases), plus
    ``root/test_multi-agent/quickstart_<kind>_obs.csv``: the val cases' 10 observed frames with
    ``track_to_predict`` / ``interesting_agent`` flags, so ``--test`` runs on the quickstart too.
    """
    if kind not in BUILDERS:
        raise ValueError(f"quickstart_scenario: expected one of {sorted(BUILDERS)}, got {kind!r}")
    name = f"quickstart_{kind}"
    map_path = root / "maps" / f"{name}.osm"
    map_path.parent.mkdir(parents=True, exist_ok=True)
    write_osm(BUILDERS[kind](), map_path)
    graph = load_lane_graph(map_path)
    routes = route_polylines(graph)
    rng = np.random.default_rng(seed)
    scenes = [
        route_scene(rng, graph, routes, case_id=i + 1)
        for i in tqdm(range(num_cases), desc="quickstart cases", disable=None)
    ]
    num_val = max(1, round(VAL_FRACTION * num_cases))
    train, val = scenes[:-num_val], scenes[-num_val:]
    write_cases(root / "train" / f"{name}_train.csv", train, with_flags=False)
    write_cases(root / "val" / f"{name}_val.csv", val, with_flags=False)
    write_cases(
        root / "test_multi-agent" / f"{name}_obs.csv", [_observed(s) for s in val], with_flags=True
    )


def _observed(scene: Scene) -> Scene:
    """The first 10 frames of a case, as a test case (agents seen then; predict kept)."""
    a = scene.agents
    seen = a.valid[:, :HISTORY_FRAMES].any(axis=1)
    cut = {
        name: getattr(a, name)[seen, :HISTORY_FRAMES]
        for name in ("position", "velocity", "heading", "valid")
    }
    agents = Agents(
        track_ids=tuple(t for t, s in zip(a.track_ids, seen, strict=True) if s),
        agent_type=a.agent_type[seen],
        length=a.length[seen],
        width=a.width[seen],
        predict=a.predict[seen],
        interest=a.interest[seen],
        **cut,
    )
    return Scene(
        scenario=scene.scenario,
        lane_graph=scene.lane_graph,
        agents=agents,
        frame_ids=scene.frame_ids[:HISTORY_FRAMES],
        case_id=scene.case_id,
    )
