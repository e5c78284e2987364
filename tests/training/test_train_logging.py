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
    assert rows == [
        ["epoch", "train_loss", "val_minJointFDE"],
        ["1", "2.5", ""],
        ["2", "1.25", "3.0"],
        ["3", "1.0", "2.0"],
    ]
    resumed = MetricsLogger(tmp_path, tensorboard=False)
    resumed.truncate_after(1)
    resumed.log(2, {"train_loss": 0.5, "val_minJointFDE": 4.0})
    read_back = MetricsLogger(tmp_path, tensorboard=False).rows()
    assert [(r["epoch"], r["train_loss"]) for r in read_back] == [("1", "2.5"), ("2", "0.5")]


def test_step_log_with_its_own_key(tmp_path: Path) -> None:
    steps = MetricsLogger(tmp_path, tensorboard=False, filename="train_steps.csv", key="step")
    for step in (1, 2, 3):
        steps.log(step, {"loss": 1.0 / step})
    steps.truncate_after(2)
    text = (tmp_path / "train_steps.csv").read_text().splitlines()
    assert text == ["step,loss", "1,1.0", "2,0.5"]
