"""Every import rule of docs/architecture.md, read from the source (function-level imports too).

Rules: ``envs`` never imports torch (nor tensordict, torchrl), ``prediction``, ``hpnet_marl`` or
``training``; ``prediction`` never imports ``hpnet_marl`` or ``training``; ``hpnet_marl`` never
imports ``training``; ``envs/sim`` imports, above itself, only the contract modules and
``envs.angles`` (:data:`SIM_MAY_IMPORT`). :data:`KNOWN_SIM_VIOLATIONS` lists the lazy imports
that still break the last rule (issue 13 removes them); the test fails on a new violation and on
a listed one that is gone, so the list stays true.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

FORBIDDEN: dict[str, tuple[str, ...]] = {
    "envs": ("torch", "tensordict", "torchrl", "prediction", "hpnet_marl", "training"),
    "prediction": ("hpnet_marl", "training"),
    "hpnet_marl": ("training",),
}
"""Package -> the top-level modules it must never import."""

SIM_MAY_IMPORT = ("envs.sim", "envs.lanegraph", "envs.scene", "envs.errors", "envs.angles")
"""What ``envs/sim`` may import from ``envs``: itself, the contracts and the angle wrap below the
I/O layer."""

KNOWN_SIM_VIOLATIONS = {
    ("envs/sim/env.py", "envs.render"),
    ("envs/sim/replay.py", "envs.datasets"),
    ("envs/sim/replay.py", "envs.maps"),
    ("envs/sim/replay.py", "envs.tracks"),
    ("envs/sim/traffic.py", "envs.procedural"),
}
"""``(file, module)`` imports of ``envs/sim`` that reach up into the I/O layer today."""


def imported_modules(path: Path) -> set[str]:
    """Every absolute module name ``path`` imports, anywhere in the file."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def _within(name: str, modules: tuple[str, ...]) -> bool:
    """``name`` is one of ``modules`` or inside one of them."""
    return any(name == module or name.startswith(f"{module}.") for module in modules)


def _files(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_packages_import_only_downwards(package: str) -> None:
    broken = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in _files(package)
        for name in sorted(imported_modules(path))
        if name.split(".")[0] in FORBIDDEN[package]
    ]
    assert _files(package) and not broken, broken


def test_the_simulator_imports_nothing_above_it_but_the_known_cases() -> None:
    found = {
        (str(path.relative_to(ROOT)), name)
        for path in _files("envs/sim")
        for name in imported_modules(path)
        if name.split(".")[0] == "envs" and not _within(name, SIM_MAY_IMPORT)
    }
    assert found - KNOWN_SIM_VIOLATIONS == set(), "new imports above envs/sim"
    assert KNOWN_SIM_VIOLATIONS - found == set(), "fixed: remove them from KNOWN_SIM_VIOLATIONS"


def test_the_reader_sees_function_level_imports(tmp_path: Path) -> None:
    source = tmp_path / "probe.py"
    source.write_text("import os\n\ndef f():\n    from torch import nn\n    import envs.render\n")
    assert imported_modules(source) == {"os", "torch", "envs.render"}
