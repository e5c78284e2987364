"""Every import rule of docs/architecture.md, read from the source (function-level and relative
imports too).

Rules: ``envs`` never imports torch (nor tensordict, torchrl), ``prediction``, ``hpnet_marl`` or
``training``; ``prediction`` never imports ``hpnet_marl`` or ``training``; ``hpnet_marl`` never
imports ``training``; ``envs/sim`` imports, above itself, only the contract modules and
``envs.angles`` (:data:`SIM_MAY_IMPORT`); the contracts and the file I/O modules beside the
simulator import only each other (:data:`IO_MODULES`), never ``envs.sim`` nor the modules that
join it to them. The checks run on the repository and, to show that they can fail, on a
small tree that breaks each rule once.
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

IO_MODULES = (
    "envs.scene",
    "envs.lanegraph",
    "envs.errors",
    "envs.angles",
    "envs.maps",
    "envs.tracks",
    "envs.cases",
    "envs.segment",
    "envs.datasets",
    "envs.procedural",
)
"""The contracts, the angle wrap and the file I/O modules: they import, of ``envs``, only one
another."""


def _module_name(path: Path, root: Path) -> str:
    """``envs.sim.env`` for ``root/envs/sim/env.py`` (``envs.sim`` for its ``__init__.py``)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path, root: Path = ROOT) -> set[str]:
    """Every absolute module name ``path`` imports, anywhere in the file; relative imports
    (``from ..render import x``) are resolved against ``path``'s package under ``root``."""
    package = _module_name(path, root).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            names.add(".".join([*base, *([node.module] if node.module else [])]))
    return names


def _within(name: str, modules: tuple[str, ...]) -> bool:
    """``name`` is one of ``modules`` or inside one of them."""
    return any(name == module or name.startswith(f"{module}.") for module in modules)


def _files(root: Path, package: str) -> list[Path]:
    return sorted((root / package).rglob("*.py"))


def downward_violations(root: Path, package: str) -> list[str]:
    """``"<file> imports <module>"`` for every import of ``package`` that its
    :data:`FORBIDDEN` list names."""
    return [
        f"{path.relative_to(root)} imports {name}"
        for path in _files(root, package)
        for name in sorted(imported_modules(path, root))
        if name.split(".")[0] in FORBIDDEN[package]
    ]


def simulator_violations(root: Path) -> set[tuple[str, str]]:
    """``(file, module)`` for every import of ``envs/sim`` of an ``envs`` module above it."""
    return {
        (str(path.relative_to(root)), name)
        for path in _files(root, "envs/sim")
        for name in imported_modules(path, root)
        if name.split(".")[0] == "envs" and not _within(name, SIM_MAY_IMPORT)
    }


def io_violations(root: Path) -> set[tuple[str, str]]:
    """``(file, module)`` for every import of an :data:`IO_MODULES` file of another ``envs``
    module."""
    return {
        (str(path.relative_to(root)), name)
        for module in IO_MODULES
        if (path := root / f"{module.replace('.', '/')}.py").is_file()
        for name in imported_modules(path, root)
        if name.split(".")[0] == "envs" and not _within(name, IO_MODULES)
    }


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_packages_import_only_downwards(package: str) -> None:
    broken = downward_violations(ROOT, package)
    assert _files(ROOT, package) and not broken, broken


def test_the_simulator_imports_nothing_above_it() -> None:
    assert _files(ROOT, "envs/sim")
    assert simulator_violations(ROOT) == set(), "envs/sim imports modules above it"


def test_the_io_modules_import_neither_the_simulator_nor_the_modules_above() -> None:
    assert all((ROOT / f"{m.replace('.', '/')}.py").is_file() for m in IO_MODULES)
    assert io_violations(ROOT) == set()


def test_the_reader_sees_function_level_and_relative_imports(tmp_path: Path) -> None:
    source = tmp_path / "envs" / "sim" / "probe.py"
    source.parent.mkdir(parents=True)
    source.write_text(
        "import os\nfrom . import world\nfrom ..render import x\n\n"
        "def f():\n    from torch import nn\n    import envs.render\n"
    )
    assert imported_modules(source, tmp_path) == {
        "os",
        "envs.sim",
        "envs.render",
        "torch",
    }


BROKEN_TREE = {
    "envs/sim/env.py": "def render():\n    from envs.drawing import FrameRenderer\n",
    "envs/sim/replay.py": "from ..recordings import load_log\nfrom envs.scene import Scene\n",
    "envs/sim/world.py": "import numpy\nfrom envs.sim import paths\nfrom envs.errors import E\n",
    "envs/maps.py": "def f():\n    import torch\n",
    "envs/tracks.py": "from envs.errors import E\nfrom envs.sim.world import World\n",
    "envs/cases.py": "from .tracks import read_tracks\nfrom .registry import ENVIRONMENTS\n",
    "prediction/model.py": "from hpnet_marl import make_env\n",
    "hpnet_marl/glue.py": "import training.marl\n",
}
"""A tree that breaks each rule once (and keeps some allowed imports)."""


def test_each_rule_fails_when_broken(tmp_path: Path) -> None:
    for name, text in BROKEN_TREE.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    assert simulator_violations(tmp_path) == {
        ("envs/sim/env.py", "envs.drawing"),
        ("envs/sim/replay.py", "envs.recordings"),
    }
    assert io_violations(tmp_path) == {
        ("envs/tracks.py", "envs.sim.world"),
        ("envs/cases.py", "envs.registry"),
    }
    assert downward_violations(tmp_path, "envs") == ["envs/maps.py imports torch"]
    assert downward_violations(tmp_path, "prediction") == ["prediction/model.py imports hpnet_marl"]
    assert downward_violations(tmp_path, "hpnet_marl") == [
        "hpnet_marl/glue.py imports training.marl"
    ]
