"""The package layout keeps its promised direction of imports."""

from __future__ import annotations

import subprocess
import sys


def test_envs_never_imports_torch() -> None:
    code = "import sys, envs, envs.scene, envs.lanegraph; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
