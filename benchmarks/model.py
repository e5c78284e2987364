"""HPNet speed and memory: training throughput and peak memory, streaming latency against
recomputing the window.

For each configuration (default: ``configs/model/interaction.yaml`` and ``small.yaml``) it prints

- training: scenes/s of a full step (forward, joint loss, backward, AdamW) at each batch size,
  and the peak resident memory of a fresh process that only builds the model and trains;
- streaming: median milliseconds per frame of :class:`prediction.streaming.StreamingHPNet` on
  a scene of ``--stream-agents`` agents, against the batched forward over the last
  ``history_steps`` frames (what a non-streaming forecaster recomputes every frame), and the
  ratio;
- batched streaming: median milliseconds of one :func:`prediction.streaming.step_streams` call
  advancing ``B`` streams (``--stream-batch``, default 1 4 8; scenes of ``--batch-agents``
  agents on two maps) against the same ``B`` streams stepped one after another, per call and
  per scene, and the batched call against one stream's step.

Wall-clock and process CPU time are both printed: on a machine shared with other work, CPU
time (with one thread) is the closer figure for an idle machine. Scenes are real INTERACTION
cases when ``$HPNET_INTERACTION_ROOT`` (or ``--data-root``) is set, synthetic otherwise. Run::

    OMP_NUM_THREADS=2 python benchmarks/model.py [--config PATH ...] [--data-root PATH]

``--refine-frame current midpoint`` measures every configuration in both refinement frames
(:attr:`prediction.HPNetConfig.refine_frame`), one after the other in the same invocation.
The process keeps freed memory for reuse (:func:`prediction.allocator.keep_freed_memory`, as
the training commands do); ``--malloc default`` measures with glibc's own thresholds (it is
process-wide, so the two are compared across two invocations).
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode
from tqdm import tqdm

# Run as a file, this script's folder comes first on sys.path, and benchmarks/envs.py would
# stand in for the envs package: drop the folder from the path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
from envs.scene import Scene
from prediction import HPNet, HPNetConfig
from prediction.allocator import keep_freed_memory
from prediction.data import collate_scenes, scene_to_sample
from prediction.losses import joint_loss
from prediction.streaming import StreamFrame, StreamingHPNet, step_streams
from prediction.synthetic import random_lane_graph, random_scene, two_map_scenes

ROOT = Path(__file__).resolve().parents[1]


def _training_scenes(data_root: str | None, count: int, agents: int) -> list[Scene]:
    """``count`` 40-frame scenes: real val cases nearest to ``agents`` agents, else synthetic."""
    if data_root:
        from envs.datasets import InteractionDataset

        dataset = InteractionDataset(data_root, "val", scenarios=["DR_USA_Intersection_EP0"])
        scenes = [scene for _, scene in zip(range(200), dataset, strict=False)]
        scenes.sort(key=lambda s: abs(s.agents.num_agents - agents))
        return scenes[:count]
    rng = np.random.default_rng(0)
    graph = random_lane_graph(rng)
    return [random_scene(rng, agents, 40, lane_graph=graph) for _ in range(count)]


def _stream_scenes(data_root: str | None, agents: int, frames: int) -> dict[str, Scene]:
    """Streams of ``frames`` frames: a synthetic one with ``agents`` agents and, with real data,
    the recorded window with the most agents at its last frame (real scenes hold fewer)."""
    rng = np.random.default_rng(1)
    scenes = {"synthetic": random_scene(rng, agents, frames, partial_fraction=0.0)}
    if data_root:
        from envs.datasets import InteractionDataset

        dataset = InteractionDataset(data_root, "train", history=frames, future=0, stride=20)
        best = max(dataset, key=lambda s: int(s.agents.valid[:, -1].sum()))
        scenes[f"real {best.scenario}"] = best
    return scenes


def _train_worker(
    config: dict,
    data_root: str | None,
    batch_size: int,
    steps: int,
    threads: int,
    malloc: str,
    queue,
) -> None:
    """Child process: train ``steps`` steps, put (scenes/s, peak RSS MiB, agents, lanes)."""
    if malloc == "keep":
        keep_freed_memory()
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = HPNet(HPNetConfig.from_dict(config)).train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=3e-4, weight_decay=1e-4, fused=True)
    scenes = _training_scenes(data_root, 4 * batch_size, agents=10)
    samples = [scene_to_sample(scene) for scene in scenes]
    batches = [
        collate_scenes(samples[i : i + batch_size]) for i in range(0, len(samples), batch_size)
    ]
    times, cpu_times = [], []
    for step in range(steps + 2):
        batch = batches[step % len(batches)]
        start, cpu_start = time.perf_counter(), time.process_time()
        loss = joint_loss(model(batch), batch)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if step >= 2:  # warm-up
            times.append(time.perf_counter() - start)
            cpu_times.append(time.process_time() - cpu_start)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    agents = float(np.mean([s["agent"].batch_size[0] for s in samples]))
    lanes = float(np.mean([s["lane"].batch_size[0] for s in samples]))
    queue.put((statistics.median(times), statistics.median(cpu_times), peak, agents, lanes))


def training(config: HPNetConfig, args: argparse.Namespace) -> None:
    """Print training throughput and peak memory per batch size (one fresh process each)."""
    context = multiprocessing.get_context("spawn")
    for batch_size in args.batch_sizes:
        queue = context.Queue()
        process = context.Process(
            target=_train_worker,
            args=(
                config.to_dict(),
                args.data_root,
                batch_size,
                args.steps,
                args.threads,
                args.malloc,
                queue,
            ),
        )
        process.start()
        wall, cpu, peak, agents, lanes = queue.get()
        process.join()
        print(
            f"  train  batch {batch_size}: {batch_size / wall:6.2f} scenes/s ({wall:.3f} s/step "
            f"wall, {cpu:.3f} s CPU time)  peak RSS {peak:6.0f} MiB  "
            f"(mean {agents:.1f} agents, {lanes:.1f} lanes)"
        )


def _cut(scene: Scene, start: int, stop: int) -> Scene:
    """Frames ``start .. stop - 1`` of a scene."""
    from dataclasses import replace

    a = scene.agents
    frames = slice(start, stop)
    agents = replace(
        a,
        position=a.position[:, frames],
        velocity=a.velocity[:, frames],
        heading=a.heading[:, frames],
        valid=a.valid[:, frames],
    )
    return replace(scene, agents=agents, frame_ids=scene.frame_ids[frames])


@torch.no_grad()
def streaming(config: HPNetConfig, scene: Scene, label: str, threads: int) -> None:
    """Print the median per-frame latency of streaming vs recomputing the window."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = HPNet(config).eval().requires_grad_(False)
    stream = StreamingHPNet(model)
    stream.set_map(scene.lane_graph)
    steps = config.history_steps
    stream_ms, window_ms, stream_cpu, window_cpu, counts = [], [], [], [], []
    for t in tqdm(range(scene.num_frames), desc="  stream", leave=False):
        frame = StreamFrame.at(scene, t)
        start, cpu_start = time.perf_counter(), time.process_time()
        stream.step(frame)
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
        if t < steps:
            continue
        stream_ms.append(1e3 * elapsed)
        stream_cpu.append(1e3 * cpu)
        counts.append(len(frame.track_ids))
        batch = collate_scenes([scene_to_sample(_cut(scene, t + 1 - steps, t + 1))])
        start, cpu_start = time.perf_counter(), time.process_time()
        model(batch)
        window_ms.append(1e3 * (time.perf_counter() - start))
        window_cpu.append(1e3 * (time.process_time() - cpu_start))
    lanes = stream._lane["mask"].shape[1]
    s, w = statistics.median(stream_ms), statistics.median(window_ms)
    print(
        f"  stream ({label}) {np.mean(counts):.1f} agents, {lanes} lanes, {len(stream_ms)} frames:"
        f" streaming {s:7.1f} ms/frame (median), recomputing {steps} steps {w:7.1f} ms/frame, "
        f"ratio {w / s:.1f}x"
    )
    s, w = statistics.median(stream_cpu), statistics.median(window_cpu)
    print(
        f"    CPU time per frame: streaming {s:7.1f} ms, recomputing {w:7.1f} ms, "
        f"ratio {w / s:.1f}x"
    )
    # machine-independent work per frame (matmul FLOPs), on the last frame
    with FlopCounterMode(display=False) as counter:
        stream.step(StreamFrame.at(scene))
    stream_flops = counter.get_total_flops()
    with FlopCounterMode(display=False) as counter:
        model(batch)
    print(
        f"  matmul GFLOP per frame: streaming {stream_flops / 1e9:.2f}, recomputing "
        f"{counter.get_total_flops() / 1e9:.2f}"
    )


