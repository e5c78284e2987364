"""What ``torch.compile`` (inductor, CPU) does for a streamed HPNet step: the compiled
:meth:`prediction.HPNet.decode` against the eager one, inside :func:`step_streams`.

For each ``--batch`` size ``B`` it builds ``B`` synthetic streams (``--agents`` agents each, on
the two synthetic maps of ``benchmarks/model.py``'s batched-streaming figures, alternately),
fills their caches with ``W + 2`` eager frames (``W`` the stream's window), then prints

- the first compiled call's seconds (tracing and code generation);
- the median milliseconds of a whole :func:`step_streams` call with the compiled and with the
  eager decode, the two interleaved call by call on the same frame repeated, and the quartiles
  of the per-pair ratio compiled / eager (a machine shared with other work drifts; a ratio of
  neighbouring calls does not);
- the largest difference between the compiled and the eager forecast of the same step;
- the seconds of the next ``--moving-frames`` compiled calls on the scene's own, moving frames,
  and the recompilations they caused.

A repeated frame keeps every shape fixed; the scene's own frames do not: the decode reads its
edges as index lists (:class:`prediction.layers.SparseEdges`) whose lengths change whenever an
edge enters or leaves a radius, and every new length is a new graph. So the repeated-frame
ratio is what compiling could give a stream with fixed edge counts, not what it gives a stream
now. Inductor's attention pattern matcher is switched off: with it, compiling fails on the
model's rank-6 attention tensors (``BackendCompilerFailed: Attempting to permute a tensor of
rank 6, but received a permutation of length 4``, torch 2.13). ``--freezing`` also sets
``torch._inductor.config.freezing`` (the weights folded into the compiled code as constants);
``--cpp-wrapper`` sets ``torch._inductor.config.cpp_wrapper`` (the compiled graph's calls made
from generated C++ instead of Python).
The eager decode runs the C kernels of :mod:`prediction.native` (attention, layer norm) where
they are available; the compiled one traces the PyTorch paths.
``HPNET_NATIVE_ATTENTION=0`` compares PyTorch with PyTorch, as the figures in ``docs/model.md``
(measured before the kernels) did.
Run::

    python benchmarks/compiled_decode.py --config configs/model/small.yaml --threads 1
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch._dynamo
import torch._inductor.config
from tensordict import TensorDict

# Run as a file, this script's folder comes first on sys.path, and benchmarks/envs.py would
# stand in for the envs package: drop the folder from the path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
from prediction import HPNet, HPNetConfig
from prediction.allocator import keep_freed_memory
from prediction.streaming import (
    StreamFrame,
    StreamingHPNet,
    StreamOutput,
    largest_difference,
    step_streams,
)
from prediction.synthetic import two_map_scenes

ROOT = Path(__file__).resolve().parents[1]


def _streams(
    model: HPNet, batch: int, agents: int, frames: int
) -> tuple[list[StreamingHPNet], list[list[StreamFrame]]]:
    """``batch`` streams with their maps set, and their frames ``[frames][batch]``."""
    scenes = two_map_scenes(batch, agents, frames)
    streams = []
    for scene in scenes:
        streams.append(StreamingHPNet(model))
        streams[-1].set_map(scene.lane_graph)
    return streams, [[StreamFrame.at(scene, t) for scene in scenes] for t in range(frames)]


def measure(config: HPNetConfig, batch: int, agents: int, pairs: int, moving: int) -> None:
    """Print the figures of one batch size (see the module docstring)."""
    torch.manual_seed(0)
    model = HPNet(config).eval().requires_grad_(False)
    warm = StreamingHPNet(model).window + 2
    streams, frames = _streams(model, batch, agents, warm + moving + 1)
    for t in range(warm):
        step_streams(streams, frames[t])
    eager = model.decode
    compiled = torch.compile(eager, dynamic=False)
    held = frames[warm - 1]

    def step(decode: Callable[..., TensorDict]) -> tuple[float, list[StreamOutput]]:
        """One timed call on the held frame with ``decode`` as the model's decode."""
        model.decode = decode
        start = time.perf_counter()
        out = step_streams(streams, held)
        return time.perf_counter() - start, out

    first, _ = step(compiled)
    step(compiled)
    times: dict[str, list[float]] = {"compiled": [], "eager": []}
    for _ in range(pairs):
        for name, decode in (("compiled", compiled), ("eager", eager)):
            times[name].append(step(decode)[0])
    # a step changes the streams: the eager one runs on a copy of them as they were (the model
    # shared, not copied)
    before_step = copy.deepcopy(streams, {id(model): model})
    _, with_compiled = step(compiled)
    model.decode = eager
    with_eager = step_streams(before_step, held)
    ratios = [c / e for c, e in zip(times["compiled"], times["eager"], strict=True)]
    quartiles = statistics.quantiles(ratios, n=4)
    print(
        f"  B={batch}, {agents} agents a stream: first compiled call {first:5.1f} s; step with "
        f"compiled decode {1e3 * statistics.median(times['compiled']):6.2f} ms, eager "
        f"{1e3 * statistics.median(times['eager']):6.2f} ms (medians of {pairs}, same frame); "
        f"compiled / eager {quartiles[1]:.3f} (quartiles {quartiles[0]:.3f}-{quartiles[2]:.3f})"
    )
    print(
        f"    largest compiled - eager difference (trajectory metres, logits): "
        f"{largest_difference(with_compiled, with_eager):.2e}"
    )
    model.decode = compiled
    before = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    start = time.perf_counter()
    for t in range(warm, warm + moving):
        step_streams(streams, frames[t])
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"] - before
    print(
        f"    {moving} moving frames compiled: {time.perf_counter() - start:6.1f} s, "
        f"{graphs} new graphs"
    )
    model.decode = eager


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default=ROOT / "configs/model/small.yaml")
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 8])
    parser.add_argument(
        "--agents", type=int, nargs="+", default=[30, 20], help="agents a stream, per --batch"
    )
    parser.add_argument("--pairs", type=int, default=40, help="timed compiled / eager pairs")
    parser.add_argument("--moving-frames", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--freezing", action="store_true", help="inductor's weight freezing")
    parser.add_argument(
        "--cpp-wrapper", action="store_true", help="inductor's C++ wrapper of the compiled graph"
    )
    args = parser.parse_args()
    if len(args.agents) != len(args.batch):
        parser.error("--agents needs one count per --batch value")
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    torch._inductor.config.pattern_matcher = False
    torch._inductor.config.freezing = args.freezing
    torch._inductor.config.cpp_wrapper = args.cpp_wrapper
    torch._dynamo.config.cache_size_limit = 64
    config = HPNetConfig.from_yaml(args.config)
    print(
        f"torch {torch.__version__}, {args.threads} threads, {Path(args.config).name}"
        f"{', freezing' if args.freezing else ''}{', C++ wrapper' if args.cpp_wrapper else ''}"
    )
    for batch, agents in zip(args.batch, args.agents, strict=True):
        measure(config, batch, agents, args.pairs, args.moving_frames)


if __name__ == "__main__":
    main()
