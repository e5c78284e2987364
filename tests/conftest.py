"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def interaction_root() -> Path:
    """The real INTERACTION folder named by ``$HPNET_INTERACTION_ROOT``; skips when absent."""
    root = os.environ.get("HPNET_INTERACTION_ROOT")
    if not root:
        pytest.skip("HPNET_INTERACTION_ROOT is not set: real INTERACTION data is not available")
    path = Path(root)
    if not path.is_dir():
        pytest.skip(f"HPNET_INTERACTION_ROOT={root} is not a folder")
    return path