@torch.no_grad()
def batched_streaming(config: HPNetConfig, batch: int, agents: int, frames: int) -> None:
    """Print the median time of one :func:`step_streams` call over ``batch`` streams against
    the same streams' steps one after another (the same frames, interleaved frame by frame)."""
    torch.manual_seed(0)
    model = HPNet(config).eval().requires_grad_(False)
    scenes = two_map_scenes(batch, agents, frames)
    together, alone = [], []
    for scene in scenes:
        for streams in (together, alone):
            streams.append(StreamingHPNet(model))
            streams[-1].set_map(scene.lane_graph)
    timings: dict[str, list[list[float]]] = {"separate": [[], []], "batched": [[], []]}
    for t in range(frames):
        step = [StreamFrame.at(scene, t) for scene in scenes]
        for name, run in (
            ("separate", lambda step=step: [s.step(f) for s, f in zip(alone, step, strict=True)]),
            ("batched", lambda step=step: step_streams(together, step)),
        ):
            start, cpu_start = time.perf_counter(), time.process_time()
            run()
            if t >= config.history_steps:  # warm-up: the caches fill
                timings[name][0].append(1e3 * (time.perf_counter() - start))
                timings[name][1].append(1e3 * (time.process_time() - cpu_start))
    for which, label in ((0, "wall"), (1, "CPU time")):
        separate = statistics.median(timings["separate"][which])
        batched = statistics.median(timings["batched"][which])
        one = separate / batch
        print(
            f"    {label:8s} B={batch}: one call {batched:6.1f} ms "
            f"({batched / batch:5.1f} ms/scene), {batch} separate steps {separate:6.1f} ms "
            f"({one:5.1f} ms/scene): "
            f"call / one scene's step {batched / one:4.2f}x, speed-up {separate / batched:4.2f}x"
        )


