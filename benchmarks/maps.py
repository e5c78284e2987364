"""Map loading and query speed: every INTERACTION map, and the procedural maps.

Usage::

    python benchmarks/maps.py [--root PATH] [--repeat N]

``--root`` defaults to ``$HPNET_INTERACTION_ROOT``; without either only the procedural maps are
measured. Per map it prints the load time (best of ``--repeat`` runs, XML checks + lanelet2 +
routing graph + LaneGraph), the lanelet count, and the per-call cost of the simulator's
queries: ``contains`` for 30 points, ``nearest_lanelet`` with a heading and ``project``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from envs.lanegraph import LaneGraph
from envs.maps import load_lane_graph
from envs.procedural import BUILDERS, procedural_lane_graph, write_osm


def best_of(fn: Callable[[], object], repeat: int) -> tuple[float, object]:
    """Smallest wall time of ``repeat`` calls, seconds, and the last result."""
    best, result = float("inf"), None
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - start)
    return best, result


def query_costs(graph: LaneGraph, calls: int = 200) -> tuple[float, float, float]:
    """Mean milliseconds per ``contains`` (30 points), ``nearest_lanelet`` and ``project``."""
    rng = np.random.default_rng(0)
    lane_ids = list(graph.vehicle_ids or graph.lanelets)
    lanes = [graph.lanelets[i] for i in rng.choice(lane_ids, size=30)]
    points = np.array([lane.centerline[0] for lane in lanes]) + rng.normal(0, 1.0, (30, 2))
    graph.contains(points)  # build caches outside the timing
    start = time.perf_counter()
    for _ in range(calls):
        graph.contains(points)
    contains_ms = (time.perf_counter() - start) / calls * 1e3
    start = time.perf_counter()
    for k in range(calls):
        graph.nearest_lanelet(points[k % 30], heading=0.5)
    nearest_ms = (time.perf_counter() - start) / calls * 1e3
    start = time.perf_counter()
    for k in range(calls):
        graph.project(points[k % 30], lanes[k % 30].id)
    project_ms = (time.perf_counter() - start) / calls * 1e3
    return contains_ms, nearest_ms, project_ms


def report(name: str, seconds: float, graph: LaneGraph) -> None:
    contains_ms, nearest_ms, project_ms = query_costs(graph)
    print(f"{name:34s} {seconds * 1e3:9.1f} {len(graph.lanelets):5d} {contains_ms:10.3f} "
          f"{nearest_ms:9.3f} {project_ms:9.3f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=os.environ.get("HPNET_INTERACTION_ROOT"),
                        help="INTERACTION root with maps/ (default $HPNET_INTERACTION_ROOT)")
    parser.add_argument("--repeat", type=int, default=3, help="load each map N times, keep best")
    args = parser.parse_args(argv)
    header = (f"{'map':34s} {'load ms':>9s} {'lanes':>5s} {'contains':>10s} {'nearest':>9s} "
              f"{'project':>9s}   (query columns: ms per call; contains: 30 points)")
    print(header)
    total = 0.0
    maps: list[Path] = []
    if args.root is not None:
        folder = Path(args.root) / "maps"
        maps = sorted(folder.glob("*.osm")) + sorted(folder.glob("*.osm_xy"))
        if not maps:
            print(f"no maps under {folder}", file=sys.stderr)
            return 1
    for path in maps:
        seconds, graph = best_of(lambda p=path: load_lane_graph(p), args.repeat)
        total += seconds
        report(path.name, seconds, graph)
    if maps:
        print(f"{'total, ' + str(len(maps)) + ' files':34s} {total * 1e3:9.1f}")
    with tempfile.TemporaryDirectory() as tmp:
        for kind, builder in BUILDERS.items():
            seconds, graph = best_of(lambda k=kind: procedural_lane_graph(k), args.repeat)
            report(f"procedural {kind} (build)", seconds, graph)
            path = Path(tmp) / f"{kind}.osm"
            write_osm(builder(), path)
            seconds, graph = best_of(lambda p=path: load_lane_graph(p), args.repeat)
            report(f"procedural {kind} (.osm load)", seconds, graph)
    return 0


if __name__ == "__main__":
    sys.exit(main())
