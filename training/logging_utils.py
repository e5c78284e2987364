"""Per-epoch metrics: appended to ``metrics.csv`` in the run folder, and to TensorBoard if present.

``metrics.csv`` has one row per epoch with an ``epoch`` column first; the header is the union of
the keys seen (the file is rewritten when a later row brings a new key, earlier rows left blank
there). TensorBoard logging happens only when ``torch.utils.tensorboard`` imports (the
``tensorboard`` package is optional).
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any


class MetricsLogger:
    """Appends epoch rows to ``<output>/metrics.csv`` (and TensorBoard scalars when installed).

    Args:
        output: the run folder.
        tensorboard: try to open a TensorBoard writer in ``<output>/tensorboard``.
    """

    def __init__(self, output: str | Path, *, tensorboard: bool = True) -> None:
        self.path = Path(output) / "metrics.csv"
        self._writer = _tensorboard_writer(Path(output) / "tensorboard") if tensorboard else None

    def rows(self) -> list[dict[str, str]]:
        """The rows written so far, as strings keyed by column."""
        if not self.path.is_file():
            return []
        with self.path.open(newline="") as file:
            return list(csv.DictReader(file))

    def truncate_after(self, epoch: int) -> None:
        """Drop rows of epochs after ``epoch`` (a resumed run repeats those epochs)."""
        rows = [r for r in self.rows() if int(float(r["epoch"])) <= epoch]
        self._write_all(rows, self._header(rows))

    def log(self, epoch: int, values: dict[str, Any]) -> None:
        """Append the row ``{"epoch": epoch, **values}``; floats written with full precision."""
        row = {"epoch": epoch, **{k: _format(v) for k, v in values.items()}}
        existing = self.rows()
        header = self._header(existing)
        new_keys = [k for k in row if k not in header]
        if existing and new_keys:
            self._write_all([*existing, row], header + new_keys)
        elif not existing:
            self._write_all([row], list(row))
        else:
            with self.path.open("a", newline="") as file:
                csv.DictWriter(file, fieldnames=header).writerow(row)
        if self._writer is not None:
            for key, value in values.items():
                if isinstance(value, (int, float)) and math.isfinite(value):
                    self._writer.add_scalar(key, value, epoch)
            self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()

    def _header(self, rows: list[dict[str, Any]]) -> list[str]:
        if rows:
            return list(rows[0])
        if self.path.is_file():
            with self.path.open(newline="") as file:
                return next(csv.reader(file), [])
        return []

    def _write_all(self, rows: list[dict[str, Any]], header: list[str]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        with tmp.open("w", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=header, restval="")
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, self.path)


def _format(value: Any) -> Any:
    if hasattr(value, "item"):
        value = value.item()
    if isinstance(value, float):
        return repr(value)
    return value


def _tensorboard_writer(folder: Path):  # returns a SummaryWriter or None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(log_dir=str(folder))