def matmul_rate(rows: int, dim: int, threads: int, repeats: int = 200) -> float:
    """GFLOP/s (process CPU time) of one ``[rows, dim] x [dim, 4 dim]`` linear layer, the
    feed-forward shape of a streamed frame: the arithmetic ceiling of the model's matmuls."""
    torch.set_num_threads(threads)
    x, weight, bias = torch.randn(rows, dim), torch.randn(4 * dim, dim), torch.randn(4 * dim)
    for _ in range(10):
        torch.nn.functional.linear(x, weight, bias)
    start = time.process_time()
    for _ in range(repeats):
        torch.nn.functional.linear(x, weight, bias)
    return 2.0 * rows * dim * 4 * dim * repeats / (time.process_time() - start) / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--config",
        nargs="+",
        default=[ROOT / "configs/model/interaction.yaml", ROOT / "configs/model/small.yaml"],
    )
    parser.add_argument("--data-root", default=os.environ.get("HPNET_INTERACTION_ROOT"))
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--steps", type=int, default=8, help="timed training steps")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--stream-agents", type=int, default=30)
    parser.add_argument("--stream-frames", type=int, default=40)
    parser.add_argument(
        "--stream-batch",
        type=int,
        nargs="*",
        default=[1, 4, 8],
        help="streams per batched step call (none: skip the batched-streaming figures)",
    )
    parser.add_argument("--batch-agents", type=int, default=20)
    parser.add_argument("--skip-training", action="store_true")
    parser.add_argument(
        "--refine-frame",
        nargs="+",
        choices=["current", "midpoint"],
        help="measure each configuration with these refine_frame values (default: its own)",
    )
    parser.add_argument(
        "--malloc",
        choices=["keep", "default"],
        default="keep",
        help="keep: glibc keeps freed memory for reuse (prediction.allocator, as the training "
        "commands do); default: glibc's own thresholds",
    )
    args = parser.parse_args()
    kept = args.malloc == "keep" and keep_freed_memory()
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {args.threads} threads, "
        f"malloc {'keeps freed memory' if kept else 'defaults'}, "
        f"{'real INTERACTION data at ' + args.data_root if args.data_root else 'synthetic scenes'}"
    )
    scenes = _stream_scenes(args.data_root, args.stream_agents, args.stream_frames)
    for path in args.config:
        loaded = HPNetConfig.from_yaml(path)
        for frame in args.refine_frame or [loaded.refine_frame]:
            measure(dataclasses.replace(loaded, refine_frame=frame), Path(path).name, scenes, args)


def measure(
    config: HPNetConfig, name: str, scenes: dict[str, Scene], args: argparse.Namespace
) -> None:
    """Print every figure of one configuration."""
    count = sum(p.numel() for p in HPNet(config).parameters())
    print(f"{name} (refine_frame {config.refine_frame}): {count / 1e6:.3f} M parameters")
    if not args.skip_training:
        training(config, args)
    rows = args.stream_agents * config.num_modes
    print(
        f"  matmul ceiling: [{rows}, {config.hidden_dim}] x [{config.hidden_dim}, "
        f"{4 * config.hidden_dim}] linear at "
        f"{matmul_rate(rows, config.hidden_dim, args.threads):.1f} GFLOP per CPU-second"
    )
    for label, scene in scenes.items():
        streaming(config, scene, label, args.threads)
    if args.stream_batch:
        print(f"  batched streaming, {args.batch_agents} agents a scene, two synthetic maps:")
    for batch in args.stream_batch:
        batched_streaming(config, batch, args.batch_agents, args.stream_frames)


if __name__ == "__main__":
    main()
