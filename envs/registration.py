"""Gymnasium ids of the single-agent environments (:mod:`envs.single_agent`).

``import envs`` calls :func:`register_gym_envs`, so after it ``gymnasium.make`` knows:

============================== ==================== =================================
id                             environment          other traffic
============================== ==================== =================================
``hpnet_marl/Intersection-v0`` ``intersection_v0``  IDM
``hpnet_marl/Roundabout-v0``   ``roundabout_v0``    IDM
``hpnet_marl/Merge-v0``        ``merge_v0``         IDM
``hpnet_marl/Interaction-v0``  ``interaction_v0``   the log (``background="idm"``: IDM)
============================== ==================== =================================

Without importing anything first, ``gymnasium.make("envs:hpnet_marl/Merge-v0")`` imports
``envs`` itself. The entry points are strings, so registering imports no environment module;
this module imports only Gymnasium's registry and :mod:`envs.registry` (never torch).
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from envs.registry import ENVIRONMENTS

GYM_IDS: dict[str, str] = {
    entry.gym_id: f"envs.single_agent:{entry.short_name}" for entry in ENVIRONMENTS.values()
}
"""Gymnasium id -> entry point (a function of :mod:`envs.single_agent` named by the
environment's short name), for every environment of :data:`envs.registry.ENVIRONMENTS`."""


def register_gym_envs() -> None:
    """Registers :data:`GYM_IDS` (ids already registered are left as they are)."""
    for env_id, entry_point in GYM_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point)
