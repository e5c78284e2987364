"""The training wall time of MAPPO runs against each other, in one process: what a setting such
as ``--forecasts hpnet`` costs over ``--forecasts off`` for the same frames.

Runs timed one after another differ by more than a setting's cost on a shared machine (the same
command took 1.35x to 1.71x of its ``off`` run in the seventeenth session, ``docs/marl.md``),
because the machine's speed drifts over minutes. Here every ``--run`` is built in this process
(:class:`training.mappo.MappoRun`: the settings of ``training/marl.py``, the shared ones first,
then the run's own), and they are advanced one collected batch at a time, in turn, the order
reversed every round, so neighbouring batches share the machine's speed. It prints, for each
run, the seconds it took to build and the median seconds of a batch (collecting it and
learning from it), and against the first run: the ratio of the summed batch seconds, the
quartiles of the per-round ratio, and the ratio of the whole runs (building included).

Each run keeps random number generators of its own (torch's, numpy's and Python's global ones
are swapped in around each of its batches), so it draws the episodes it would draw alone,
whatever the other runs do: a run's batches are the same in every invocation of the same code,
and only the machine's speed varies. Nothing is written. Run, for the issue-14 roundabout runs::

    OMP_NUM_THREADS=1 python benchmarks/training_wall.py --threads 1 \\
        --run "--forecasts off" --run "--forecasts hpnet --driver-forecasts true" -- \\
        --policy set --env roundabout_v0 --task roundabout_entry --base-driver true \\
        --driver-plan route --driver-horizon 2 --seed 0 --total-frames 12000 --num-envs 8
"""

from __future__ import annotations

import argparse
import random
import shlex
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

# Run as a file, this script's folder comes first on sys.path, and benchmarks/envs.py would
# stand in for the envs package: drop the folder from the path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
from prediction.allocator import keep_freed_memory
from training.checkpoint import CheckpointError
from training.mappo import MappoRun
from training.marl import parse_args
from training.marl_policy_file import check_paths
from training.marl_settings import Args


def run_settings(shared: list[str], runs: list[str]) -> list[Args]:
    """Each run's :class:`Args`: ``training/marl.py``'s flags ``shared``, then the run's own.

    Raises:
        SystemExit: a run whose flags ``training/marl.py`` refuses (its message names the run).
    """
    settings = []
    for run in runs:
        argv = [*shared, *shlex.split(run)]
        try:
            args, namespace = parse_args(argv)
            if namespace.plot or namespace.summary or namespace.evaluate:
                raise ValueError("a report mode (--plot, --summary, --evaluate) is not a run")
            check_paths(args)
        except (ValueError, FileNotFoundError, CheckpointError) as error:
            sys.exit(f"training_wall: --run {run!r}: {error}")
        settings.append(args)
    return settings


class OwnRandomness:
    """The global random number generators of one run (torch's CPU, numpy's, Python's): taken
    from the process when created (just after the run seeded and built itself), swapped in for
    each ``with`` block and out again after it."""

    def __init__(self) -> None:
        self._states = self._current()

    @staticmethod
    def _current() -> tuple:
        return torch.get_rng_state(), np.random.get_state(), random.getstate()

    def __enter__(self) -> None:
        self._outside = self._current()
        self._set(self._states)

    def __exit__(self, *exc: object) -> None:
        self._states = self._current()
        self._set(self._outside)

    @staticmethod
    def _set(states: tuple) -> None:
        torch.set_rng_state(states[0])
        np.random.set_state(states[1])
        random.setstate(states[2])


def _quartiles(values: list[float]) -> tuple[float, float, float]:
    if len(values) < 2:
        return values[0], values[0], values[0]
    low, median, high = statistics.quantiles(values, n=4)
    return low, median, high


def time_runs(settings: list[Args]) -> tuple[list[float], list[list[float]]]:
    """Build every run, then advance them a batch at a time in turn, the order reversed every
    round, each with its own generators: each run's build seconds and batch seconds."""
    runs, randomness, build_seconds = [], [], []
    for args in settings:
        start = time.perf_counter()
        runs.append(MappoRun(args))
        build_seconds.append(time.perf_counter() - start)
        randomness.append(OwnRandomness())
    batch_seconds: list[list[float]] = [[] for _ in runs]
    order = list(range(len(runs)))
    finished = [False] * len(runs)
    while not all(finished):
        stepped = []
        for index in order:
            if finished[index]:
                continue
            start = time.perf_counter()
            with randomness[index]:
                batch = runs[index].next_batch()
            if batch is None:
                finished[index] = True
                continue
            batch_seconds[index].append(time.perf_counter() - start)
            stepped.append(index)
        order.reverse()
        if stepped:
            done = max(len(batch_seconds[index]) for index in stepped)
            lasts = ", ".join(f"{batch_seconds[index][-1]:.2f} s" for index in sorted(stepped))
            print(f"  round {done}: {lasts}", flush=True)
    for run in runs:
        run.close()
    return build_seconds, batch_seconds


def print_table(
    names: list[str], build_seconds: list[float], batch_seconds: list[list[float]]
) -> None:
    """Each run's figures against the first run's (see the module docstring)."""
    base_batches, base_total = batch_seconds[0], build_seconds[0] + sum(batch_seconds[0])
    print()
    print(
        "| run | build s | batches | median batch s | batches / first's | per-round ratio "
        "(quartiles) | whole run / first's |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, build, seconds in zip(names, build_seconds, batch_seconds, strict=True):
        rounds = min(len(seconds), len(base_batches))
        low, median, high = _quartiles([seconds[i] / base_batches[i] for i in range(rounds)])
        print(
            f"| {name} | {build:.1f} | {len(seconds)} | {statistics.median(seconds):.2f} | "
            f"{sum(seconds) / sum(base_batches):.3f} | {median:.3f} ({low:.3f}-{high:.3f}) | "
            f"{(build + sum(seconds)) / base_total:.3f} |"
        )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--run",
        action="append",
        required=True,
        help="one run's own training/marl.py flags, quoted (give --run twice or more; the "
        "first is the baseline)",
    )
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    parser.add_argument(
        "shared", nargs="*", help="training/marl.py flags every run shares (after --)"
    )
    options = parser.parse_args(argv)
    if len(options.run) < 2:
        parser.error("give --run at least twice: the baseline and a run to time against it")
    settings = run_settings(options.shared, options.run)
    if options.threads is not None:
        torch.set_num_threads(options.threads)
    keep_freed_memory()  # as training/marl.py does
    print(f"torch threads {torch.get_num_threads()}; shared flags: {shlex.join(options.shared)}")
    print_table(options.run, *time_runs(settings))


if __name__ == "__main__":
    main()
