"""The one registry of environment names (:mod:`envs.registry`) and the places that read it."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

from envs import generate, registration, registry, render
from envs.environment import DeclaredEnv


def test_every_entry_names_a_pettingzoo_shaped_module() -> None:
    assert list(registry.ENVIRONMENTS) == [
        "intersection_v0",
        "roundabout_v0",
        "merge_v0",
        "interaction_v0",
    ]
    for name, entry in registry.ENVIRONMENTS.items():
        module = entry.module()
        assert module is importlib.import_module(f"envs.{name}") and entry.name == name
        assert issubclass(module.parallel_env, DeclaredEnv)
        assert callable(module.raw_env) and callable(module.env)
        assert module.metadata["name"] == name
        assert entry.default_config() == module.parallel_env.config_class()
        assert registry.by_short_name(entry.short_name) is entry
    assert [e.short_name for e in registry.PROCEDURAL] == ["intersection", "roundabout", "merge"]


def test_unknown_names_are_clear_errors() -> None:
    with pytest.raises(ValueError, match=r"unknown environment 'highway_v0'.*merge_v0"):
        registry.make_parallel_env("highway_v0")
    with pytest.raises(ValueError, match=r"unknown scenario 'highway'.*roundabout"):
        registry.by_short_name("highway")


def test_make_parallel_env_builds_the_modules_env() -> None:
    env = registry.make_parallel_env("roundabout_v0", num_agents=2)
    assert type(env) is registry.environment("roundabout_v0").module().parallel_env
    assert env.possible_agents == ["agent_0", "agent_1"]


def test_generation_rendering_and_gymnasium_ids_read_the_registry() -> None:
    assert set(generate.TRAFFIC) == {e.short_name for e in registry.PROCEDURAL}
    for entry in registry.PROCEDURAL:
        assert generate.TRAFFIC[entry.short_name] == entry.default_config().traffic
    assert {
        e.gym_id: f"envs.single_agent:{e.short_name}" for e in registry.ENVIRONMENTS.values()
    } == registration.GYM_IDS
    env = render.rendering_env("merge")
    assert env.metadata["name"] == "merge_v0" and env.render_mode == "rgb_array"


def test_importing_the_registry_imports_no_environment() -> None:
    code = "import sys, envs; print(sorted(m for m in sys.modules if m.endswith('_v0')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize(
    "argv",
    [["-m", "envs.render", "--help"], ["-m", "envs.generate", "--help"]],
)
def test_the_command_lines_offer_the_registrys_names(argv) -> None:
    out = subprocess.run([sys.executable, *argv], capture_output=True, text=True, check=True)
    for entry in registry.PROCEDURAL:
        assert entry.short_name in out.stdout
    assert ("interaction" in out.stdout) == (argv[1] == "envs.render")
