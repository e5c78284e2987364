"""The environment class behind ``intersection_v0``, ``roundabout_v0`` and ``merge_v0``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from envs.sim.env import DrivingEnv, EnvConfig, Overlay
from envs.sim.traffic import RouteTraffic, TrafficConfig, procedural_map_data


@dataclass(frozen=True)
class ProceduralConfig(EnvConfig):
    """:class:`~envs.sim.env.EnvConfig` plus the map and its traffic.

    Attributes:
        traffic: background traffic and start states.
        map_params: keyword parameters of the procedural map builder as ``(name, value)`` pairs
            or a dict (see :mod:`envs.procedural`); empty for its defaults.
    """

    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    map_params: tuple[tuple[str, float], ...] = ()


class ProceduralEnv(DrivingEnv):
    """A :class:`DrivingEnv` with :class:`RouteTraffic` on a procedural map.

    Args:
        kind: ``"intersection"``, ``"roundabout"`` or ``"merge"``.
        config: the settings.
        render_mode: None or ``"rgb_array"``.
        overlay: drawing hook, see :class:`DrivingEnv`.
    """

    def __init__(
        self,
        kind: str,
        config: ProceduralConfig,
        render_mode: str | None = None,
        overlay: Overlay | None = None,
    ) -> None:
        params = tuple(sorted(dict(config.map_params).items()))  # pairs or a dict
        data = procedural_map_data(kind, params)
        scenario = RouteTraffic(data, config.num_agents, config.traffic, config.world)
        super().__init__(scenario, config, render_mode, overlay)


def make_config(
    cls: type[ProceduralConfig], config: ProceduralConfig | None, overrides: dict[str, Any]
) -> ProceduralConfig:
    """``config`` (default ``cls()``) with keyword overrides of its fields.

    Raises:
        ValueError: an override names no field of ``cls``.
    """
    from dataclasses import fields, replace

    base = cls() if config is None else config
    names = {f.name for f in fields(base)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(
            f"unknown config field(s) {unknown} for {cls.__name__}; fields: {sorted(names)}"
        )
    return replace(base, **overrides)
