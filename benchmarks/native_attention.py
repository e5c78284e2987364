"""What the compiled attention kernel (:mod:`prediction.native_attention`) does for a streamed
HPNet step: :func:`prediction.streaming.step_streams` with the kernel against the PyTorch path.

For each case ``BxN`` (``--cases``, default ``1x30 8x20``: one stream of 30 agents, eight of 20)
it builds two identical sets of ``B`` synthetic streams (on the two synthetic maps of
``benchmarks/model.py``'s batched figures, alternately) and steps both through the same moving
frames, one set with the kernel and the other with the PyTorch attention, interleaved frame by
frame (the order alternating). After the ``W + 2`` warm-up frames that fill the caches (``W``
the window) it prints

- the median wall milliseconds of a step with the kernel and without, and the quartiles of the
  per-frame ratio kernel / PyTorch (a machine shared with other work drifts; neighbouring calls
  do not);
- the median process CPU milliseconds of each;
- the largest difference between the two sets' forecasts over all frames (refined trajectories
  in metres and the mode logits), which float rounding alone should explain.

Run::

    python benchmarks/native_attention.py --config configs/model/small.yaml --threads 1
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

# Run as a file, this script's folder comes first on sys.path, and benchmarks/envs.py would
# stand in for the envs package: drop the folder from the path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
from prediction import HPNet, HPNetConfig, native_attention
from prediction.allocator import keep_freed_memory
from prediction.streaming import StreamFrame, StreamingHPNet, largest_difference, step_streams
from prediction.synthetic import two_map_scenes

ROOT = Path(__file__).resolve().parents[1]


@torch.no_grad()
def measure(config: HPNetConfig, batch: int, agents: int, frames: int) -> None:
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
        for kernel in (True, False) if t % 2 else (False, True):
            with native_attention.switched(kernel):
                start, cpu_start = time.perf_counter(), time.process_time()
                outputs[kernel] = step_streams(sets[kernel], step)
                elapsed, cpu_elapsed = time.perf_counter() - start, time.process_time() - cpu_start
            if t >= warm:
                wall[kernel].append(1e3 * elapsed)
                cpu[kernel].append(1e3 * cpu_elapsed)
        largest = max(largest, largest_difference(outputs[True], outputs[False]))
    ratios = [k / p for k, p in zip(wall[True], wall[False], strict=True)]
    low, middle, high = statistics.quantiles(ratios, n=4)
    print(
        f"  {batch} stream(s) of {agents} agents, {len(ratios)} frames: step with the kernel "
        f"{statistics.median(wall[True]):6.2f} ms, PyTorch {statistics.median(wall[False]):6.2f} "
        f"ms (wall medians); kernel / PyTorch {middle:.3f} (quartiles {low:.3f}-{high:.3f})"
    )
    print(
        f"    CPU time: kernel {statistics.median(cpu[True]):6.2f} ms, PyTorch "
        f"{statistics.median(cpu[False]):6.2f} ms; largest forecast difference (trajectory "
        f"metres, logits) {largest:.2e}"
    )


def _case(text: str) -> tuple[int, int]:
    try:
        batch, agents = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"a case is BxN (streams x agents), e.g. 8x20; got {text!r}"
        ) from None
    if batch < 1 or agents < 1:
        raise argparse.ArgumentTypeError(f"a case needs B, N >= 1; got {text!r}")
    return batch, agents


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default=ROOT / "configs/model/small.yaml")
    parser.add_argument("--cases", type=_case, nargs="+", default=[(1, 30), (8, 20)])
    parser.add_argument("--frames", type=int, default=60, help="frames a case, warm-up included")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    if not native_attention.available():
        sys.exit("native_attention: the kernel is not available here (see the warning above)")
    config = HPNetConfig.from_yaml(args.config)
    print(
        f"torch {torch.__version__}, {args.threads} threads, {Path(args.config).name}, "
        f"kernel {native_attention.build().name}"
    )
    for batch, agents in args.cases:
        measure(config, batch, agents, args.frames)


if __name__ == "__main__":
    main()
