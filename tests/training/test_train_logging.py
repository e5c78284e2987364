"""metrics.csv: appended rows, a new column rewrites the header, truncation on resume."""

from __future__ import annotations

import csv
from pathlib import Path

from training.logging_utils import MetricsLogger


def test_rows_union_header_and_truncate(tmp_path: Path) -> None:
    logger = MetricsLogger(tmp_path, tensorboard=False)
    logger.log(1, {"train_loss": 2.5})
    logger.log(2, {"train_loss": 1.25, "val_minJointFDE": 3.0})
    logger.log(3, {"train_loss": 1.0, "val_minJointFDE": 2.0})
    with (tmp_path / "metrics.csv").open(newline="") as file:
        rows = list(csv.reader(file))
    assert rows == [["epoch", "train_loss", "val_minJointFDE"], ["1", "2.5", ""],
                    ["2", "1.25", "3.0"], ["3", "1.0", "2.0"]]
    logger.truncate_after(1)
    logger.log(2, {"train_loss": 0.5, "val_minJointFDE": 4.0})
    assert [(r["epoch"], r["train_loss"]) for r in logger.rows()] == [("1", "2.5"), ("2", "0.5")]
