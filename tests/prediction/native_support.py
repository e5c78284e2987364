"""What the tests of the compiled kernels (prediction.native) share."""

from __future__ import annotations

import os
import shutil

import pytest

from prediction import native


def require_library() -> None:
    """Skip the calling test module where no C compiler exists or the kernels are switched off;
    otherwise the library must build and load (a failure is a failure)."""
    if not (os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")):
        pytest.skip("no C compiler to build the kernels with", allow_module_level=True)
    if os.environ.get(native.SWITCH, "1") == "0":
        pytest.skip(f"{native.SWITCH}=0 switches the kernels off", allow_module_level=True)
    assert native.available(), "prediction.native: the library did not build or load"
