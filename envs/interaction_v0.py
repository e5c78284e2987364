"""``interaction_v0``: PettingZoo driving on a real INTERACTION map with its logged traffic.

Controlled agents take over logged vehicles at a chosen (or random) start frame; the other
vehicles replay the recording (``background="log"``) or are driven by IDM along their logged
paths from their logged state (``background="idm"``); see :mod:`envs.sim.replay`. Each agent's
route is its own logged path, and reaching its end is the goal. Everything else (actions,
observation layout, rewards, ``infos``, ``current_scene`` / ``agent_track_id`` /
``vehicle_states``) is as in the procedural environments (:mod:`envs.environment`).

Usage::

    from envs import interaction_v0

    env = interaction_v0.parallel_env(root="/path/to/interaction",
                                      scenario="DR_USA_Intersection_EP0", num_agents=4,
                                      background="idm")
    observations, infos = env.reset(seed=0)

``root`` is an INTERACTION folder laid out as the release (``maps/`` and
``recorded_trackfiles/<scenario>/vehicle_tracks_000.csv``); by default
``$HPNET_INTERACTION_ROOT``. Agents' track ids in the Scene are the log's track ids. The
recording is read by :func:`envs.recordings.load_log`; ``env.unwrapped.log`` is it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from envs.environment import DeclaredEnv, aec_constructors, metadata_for
from envs.recordings import load_log
from envs.sim.env import EnvConfig
from envs.sim.replay import LogData, LogScenario

__all__ = ["InteractionConfig", "env", "metadata", "parallel_env", "raw_env"]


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


class parallel_env(DeclaredEnv):
    """The ``interaction_v0`` ParallelEnv. Keywords: ``config=``, ``render_mode``, ``overlay`` and
    config fields, as for :class:`~envs.environment.DeclaredEnv`.

    Raises:
        ValueError: no root given and ``$HPNET_INTERACTION_ROOT`` unset, or a bad setting.
        FileNotFoundError: the recording does not exist.
        InteractionDataError: a bad recording or map.
    """

    metadata = metadata_for("interaction_v0")
    config_class = InteractionConfig
    scenario: LogScenario

    def build_scenario(self, config: InteractionConfig) -> LogScenario:
        """The recording's traffic (``config.root`` or ``$HPNET_INTERACTION_ROOT``)."""
        root = config.root or os.environ.get("HPNET_INTERACTION_ROOT")
        if not root:
            raise ValueError(
                "interaction_v0 needs root=... or $HPNET_INTERACTION_ROOT: an "
                "INTERACTION folder with maps/ and recorded_trackfiles/"
            )
        return LogScenario(
            load_log(str(root), config.scenario, config.recording),
            config.num_agents,
            config.background,
            config.start_frame,
            config.min_frames,
            config.max_cycles,
            config.world,
        )

    @property
    def log(self) -> LogData:
        """The recording the traffic comes from."""
        return self.scenario.log


raw_env, env = aec_constructors(parallel_env)
metadata = parallel_env.metadata
