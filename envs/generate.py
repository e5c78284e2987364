"""Record simulated traffic into INTERACTION case files: the quickstart's training data.

::

    python -m envs.generate --scenario intersection --episodes 20 --out data/sim --seed 0

writes a root laid out as the official release, readable by
``envs.datasets.InteractionDataset(DIR, "train")`` (and ``"val"``)::

    DIR/maps/<scenario>.osm                 the procedural map (lanelet2, lat/lon)
    DIR/train/<scenario>_train.csv          40-frame cases of the training episodes
    DIR/val/<scenario>_val.csv              40-frame cases of the validation episodes

Each episode is an independent run of background traffic only (IDM vehicles on random routes
with per-vehicle desired speeds, headways and sizes: they turn, follow and give way at conflict
points), recorded at 10 Hz after a warm-up and cut into cases of 10 observed + 30 future frames
every ``stride`` frames by :func:`envs.segment.segment_recording`. The last ``val_fraction`` of
the episodes go to val, so val shares no vehicle with train.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
from tqdm import tqdm

from envs.angles import wrap_angle
from envs.builders import procedural_map_data
from envs.cases import write_cases
from envs.procedural import BUILDERS, write_osm
from envs.registry import PROCEDURAL
from envs.scene import AgentType, Scene
from envs.segment import segment_recording
from envs.sim.traffic import RouteTraffic, TrafficConfig
from envs.sim.world import WorldConfig
from envs.tracks import TrackTable

TRAFFIC: dict[str, TrafficConfig] = {
    entry.short_name: entry.default_config().traffic for entry in PROCEDURAL
}
"""Default traffic of each procedural scenario (by short name, :mod:`envs.registry`): that of
its environment."""


def record_episode(
    scenario: str,
    seed: int,
    frames: int = 300,
    warmup: int = 100,
    traffic: TrafficConfig | None = None,
) -> TrackTable:
    """Simulate background traffic on a procedural map and record every vehicle.

    Args:
        scenario: ``"intersection"``, ``"roundabout"`` or ``"merge"``.
        seed: seeds the placement, routes and vehicle parameters.
        frames: frames recorded (10 per second), ``frame_id`` 1 .. ``frames``.
        warmup: frames simulated before recording starts.
        traffic: the traffic settings (default: :data:`TRAFFIC` of the scenario).

    Returns:
        The recording as a track table (cars only, rows by frame then slot; ``track_id`` unique
        within the episode).
    """
    if scenario not in TRAFFIC:
        raise ValueError(f"unknown scenario {scenario!r}; expected one of {sorted(TRAFFIC)}")
    traffic = traffic or TRAFFIC[scenario]
    sim = RouteTraffic(procedural_map_data(scenario), 0, traffic, WorldConfig())
    rng = np.random.default_rng(seed)
    world, _ = sim.reset(rng)
    none, no_actions = np.zeros(0, dtype=np.int64), np.zeros((0, 2))
    cols: dict[str, list[np.ndarray]] = {
        k: [] for k in ("track_id", "frame_id", "x", "y", "vx", "vy", "psi", "length", "width")
    }
    for t in range(warmup + frames):
        world.step(none, no_actions)
        sim.maintain(world, rng)
        if t < warmup:
            continue
        idx = np.flatnonzero(world.active)
        cols["track_id"].append(world.track_id[idx])
        cols["frame_id"].append(np.full(len(idx), t - warmup + 1))
        cols["x"].append(world.position[idx, 0])
        cols["y"].append(world.position[idx, 1])
        cols["vx"].append(world.velocity[idx, 0])
        cols["vy"].append(world.velocity[idx, 1])
        cols["psi"].append(world.heading[idx])
        cols["length"].append(world.length[idx])
        cols["width"].append(world.width[idx])
    c = {k: np.concatenate(v) for k, v in cols.items()}
    frame = c["frame_id"].astype(np.int64)
    psi = wrap_angle(c["psi"])
    psi = np.where(psi == -np.pi, np.pi, psi)  # (-pi, pi] as the files have it
    return TrackTable(
        track_id=c["track_id"].astype(str),
        frame_id=frame,
        timestamp_ms=frame * 100,
        agent_type=np.full(len(frame), AgentType.CAR, dtype=np.int8),
        x=c["x"],
        y=c["y"],
        vx=c["vx"],
        vy=c["vy"],
        psi_rad=psi,
        length=c["length"],
        width=c["width"],
    )


def generate(
    scenario: str,
    episodes: int,
    out: str | Path,
    seed: int = 0,
    frames: int = 300,
    warmup: int = 100,
    stride: int = 10,
    val_fraction: float = 0.2,
    progress: bool = True,
) -> dict[str, int]:
    """Write ``episodes`` recorded episodes as an INTERACTION-style root at ``out``.

    Args:
        scenario: procedural map kind.
        episodes: number of episodes (at least 2: one goes to val).
        out: the root folder (created).
        seed: episode ``i`` uses seed ``seed * 100_003 + i``.
        frames, warmup: per episode, see :func:`record_episode`.
        stride: frames between the starts of two cases.
        val_fraction: share of the episodes given to val (at least one).
        progress: show a tqdm bar.

    Returns:
        ``{"train": cases, "val": cases}``.
    """
    if episodes < 2:
        raise ValueError(f"generate needs at least 2 episodes (train and val), got {episodes}")
    out = Path(out)
    n_val = max(1, round(episodes * val_fraction))
    graph = procedural_map_data(scenario).lane_graph
    (out / "maps").mkdir(parents=True, exist_ok=True)
    write_osm(BUILDERS[scenario](), out / "maps" / f"{scenario}.osm")
    scenes: dict[str, list[Scene]] = {"train": [], "val": []}
    for i in tqdm(
        range(episodes), desc=f"generate {scenario}", unit="episode", disable=not progress
    ):
        table = record_episode(scenario, seed * 100_003 + i, frames, warmup)
        split = "train" if i < episodes - n_val else "val"
        for case in segment_recording(table, graph, scenario, stride=stride):
            scenes[split].append(dataclasses.replace(case, case_id=len(scenes[split]) + 1))
    for split, cases in scenes.items():
        write_cases(out / split / f"{scenario}_{split}.csv", cases, with_flags=False)
    return {split: len(cases) for split, cases in scenes.items()}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="intersection", choices=sorted(TRAFFIC))
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--out", required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=300, help="recorded frames per episode")
    parser.add_argument("--stride", type=int, default=10, help="frames between case starts")
    parser.add_argument("--val-fraction", type=float, default=0.2)
    args = parser.parse_args(argv)
    counts = generate(
        args.scenario,
        args.episodes,
        args.out,
        args.seed,
        args.frames,
        stride=args.stride,
        val_fraction=args.val_fraction,
    )
    print(
        f"wrote {counts['train']} train and {counts['val']} val cases of {args.scenario} "
        f"to {args.out}"
    )


if __name__ == "__main__":
    main()
