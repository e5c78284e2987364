"""A streamed HPNet step of two source trees of this project, in one process: what a change
between two commits does to :func:`prediction.streaming.step_streams`.

Each tree's ``prediction`` and ``envs`` packages are imported under their own names (the
module cache cleared between the two), and each builds the same seeded model and the same ``B``
synthetic streams (:func:`prediction.synthetic.two_map_scenes`) for each case ``BxN``
(``--cases``). The two are stepped through the same moving frames, interleaved frame by frame
(the order alternating), and after ``--warm-up`` frames it prints the median wall milliseconds
of a step of each tree, the quartiles of the per-frame ratio new / old (a machine's speed
drifts; neighbouring calls share it) and the largest difference between their forecasts
(refined trajectories in metres, logits).

Run, for example against the commit before a change::

    git worktree add /tmp/old HEAD~1
    python benchmarks/stream_trees.py --old /tmp/old --new . --threads 1
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import sys
import time
from pathlib import Path
from types import ModuleType

import torch

# Run as a file, this script's folder comes first on sys.path, and benchmarks/envs.py would
# stand in for the envs package: drop the folder from the path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
from prediction.streaming import largest_difference
from prediction.synthetic import stream_case

ROOT = Path(__file__).resolve().parents[1]
_PACKAGES = ("prediction", "envs")


def _import_tree(root: Path) -> dict[str, ModuleType]:
    """The modules a streamed step needs, imported from ``root`` (a checkout of the project)."""
    if not (root / "prediction" / "streaming.py").is_file():
        sys.exit(f"stream_trees: {root} is not a checkout of this project (no prediction/)")
    for name in [name for name in sys.modules if name.split(".")[0] in _PACKAGES]:
        del sys.modules[name]
    sys.path.insert(0, str(root))
    try:
        return {
            name: importlib.import_module(f"prediction.{name}")
            for name in ("allocator", "config", "model", "streaming", "synthetic")
        }
    finally:
        sys.path.remove(str(root))


@torch.no_grad()
def measure(
    trees: dict[str, dict[str, ModuleType]],
    config: Path,
    batch: int,
    agents: int,
    frames: int,
    warm_up: int,
) -> None:
    """Print the figures of one case (see the module docstring)."""
    runs = {}
    for name, modules in trees.items():
        torch.manual_seed(0)
        model = modules["model"].HPNet(modules["config"].HPNetConfig.from_yaml(config)).eval()
        scenes = modules["synthetic"].two_map_scenes(batch, agents, frames)
        streams = [modules["streaming"].StreamingHPNet(model) for _ in scenes]
        for stream, scene in zip(streams, scenes, strict=True):
            stream.set_map(scene.lane_graph)
        runs[name] = (modules["streaming"], streams, scenes)
    wall: dict[str, list[float]] = {name: [] for name in runs}
    largest = 0.0
    for t in range(frames):
        outputs = {}
        for name in ("old", "new") if t % 2 else ("new", "old"):
            streaming, streams, scenes = runs[name]
            step = [streaming.StreamFrame.at(scene, t) for scene in scenes]
            start = time.perf_counter()
            outputs[name] = streaming.step_streams(streams, step)
            if t >= warm_up:
                wall[name].append(1e3 * (time.perf_counter() - start))
        largest = max(largest, largest_difference(outputs["old"], outputs["new"]))
    ratios = [n / o for n, o in zip(wall["new"], wall["old"], strict=True)]
    low, middle, high = statistics.quantiles(ratios, n=4)
    print(
        f"  {batch} stream(s) of {agents} agents, {len(ratios)} frames: new "
        f"{statistics.median(wall['new']):6.2f} ms, old {statistics.median(wall['old']):6.2f} ms "
        f"(wall medians); new / old {middle:.3f} (quartiles {low:.3f}-{high:.3f}); largest "
        f"forecast difference {largest:.2e}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--old", type=Path, required=True, help="the baseline checkout")
    parser.add_argument("--new", type=Path, default=ROOT, help="the changed checkout")
    parser.add_argument("--config", type=Path, default=ROOT / "configs/model/small.yaml")
    parser.add_argument("--cases", type=stream_case, nargs="+", default=[(1, 30), (8, 16)])
    parser.add_argument("--frames", type=int, default=60, help="frames a case, warm-up included")
    parser.add_argument("--warm-up", type=int, default=12, help="untimed first frames")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if args.frames - args.warm_up < 4:
        parser.error("--frames must exceed --warm-up by at least 4 (the ratio's quartiles)")
    torch.set_num_threads(args.threads)
    trees = {"old": _import_tree(args.old.resolve()), "new": _import_tree(args.new.resolve())}
    trees["new"]["allocator"].keep_freed_memory()  # process-wide: glibc's thresholds
    print(
        f"torch {torch.__version__}, {args.threads} threads, {args.config.name}; old "
        f"{args.old}, new {args.new}"
    )
    for batch, agents in args.cases:
        measure(trees, args.config, batch, agents, args.frames, args.warm_up)


if __name__ == "__main__":
    main()
