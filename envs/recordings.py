"""A recorded INTERACTION track file and its map, read into the simulator's
:class:`~envs.sim.replay.LogData` (the replayed traffic of ``interaction_v0``).

The recording is checked here, where its file is known, so every error names the file and the
field: vehicles only (``agent_type`` car), integer track ids, at most :data:`MAX_LOG_FRAMES`
frames.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from envs.datasets import find_map
from envs.errors import InteractionDataError
from envs.maps import load_lane_graph
from envs.scene import AgentType
from envs.sim.drivable import DrivableArea
from envs.sim.replay import LogData
from envs.tracks import read_tracks

MAX_LOG_FRAMES = 100_000
"""Longest recording replayed (frames, 2.8 h at 10 Hz; INTERACTION's last about 3000): the log
is held as dense ``[K, F]`` arrays, so a longer span is taken for bad input."""


@functools.lru_cache(maxsize=4)
def load_log(root: str, scenario: str, recording: int = 0) -> LogData:
    """Read ``root/recorded_trackfiles/<scenario>/vehicle_tracks_<recording:03d>.csv`` and the
    scenario's map into a :class:`~envs.sim.replay.LogData` (cached).

    Raises:
        InteractionDataError: a bad track file or map, no map for the scenario, no vehicle,
            or frames spanning more than :data:`MAX_LOG_FRAMES`.
        FileNotFoundError: the track file does not exist.
    """
    path = Path(root) / "recorded_trackfiles" / scenario / f"vehicle_tracks_{recording:03d}.csv"
    if not path.is_file():
        raise FileNotFoundError(f"interaction_v0: no recording {path}")
    graph = load_lane_graph(find_map(Path(root), scenario, path))
    table = read_tracks(path)
    table = table.take(table.agent_type == AgentType.CAR)
    if len(table) == 0:
        raise InteractionDataError(
            path,
            "expected at least one vehicle (agent_type car) to replay, found none",
            field="agent_type",
        )
    digits = np.char.isdigit(table.track_id.astype(str))
    if not digits.all():
        bad = str(table.track_id[~digits][0])
        raise InteractionDataError(
            path, f"expected integer track ids for vehicles, got {bad!r}", field="track_id"
        )
    ids, k = np.unique(table.track_id.astype(np.int64), return_inverse=True)
    f0 = int(table.frame_id.min())
    f = table.frame_id - f0
    if int(f.max()) >= MAX_LOG_FRAMES:
        row = int(np.argmax(f))
        raise InteractionDataError(
            path,
            f"the vehicles' frames span {f0}..{int(table.frame_id[row])}: expected at "
            f"most {MAX_LOG_FRAMES} frames in one recording",
            field="frame_id",
        )
    shape = (len(ids), int(f.max()) + 1)
    position = np.zeros((*shape, 2))
    velocity = np.zeros((*shape, 2))
    heading = np.zeros(shape)
    valid = np.zeros(shape, dtype=bool)
    position[k, f] = np.stack([table.x, table.y], -1)
    velocity[k, f] = np.stack([table.vx, table.vy], -1)
    heading[k, f] = table.psi_rad
    valid[k, f] = True
    length = np.zeros(len(ids))
    width = np.zeros(len(ids))
    length[k], width[k] = table.length, table.width
    last = shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    return LogData(
        scenario,
        graph,
        DrivableArea.from_lane_graph(graph),
        ids,
        f0,
        position,
        heading,
        velocity,
        valid,
        length,
        width,
        last,
    )
