"""Run logs: per-epoch metrics in ``metrics.csv``, per-step losses in ``train_steps.csv``, and
TensorBoard scalars when the optional ``tensorboard`` package is installed.

A log is a CSV file with its key column (``epoch`` or ``step``) first; the header is the union of
the keys seen (the file is rewritten when a later row brings a new key, earlier rows blank
there). Rows are kept in memory after the first read, so appending costs one line.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any


class MetricsLogger:
    """Appends rows to ``<output>/<filename>`` (and TensorBoard scalars when installed).

    Args:
        output: the run folder.
        tensorboard: also write TensorBoard scalars to ``<output>/tensorboard`` if
            ``torch.utils.tensorboard`` imports.
        filename: the CSV file's name.
        key: the first column, the row's index (an int).
    """

    def __init__(
        self,
        output: str | Path,
        *,
        tensorboard: bool = True,
        filename: str = "metrics.csv",
        key: str = "epoch",
    ) -> None:
        self.path = Path(output) / filename
        self.key = key
        self._rows: list[dict[str, Any]] | None = None
        self._header: list[str] = []
        self._writer = _tensorboard_writer(Path(output) / "tensorboard") if tensorboard else None

    def rows(self) -> list[dict[str, Any]]:
        """The rows written so far (values as text when read back from an existing file)."""
        if self._rows is None:
            self._rows, self._header = [], []
            if self.path.is_file():
                with self.path.open(newline="") as file:
                    reader = csv.DictReader(file)
                    self._rows = list(reader)
                    self._header = list(reader.fieldnames or [])
        return self._rows

    def truncate_after(self, index: int) -> None:
        """Drop rows whose key is above ``index`` (a resumed run repeats them)."""
        kept = [r for r in self.rows() if int(float(r[self.key])) <= index]
        if len(kept) != len(self.rows()):
            self._rows = kept
            self._write_all()

    def log(self, index: int, values: dict[str, Any]) -> None:
        """Append the row ``{key: index, **values}``; floats written with full precision."""
        rows = self.rows()
        row = {self.key: index, **{k: _format(v) for k, v in values.items()}}
        rows.append(row)
        new_keys = [k for k in row if k not in self._header]
        if new_keys:
            self._header += new_keys
            self._write_all()
        else:
            with self.path.open("a", newline="") as file:
                csv.DictWriter(file, fieldnames=self._header, restval="").writerow(row)
        if self._writer is not None:
            for name, value in values.items():
                if isinstance(value, (int, float)) and math.isfinite(value):
                    self._writer.add_scalar(name, value, index)
            self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()

    def _write_all(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with tmp.open("w", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=self._header, restval="")
            writer.writeheader()
            writer.writerows(self.rows())
        os.replace(tmp, self.path)


def _format(value: Any) -> Any:
    if hasattr(value, "item"):
        value = value.item()
    if isinstance(value, float):
        return repr(value)
    return value


def _tensorboard_writer(folder: Path):  # returns a SummaryWriter, or None without tensorboard
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(log_dir=str(folder))
