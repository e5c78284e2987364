"""A 2-process CPU DistributedDataParallel run (gloo) through torchrun."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.training.conftest import evaluate_checkpoint

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_two_process_gloo_run_reduces_metrics(tiny_config: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    command = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        str(REPO / "training" / "joint.py"),
        "--config",
        str(tiny_config),
    ]
    done = subprocess.run(command, env=env, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "2 process(es)" in done.stdout
    with (run / "train_steps.csv").open(newline="") as file:
        steps = list(csv.DictReader(file))
    assert [s["step"] for s in steps] == ["1", "2"]  # 8 scenes over 2 ranks at batch 4
    ddp = json.loads((run / "metrics_table.json").read_text())["results"]

    # The same checkpoint evaluated by one process: the all-reduced means must agree.
    single = tmp_path / "single"
    assert evaluate_checkpoint(tiny_config, run / "best.pt", "--output", str(single)) == 0
    alone = json.loads((single / "metrics_table.json").read_text())["results"]
    for method in ("HPNet", "constant velocity"):
        for name, value in alone[method].items():
            assert ddp[method][name] == pytest.approx(value, rel=1e-5, abs=1e-6), (method, name)
