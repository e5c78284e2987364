"""The trainer's configuration: a frozen dataclass, loaded from YAML, with ``key=value`` overrides.

A config file is a YAML mapping whose keys are the fields of :class:`TrainConfig`. ``model`` is a
mapping of :class:`prediction.HPNetConfig` fields that override the model YAML named by
``model_config``. On the command line every field can be overridden as ``key=value`` or
``--field-name VALUE`` (the value parsed by the field's type, :mod:`training.cli`; each field's
``Attributes`` entry is its ``--help`` text) and every model field as ``model.key=value`` (the value
parsed as YAML, then checked by ``HPNetConfig``). An unknown key is a :class:`ValueError` that
lists the valid ones.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from prediction.losses import JointObjective
from training.cli import optional_inner, parse_overrides
from training.validation import check_ranges

DATA_SOURCES = ("auto", "cases", "recordings", "quickstart")
AMP_MODES = ("bf16", "fp16", "none")


@dataclass(frozen=True)
class TrainConfig:
    """Every setting of a supervised HPNet run.

    Attributes:
        model_config: path of the model YAML (:meth:`prediction.HPNetConfig.from_yaml`), relative
            paths resolved against the current folder, then against the project root.
        model: model fields overriding the model YAML (e.g. ``{"use_hp_attention": False}``).
        data_source: ``"auto"`` / ``"cases"`` / ``"recordings"`` (passed to
            :class:`envs.datasets.InteractionDataset`), or ``"quickstart"``: data generated into
            ``<output>/data`` on the first run and reused afterwards.
        data_root: the INTERACTION root (``--data-root``); unused by the quickstart.
        train_roots: further INTERACTION roots that only train (``train_roots=[A, B]`` on the
            command line): every frame of their recordings (``data_source=recordings`` or
            ``auto`` without case files), or their ``train/`` case files. Validation stays on
            ``data_root``. A root without data, a scenario without its map, or a recording (or
            case file) that two roots share, by path or by content, is an error before anything
            is written.
        output: the run folder (checkpoints, ``metrics.csv``, tables, plots, submission).
        cache_dir: the preprocessing cache; None means ``<output>/cache``.
        train_fraction: recordings only: the leading fraction of each recording used for training.
        stride: recordings only: frames between the starts of successive 40-frame cases.
        max_train_scenes: use at most this many training scenes (0: all), the first ones.
        max_val_scenes: use at most this many validation scenes (0: all).
        epochs: training epochs.
        batch_size: scenes per optimiser step and process.
        eval_batch_size: scenes per evaluation batch.
        lr: peak learning rate (reached after warm-up).
        min_lr_ratio: the cosine decay's final learning rate as a fraction of ``lr``.
        weight_decay: AdamW decoupled weight decay, not applied to biases, norms and embeddings.
        warmup_epochs: epochs (may be fractional) of linear warm-up from 0 to ``lr``.
        grad_clip: maximum global gradient L2 norm (0 disables clipping).
        loss_winner: the winner-takes-all rule (:class:`prediction.losses.JointObjective`):
            ``"endpoint"`` (the paper's summed endpoint error) or ``"trajectory"``.
        loss_score_target: the mode the score loss labels: ``"proposal"`` (the regressed
            mode) or ``"refined"`` (the best refined mode, the one minJointFDE picks).
        loss_min_history: supervise an agent at a step only when it is observed at that many
            frames up to it (1: whenever observed).
        loss_vehicles_only: supervise cars only.
        flip_prob: probability of the horizontal-flip augmentation per training scene.
        lane_occlusion: fraction of lanes dropped per training scene.
        seed: seed of every random choice (model init, data order, augmentation, dropout).
        num_workers: DataLoader worker processes.
        device: ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``.
        amp: autocast dtype on CUDA (``"bf16"``, ``"fp16"`` with a gradient scaler, or
            ``"none"``); CPU runs always use float32.
        checkpoint_every: also write ``last.pt`` every this many optimiser steps within an
            epoch (0: at epoch ends only), so ``--resume`` loses at most that many steps.
        time_budget_min: stop training after this many minutes of wall time (0: no limit); the
            epoch in progress ends early and the run is evaluated as usual.
        num_plots: validation scenes plotted at the end of a run.
        quickstart_scenario: the simulator scenario the quickstart records.
        quickstart_episodes: simulator episodes the quickstart records.
        quickstart_seed: seed of the quickstart's data generation.
    """

    model_config: str = "configs/model/interaction.yaml"
    model: dict[str, Any] = field(default_factory=dict)
    data_source: str = "auto"
    data_root: str | None = None
    train_roots: list[str] = field(default_factory=list)
    output: str = "runs/interaction"
    cache_dir: str | None = None
    train_fraction: float = 0.8
    stride: int = 10
    max_train_scenes: int = 0
    max_val_scenes: int = 0
    epochs: int = 64
    batch_size: int = 16
    eval_batch_size: int = 32
    lr: float = 3e-4
    min_lr_ratio: float = 0.0
    weight_decay: float = 1e-4
    warmup_epochs: float = 1.0
    grad_clip: float = 5.0
    loss_winner: str = "endpoint"
    loss_score_target: str = "proposal"
    loss_min_history: int = 1
    loss_vehicles_only: bool = False
    flip_prob: float = 0.5
    lane_occlusion: float = 0.2
    seed: int = 0
    num_workers: int = 0
    device: str = "auto"
    amp: str = "bf16"
    checkpoint_every: int = 0
    time_budget_min: float = 0.0
    num_plots: int = 4
    quickstart_scenario: str = "intersection"
    quickstart_episodes: int = 40
    quickstart_seed: int = 0

    def __post_init__(self) -> None:
        if self.data_source not in DATA_SOURCES:
            raise ValueError(
                f"data_source: expected one of {DATA_SOURCES}, got {self.data_source!r}"
            )
        if self.amp not in AMP_MODES:
            raise ValueError(f"amp: expected one of {AMP_MODES}, got {self.amp!r}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"device: expected 'auto', 'cpu' or 'cuda', got {self.device!r}")
        for name in ("epochs", "batch_size", "eval_batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {getattr(self, name)}")
        if not 0.0 < self.train_fraction < 1.0:
            raise ValueError(
                f"train_fraction: expected a value in (0, 1), got {self.train_fraction}"
            )
        if not all(isinstance(root, str) and root for root in self.train_roots):
            raise ValueError(
                f"train_roots: expected a list of folder paths, got {self.train_roots!r}"
            )
        self.objective()  # checks the loss_* fields
        if not isinstance(self.model, dict):
            raise ValueError(f"model: expected a mapping of model fields, got {self.model!r}")
        check_ranges(self)

    def objective(self) -> JointObjective:
        """The loss choices of the ``loss_*`` fields."""
        try:
            return JointObjective(
                winner=self.loss_winner,
                score_target=self.loss_score_target,
                min_history=self.loss_min_history,
                vehicles_only=self.loss_vehicles_only,
            )
        except ValueError as error:
            raise ValueError(f"loss_{error}") from None

    @classmethod
    def valid_keys(cls) -> list[str]:
        """The field names a config file or override may set."""
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, where: str = "config") -> TrainConfig:
        """Build a config from a mapping; unknown keys raise a ValueError listing the valid ones."""
        if not isinstance(data, dict):
            raise ValueError(
                f"{where}: expected a mapping of config keys, got {type(data).__name__}"
            )
        unknown = sorted(set(data) - set(cls.valid_keys()))
        if unknown:
            raise ValueError(
                f"{where}: unknown key(s) {unknown}; valid keys are: {', '.join(cls.valid_keys())}"
            )
        values = {}
        hints = typing.get_type_hints(cls)
        for key, value in data.items():
            values[key] = _check_type(key, value, hints[key], where)
        return cls(**values)

    @classmethod
    def from_yaml(cls, path: str | Path) -> TrainConfig:
        """Read a YAML config file (a mapping of :class:`TrainConfig` fields)."""
        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text())
        except OSError as error:
            raise ValueError(f"{path}: cannot read the config file: {error}") from error
        except yaml.YAMLError as error:
            raise ValueError(f"{path}: not valid YAML: {error}") from error
        return cls.from_dict(data or {}, where=str(path))

    def to_dict(self) -> dict[str, Any]:
        """Plain data (str, int, float, bool, None, dict) that :meth:`from_dict` reads back."""
        data = dataclasses.asdict(self)
        data["model"] = dict(self.model)
        data["train_roots"] = list(self.train_roots)
        return data

    def with_overrides(self, overrides: list[str]) -> TrainConfig:
        """Apply ``key=value`` / ``model.key=value`` strings; the value is parsed by the key's type
        (:func:`training.cli.parse_overrides`).

        Raises:
            ValueError: a string without ``=``, an unknown key (the message lists the valid keys),
                or a value that does not parse as the field's type.
        """
        values, entries = parse_overrides(overrides, TrainConfig, nested=("model",))
        data = {**self.to_dict(), **values}
        data["model"] = {**data["model"], **entries["model"]}
        return TrainConfig.from_dict(data, where="overrides")


def _check_type(key: str, value: Any, annotation: Any, where: str) -> Any:
    """Check a YAML value against the field type (ints are accepted for floats)."""
    inner, optional = optional_inner(annotation)
    if value is None:
        if optional:
            return None
        raise ValueError(f"{where}: {key}: expected a value of type {inner.__name__}, got null")
    origin = typing.get_origin(inner) or inner
    if inner is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if inner is int and isinstance(value, bool):
        raise ValueError(f"{where}: {key}: expected an integer, got {value!r}")
    if not isinstance(value, origin):
        raise ValueError(f"{where}: {key}: expected {origin.__name__}, got {value!r}")
    return value
