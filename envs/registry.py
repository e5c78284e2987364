"""The one list of :mod:`envs` environment names, and how to get each environment from its name.

======================= ================= ================================ ==============
name (module ``envs.*``) short name        Gymnasium id (single agent)      map
======================= ================= ================================ ==============
``intersection_v0``     ``intersection``  ``hpnet_marl/Intersection-v0``   procedural
``roundabout_v0``       ``roundabout``    ``hpnet_marl/Roundabout-v0``     procedural
``merge_v0``            ``merge``         ``hpnet_marl/Merge-v0``          procedural
``interaction_v0``      ``interaction``   ``hpnet_marl/Interaction-v0``    a real recording
======================= ================= ================================ ==============

Every user of names reads :data:`ENVIRONMENTS`: the rendering CLI (:mod:`envs.render`, its
``--scenario`` takes the short names), recording (:mod:`envs.generate`, the procedural ones),
the Gymnasium ids (:mod:`envs.registration`) and ``hpnet_marl.make_env``. Importing this module
imports no environment: :meth:`EnvironmentEntry.module` does, when asked.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # for the annotations only: importing the registry imports no environment
    from envs.environment import DeclaredEnv


@dataclass(frozen=True)
class EnvironmentEntry:
    """One environment of :mod:`envs`.

    Attributes:
        name: the PettingZoo name, also the module ``envs.<name>``, e.g. ``"intersection_v0"``.
        short_name: the command lines' name, e.g. ``"intersection"``; for a procedural map also
            its kind in :mod:`envs.procedural`.
        gym_id: the Gymnasium id of its single-agent version (:mod:`envs.single_agent`).
        procedural: the map is built by :mod:`envs.procedural` (else it is a real recording's).
    """

    name: str
    short_name: str
    gym_id: str
    procedural: bool

    def module(self) -> ModuleType:
        """The environment module ``envs.<name>`` (imported now)."""
        return importlib.import_module(f"envs.{self.name}")

    def default_config(self) -> Any:
        """The environment's config dataclass with its defaults."""
        return self.module().parallel_env.config_class()


ENVIRONMENTS: dict[str, EnvironmentEntry] = {
    entry.name: entry
    for entry in (
        EnvironmentEntry("intersection_v0", "intersection", "hpnet_marl/Intersection-v0", True),
        EnvironmentEntry("roundabout_v0", "roundabout", "hpnet_marl/Roundabout-v0", True),
        EnvironmentEntry("merge_v0", "merge", "hpnet_marl/Merge-v0", True),
        EnvironmentEntry("interaction_v0", "interaction", "hpnet_marl/Interaction-v0", False),
    )
}
"""Environment name -> its entry, in the order the docs list them."""

PROCEDURAL: tuple[EnvironmentEntry, ...] = tuple(e for e in ENVIRONMENTS.values() if e.procedural)
"""The environments on procedural maps."""


def environment(name: str) -> EnvironmentEntry:
    """The entry of environment ``name`` (a key of :data:`ENVIRONMENTS`).

    Raises:
        ValueError: an unknown name (the message lists the known ones).
    """
    if name not in ENVIRONMENTS:
        raise ValueError(f"unknown environment {name!r}; expected one of {tuple(ENVIRONMENTS)}")
    return ENVIRONMENTS[name]


def by_short_name(short_name: str) -> EnvironmentEntry:
    """The entry whose :attr:`~EnvironmentEntry.short_name` is ``short_name``.

    Raises:
        ValueError: an unknown short name (the message lists the known ones).
    """
    for entry in ENVIRONMENTS.values():
        if entry.short_name == short_name:
            return entry
    known = tuple(e.short_name for e in ENVIRONMENTS.values())
    raise ValueError(f"unknown scenario {short_name!r}; expected one of {known}")


def make_parallel_env(name: str, **config: Any) -> DeclaredEnv:
    """``envs.<name>.parallel_env(**config)``: the environment's PettingZoo ``ParallelEnv``.

    Raises:
        ValueError: an unknown name, or a bad config field (from the environment).
    """
    return environment(name).module().parallel_env(**config)
