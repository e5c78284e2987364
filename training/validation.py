"""Checks of a run's inputs made before anything is written, and the output folder's rules.

- :func:`check_ranges`: every :class:`training.config.TrainConfig` field within its range (called
  by the config itself, so a bad value never makes a config).
- :func:`check_paths`: every path a run reads or writes (model YAML, cache, output, device).
- :func:`run_outputs` / :func:`refuse_run_folder`: a folder holding any run output is not
  reused for a new run; :func:`fresh_subfolder` names a new one for ``--eval-only`` / ``--test``.
- :func:`check_finite_loss` / :func:`check_finite_gradient`: a training step with a NaN or inf
  loss or gradient stops the run (:class:`NonFiniteError`) before it changes the weights.
- :class:`OutputGuard`: folders and entries a run creates while preparing (caches, generated
  data) are removed again when preparing fails, so bad input leaves the output as it was.

Every problem is a ``ValueError`` naming the field or path and what was expected.
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

import torch
from torch import Tensor

if TYPE_CHECKING:
    from training.config import TrainConfig

RUN_OUTPUTS = (
    "last.pt",
    "best.pt",
    "metrics.csv",
    "train_steps.csv",
    "metrics_table.json",
    "plots",
    "submission.zip",
    "tensorboard",
)
"""What a run writes into its folder besides the reusable ``cache/`` and quickstart ``data/``."""

SEED_LIMIT = 2**32
"""Seeds are in ``[0, 2**32)`` (numpy's limit)."""

QUICKSTART_SCENARIOS = ("intersection", "roundabout", "merge")
"""The procedural maps the quickstart can record (:data:`envs.procedural.BUILDERS`)."""

_INTEGER_MINIMUM = {
    "stride": 1,
    "max_train_scenes": 0,
    "max_val_scenes": 0,
    "epochs": 1,
    "batch_size": 1,
    "eval_batch_size": 1,
    "num_workers": 0,
    "checkpoint_every": 0,
    "num_plots": 0,
    "quickstart_episodes": 1,
}
"""Integer fields and their least value."""

_NUMBER_RANGE: dict[str, tuple[float, float, bool]] = {
    "lr": (0.0, math.inf, False),
    "min_lr_ratio": (0.0, 1.0, True),
    "weight_decay": (0.0, math.inf, True),
    "warmup_epochs": (0.0, math.inf, True),
    "grad_clip": (0.0, math.inf, True),
    "flip_prob": (0.0, 1.0, True),
    "time_budget_min": (0.0, math.inf, True),
}
"""Float fields: ``(low, high, low included)``; the high end is included when finite, and every
value must be finite."""


def check_ranges(config: TrainConfig) -> None:
    """Raise ``ValueError`` for the first field of ``config`` outside its range.

    Ranges: the integers of :data:`_INTEGER_MINIMUM` at least their minimum; the floats of
    :data:`_NUMBER_RANGE` finite and within their range; ``lane_occlusion`` in ``[0, 1)``;
    ``seed`` and ``quickstart_seed`` in ``[0, 2**32)``; ``quickstart_scenario`` one of
    :data:`QUICKSTART_SCENARIOS`; ``model_config`` and ``output`` non-empty, ``cache_dir``
    None or non-empty.
    """
    for name, low in _INTEGER_MINIMUM.items():
        value = getattr(config, name)
        if value < low:
            raise ValueError(f"{name}: expected an integer >= {low}, got {value}")
    for name, (low, high, low_included) in _NUMBER_RANGE.items():
        value = getattr(config, name)
        above = value >= low if low_included else value > low
        if not (math.isfinite(value) and above and value <= high):
            bracket = "[" if low_included else "("
            top = f"{high:g}]" if math.isfinite(high) else "inf)"
            raise ValueError(
                f"{name}: expected a finite number in {bracket}{low:g}, {top}, got {value}"
            )
    if not (0.0 <= config.lane_occlusion < 1.0):
        raise ValueError(
            f"lane_occlusion: expected a fraction in [0, 1), got {config.lane_occlusion}"
        )
    for name in ("seed", "quickstart_seed"):
        value = getattr(config, name)
        if not 0 <= value < SEED_LIMIT:
            raise ValueError(f"{name}: expected an integer in [0, 2**32), got {value}")
    if config.quickstart_scenario not in QUICKSTART_SCENARIOS:
        raise ValueError(
            f"quickstart_scenario: expected one of {QUICKSTART_SCENARIOS}, got "
            f"{config.quickstart_scenario!r}"
        )
    for name in ("model_config", "output"):
        if not str(getattr(config, name)).strip():
            raise ValueError(f"{name}: expected a path, got an empty string")
    if config.cache_dir is not None and not config.cache_dir.strip():
        raise ValueError("cache_dir: expected a path or null, got an empty string")


def _nearest_existing(path: Path) -> Path:
    path = path.absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_writable_folder(path: Path, name: str) -> None:
    """``path`` is a folder or can be made one (its nearest existing ancestor is a writable
    folder); raise ``ValueError`` naming field ``name`` otherwise."""
    if path.exists() and not path.is_dir():
        raise ValueError(f"{name}: {path} exists and is not a folder")
    ancestor = _nearest_existing(path)
    if not ancestor.is_dir():
        raise ValueError(f"{name}: {path} cannot be created ({ancestor} is not a folder)")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ValueError(f"{name}: {path} cannot be written ({ancestor} is not writable)")


def check_paths(config: TrainConfig, output: Path) -> None:
    """The run's folders can be written and its device exists.

    Args:
        config: the run's config.
        output: the folder this run writes (``config.output``, or an evaluation's subfolder).
    """
    check_writable_folder(output, "output")
    if config.cache_dir:
        check_writable_folder(Path(config.cache_dir), "cache_dir")
    if config.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise ValueError("device: 'cuda' asked for, but no CUDA device is available")


def run_outputs(folder: Path) -> list[str]:
    """The entries of :data:`RUN_OUTPUTS` present in ``folder``."""
    return [name for name in RUN_OUTPUTS if (folder / name).exists()]


def refuse_run_folder(folder: Path, hint: str) -> None:
    """Raise ``ValueError`` when ``folder`` holds any run output (``hint`` says what to do)."""
    found = run_outputs(folder)
    if found:
        raise ValueError(f"{folder} already holds a run ({', '.join(found)}); {hint}")


def fresh_subfolder(parent: Path, prefix: str) -> Path:
    """``parent/<prefix>-NNN`` with the least ``NNN`` (from 001) not yet taken."""
    for number in range(1, 100_000):
        candidate = parent / f"{prefix}-{number:03d}"
        if not candidate.exists():
            return candidate
    raise ValueError(f"{parent}: no free {prefix}-NNN subfolder name")


class OutputGuard:
    """Undo what a run created in ``folders`` when its preparation fails.

    On entry it notes, for each folder, whether it exists and which entries it holds; when the
    ``with`` block raises, folders that did not exist are removed (with any parents made for
    them) and entries that appeared in folders that did exist are removed. Nothing that was
    there before is touched. Leave the block (or call :meth:`commit`) once the run has started.
    """

    def __init__(self, *folders: Path) -> None:
        self._created: list[Path] = []
        self._entries: dict[Path, set[str]] = {}
        for folder in folders:
            folder = folder.absolute()
            if folder.is_dir():
                self._entries[folder] = {p.name for p in folder.iterdir()}
            else:
                top = folder
                while not top.parent.exists() and top.parent != top.parent.parent:
                    top = top.parent
                self._created.append(top)
        self._active = True

    def commit(self) -> None:
        """Keep everything from now on."""
        self._active = False

    def __enter__(self) -> OutputGuard:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        if kind is None or not self._active:
            return
        for top in self._created:
            shutil.rmtree(top, ignore_errors=True)
        for folder, before in self._entries.items():
            if not folder.is_dir():
                continue
            for entry in folder.iterdir():
                if entry.name not in before:
                    if entry.is_dir() and not entry.is_symlink():
                        shutil.rmtree(entry, ignore_errors=True)
                    else:
                        entry.unlink(missing_ok=True)


class NonFiniteError(ValueError):
    """A training step whose loss or gradient is NaN or inf."""


def check_finite_loss(losses: dict, reduce: Callable[[Tensor], Tensor]) -> None:
    """Raise :class:`NonFiniteError` when any process's loss terms are not all finite.

    Args:
        losses: name -> 0-d loss tensor of this process's step.
        reduce: sums a tensor over processes (identity without a process group), so that every
            process stops at the same step.
    """
    bad = [name for name, value in losses.items() if not bool(torch.isfinite(value).all())]
    flag = reduce(torch.tensor([float(bool(bad))], device=next(iter(losses.values())).device))
    if float(flag.sum()) > 0:
        where = ", ".join(f"{name} = {float(losses[name].detach()):g}" for name in bad)
        where = where or "on another process"
        raise NonFiniteError(f"the training loss is not finite ({where})")


def check_finite_gradient(norm: Tensor) -> None:
    """Raise :class:`NonFiniteError` when the global gradient norm is NaN or inf."""
    if not bool(torch.isfinite(norm)):
        raise NonFiniteError(f"the gradient is not finite (global L2 norm {float(norm):g})")
