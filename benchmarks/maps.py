"""Map loading and query speed: every INTERACTION map, and the procedural maps.

Usage::

    python benchmarks/maps.py [--root PATH] [--repeat N]

``--root`` defaults to ``$HPNET_INTERACTION_ROOT``; without either only the procedural maps are
measured. Per map it prints the load time (best of ``--repeat`` runs, XML checks + lanelet2 +
routing graph + LaneGraph), the lanelet count, and the per-call cost of the simulator's
queries (best of 5 runs of 20 calls): ``contains`` for 30 points, ``nearest_lanelet`` with a
heading, ``nearest_lanelets`` for 30 poses and ``project``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import timeit
from collections.abc import Callable
from pathlib import Path

import numpy as np

# Run as a file, this script's folder comes first on sys.path, and benchmarks/envs.py would
# stand in for the envs package: drop the folder from the path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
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


def per_call_ms(fn: Callable[[], object], number: int = 20, repeat: int = 5) -> float:
    """Milliseconds per call of ``fn``: best of ``repeat`` runs of ``number`` calls (the
    machine is shared, so the best run is the least disturbed one)."""
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e3


def query_costs(graph: LaneGraph) -> tuple[float, float, float, float]:
    """Milliseconds per ``contains`` (30 points), ``nearest_lanelet``, ``nearest_lanelets``
    (30 poses) and ``project``."""
    rng = np.random.default_rng(0)
    lane_ids = list(graph.vehicle_ids or graph.lanelets)
    lanes = [graph.lanelets[i] for i in rng.choice(lane_ids, size=30)]
    points = np.array([lane.centerline[0] for lane in lanes]) + rng.normal(0, 1.0, (30, 2))
    headings = np.full(30, 0.5)
    graph.contains(points)  # build the caches outside the timing
    graph.nearest_lanelets(points, headings)
    return (
        per_call_ms(lambda: graph.contains(points)),
        per_call_ms(lambda: graph.nearest_lanelet(points[0], heading=0.5)),
        per_call_ms(lambda: graph.nearest_lanelets(points, headings)),
        per_call_ms(lambda: graph.project(points[0], lanes[0].id)),
    )


def report(name: str, seconds: float, graph: LaneGraph) -> None:
    contains_ms, nearest_ms, batch_ms, project_ms = query_costs(graph)
    print(
        f"{name:34s} {seconds * 1e3:9.1f} {len(graph.lanelets):5d} {contains_ms:10.3f} "
        f"{nearest_ms:9.3f} {batch_ms:10.3f} {project_ms:9.3f}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--root",
        type=Path,
        default=os.environ.get("HPNET_INTERACTION_ROOT"),
        help="INTERACTION root with maps/ (default $HPNET_INTERACTION_ROOT)",
    )
    parser.add_argument("--repeat", type=int, default=3, help="load each map N times, keep best")
    args = parser.parse_args(argv)
    header = (
        f"{'map':34s} {'load ms':>9s} {'lanes':>5s} {'contains':>10s} {'nearest':>9s} "
        f"{'nearest30':>10s} {'project':>9s}   (queries: ms per call; contains and "
        "nearest30: 30 points at once)"
    )
    print(header)
    totals: dict[str, float] = {}
    counts: dict[str, int] = {}
    maps: list[Path] = []
    if args.root is not None:
        folder = Path(args.root) / "maps"
        maps = sorted(folder.glob("*.osm")) + sorted(folder.glob("*.osm_xy"))
        if not maps:
            print(f"no maps under {folder}", file=sys.stderr)
            return 1
    for path in maps:
        seconds, graph = best_of(lambda p=path: load_lane_graph(p), args.repeat)
        totals[path.suffix] = totals.get(path.suffix, 0.0) + seconds
        counts[path.suffix] = counts.get(path.suffix, 0) + 1
        report(path.name, seconds, graph)
    for suffix, seconds in totals.items():
        print(f"{f'total {suffix}, {counts[suffix]} files':34s} {seconds * 1e3:9.1f}")
    if maps:
        print(f"{f'total, {len(maps)} files':34s} {sum(totals.values()) * 1e3:9.1f}")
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
