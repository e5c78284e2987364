"""``interaction_v0``: PettingZoo driving on a real INTERACTION map with its logged traffic.

Controlled agents take over logged vehicles at a chosen (or random) start frame; the other
vehicles replay the recording (``background="log"``) or are driven by IDM along their logged
paths from their logged state (``background="idm"``); see :mod:`envs.sim.replay`. Each agent's
route is its own logged path, and reaching its end is the goal. Everything else (actions,
observation layout, rewards, ``infos``, ``current_scene`` / ``agent_track_id`` /
``vehicle_states``) is as in the procedural environments (:mod:`envs.intersection_v0`).

Usage::

    from envs import interaction_v0

    env = interaction_v0.parallel_env(root="/path/to/interaction",
                                      scenario="DR_USA_Intersection_EP0", num_agents=4,
                                      background="idm")
    observations, infos = env.reset(seed=0)

``root`` is an INTERACTION folder laid out as the release (``maps/`` and
``recorded_trackfiles/<scenario>/vehicle_tracks_000.csv``); by default
``$HPNET_INTERACTION_ROOT``. Agents' track ids in the Scene are the log's track ids.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from envs.sim.env import DrivingEnv, EnvConfig, Overlay
from envs.sim.procedural_env import make_config
from envs.sim.replay import LogData, LogScenario, load_log

__all__ = ["InteractionConfig", "env", "metadata", "parallel_env", "raw_env"]

metadata = {
    "name": "interaction_v0",
    "render_modes": ["rgb_array"],
    "render_fps": 10,
    "is_parallelizable": True,
}


@dataclass(frozen=True)
class InteractionConfig(EnvConfig):
    """Settings of ``interaction_v0``; the fields of :class:`~envs.sim.env.EnvConfig`
    (here ``num_agents=4``, ``max_cycles=150``) and:

    Attributes:
        root: the INTERACTION folder; None reads ``$HPNET_INTERACTION_ROOT``.
        scenario: the recording's location, e.g. ``"DR_USA_Intersection_EP0"``.
        recording: the number of ``vehicle_tracks_NNN.csv``.
        start_frame: ``frame_id`` at which the agents take over; None: a random frame with
            enough eligible vehicles, drawn at each reset.
        background: ``"log"`` (replay) or ``"idm"``.
        min_frames: vehicles logged for fewer frames from the start are not taken over.
    """

    num_agents: int = 4
    max_cycles: int = 150
    root: str | None = None
    scenario: str = "DR_USA_Intersection_EP0"
    recording: int = 0
    start_frame: int | None = None
    background: str = "log"
    min_frames: int = 31


class raw_env(DrivingEnv):
    """The ``interaction_v0`` ParallelEnv.

    Args:
        config: a full :class:`InteractionConfig` (default: its defaults).
        render_mode: None or ``"rgb_array"``.
        overlay: drawing hook ``overlay(axes, env)`` for rendered frames.
        **overrides: fields of the config to change.

    Raises:
        ValueError: no root given and ``$HPNET_INTERACTION_ROOT`` unset, or a bad setting.
        FileNotFoundError: the recording does not exist.
    """

    metadata = metadata

    def __init__(
        self,
        config: InteractionConfig | None = None,
        render_mode: str | None = None,
        overlay: Overlay | None = None,
        **overrides: Any,
    ) -> None:
        cfg = make_config(InteractionConfig, config, overrides)
        root = cfg.root or os.environ.get("HPNET_INTERACTION_ROOT")
        if not root:
            raise ValueError(
                "interaction_v0 needs root=... or $HPNET_INTERACTION_ROOT: an "
                "INTERACTION folder with maps/ and recorded_trackfiles/"
            )
        self.log: LogData = load_log(str(root), cfg.scenario, cfg.recording)
        scenario = LogScenario(
            self.log,
            cfg.num_agents,
            cfg.background,
            cfg.start_frame,
            cfg.min_frames,
            cfg.max_cycles,
            cfg.world,
        )
        super().__init__(scenario, cfg, render_mode, overlay)


def parallel_env(**config: Any) -> raw_env:
    """A new ``interaction_v0`` environment; keywords as for :class:`raw_env`."""
    return raw_env(**config)


env = parallel_env
