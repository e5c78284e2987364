"""What one switch of the streamed HPNet step does to its speed: :func:`prediction.streaming.
step_streams` with the switch on against off, in one process.

The switches (``--switch``):

- ``kernel``: the compiled inference kernels (:mod:`prediction.native`: the attention and the
  layer norm) against the PyTorch paths;
- ``complete-edges``: edge sets with a row for every cell where most cells are edges
  (:func:`prediction.layers.complete_edges`) against sparse edge sets always.

For each case ``BxN`` (``--cases``, default ``1x30 8x20``: one stream of 30 agents, eight of 20)
it builds two identical sets of ``B`` synthetic streams (on the two synthetic maps of
``benchmarks/model.py``'s batched figures, alternately) and steps both through the same moving
frames, one set with the switch on and the other with it off, interleaved frame by frame (the
order alternating). After the ``W + 2`` warm-up frames that fill the caches (``W`` the window)
it prints

- the median wall milliseconds of a step with the switch on and off, and the quartiles of the
  per-frame ratio on / off (a machine shared with other work drifts; neighbouring calls do not);
- the median process CPU milliseconds of each;
- the largest difference between the two sets' forecasts over all frames (refined trajectories
  in metres and the mode logits), which float rounding alone should explain.

Run::

    python benchmarks/stream_step.py --switch complete-edges --threads 1
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import torch

# Run as a file, this script's folder comes first on sys.path, and benchmarks/envs.py would
# stand in for the envs package: drop the folder from the path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
from prediction import HPNet, HPNetConfig, layers, native
from prediction.allocator import keep_freed_memory
from prediction.streaming import StreamFrame, StreamingHPNet, largest_difference, step_streams
from prediction.synthetic import stream_case, two_map_scenes

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def _complete_edges(on: bool) -> Iterator[None]:
    """Complete edge sets where most cells are edges (on), or sparse edge sets always (off)."""
    before = layers.COMPLETE_FRACTION
    layers.COMPLETE_FRACTION = before if on else float("inf")
    try:
        yield
    finally:
        layers.COMPLETE_FRACTION = before


SWITCHES: dict[str, Callable[[bool], contextlib.AbstractContextManager]] = {
    "kernel": native.switched,
    "complete-edges": _complete_edges,
}


@torch.no_grad()
def measure(config: HPNetConfig, switch: str, batch: int, agents: int, frames: int) -> None:
    """Print the figures of one case (see the module docstring)."""
    torch.manual_seed(0)
    model = HPNet(config).eval().requires_grad_(False)
    scenes = two_map_scenes(batch, agents, frames)
    sets: dict[bool, list[StreamingHPNet]] = {True: [], False: []}
    for scene in scenes:
        for streams in sets.values():
            streams.append(StreamingHPNet(model))
            streams[-1].set_map(scene.lane_graph)
    warm = StreamingHPNet(model).window + 2
    wall: dict[bool, list[float]] = {True: [], False: []}
    cpu: dict[bool, list[float]] = {True: [], False: []}
    largest = 0.0
    for t in range(frames):
        step = [StreamFrame.at(scene, t) for scene in scenes]
        outputs = {}
        for on in (True, False) if t % 2 else (False, True):
            with SWITCHES[switch](on):
                start, cpu_start = time.perf_counter(), time.process_time()
                outputs[on] = step_streams(sets[on], step)
                elapsed, cpu_elapsed = time.perf_counter() - start, time.process_time() - cpu_start
            if t >= warm:
                wall[on].append(1e3 * elapsed)
                cpu[on].append(1e3 * cpu_elapsed)
        largest = max(largest, largest_difference(outputs[True], outputs[False]))
    ratios = [k / p for k, p in zip(wall[True], wall[False], strict=True)]
    low, middle, high = statistics.quantiles(ratios, n=4)
    print(
        f"  {batch} stream(s) of {agents} agents, {len(ratios)} frames: step with {switch} on "
        f"{statistics.median(wall[True]):6.2f} ms, off {statistics.median(wall[False]):6.2f} ms "
        f"(wall medians); on / off {middle:.3f} (quartiles {low:.3f}-{high:.3f})"
    )
    print(
        f"    CPU time: on {statistics.median(cpu[True]):6.2f} ms, off "
        f"{statistics.median(cpu[False]):6.2f} ms; largest forecast difference (trajectory "
        f"metres, logits) {largest:.2e}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default=ROOT / "configs/model/small.yaml")
    parser.add_argument("--switch", choices=sorted(SWITCHES), default="kernel")
    parser.add_argument("--cases", type=stream_case, nargs="+", default=[(1, 30), (8, 20)])
    parser.add_argument("--frames", type=int, default=60, help="frames a case, warm-up included")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    if args.switch == "kernel" and not native.available():
        sys.exit("prediction.native: the kernels are not available here (see the warning above)")
    config = HPNetConfig.from_yaml(args.config)
    kernel = native.build().name if native.available() else "none"
    print(
        f"torch {torch.__version__}, {args.threads} threads, {Path(args.config).name}, "
        f"kernel {kernel}, switch {args.switch}"
    )
    for batch, agents in args.cases:
        measure(config, args.switch, batch, agents, args.frames)


if __name__ == "__main__":
    main()
