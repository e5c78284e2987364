"""The INTERACTION multi-agent challenge submission: a zip of ``<scenario>_sub.csv`` files.

Columns, as the official example (``submission_example/DR_CHN_Merging_ZS0_sub.csv``) has them::

    case_id,track_id,frame_id,timestamp_ms,agent_type,track_to_predict,interesting_agent,
    x1,y1,psi_rad1,...,x6,y6,psi_rad6

One row per (case, agent to predict, future frame); positions in map metres; modes ordered by the
scene-level scores, most likely first; ``psi_rad`` the direction of travel of each mode (the
heading of the step from the previous point, held over steps shorter than
:data:`MIN_HEADING_STEP`). Frame ids continue the case's own last observed frame
(:func:`last_observed_frames`), and ``timestamp_ms = 100 * frame_id`` as in the dataset. Scenario
names become member names only when safe (:data:`SCENARIO_NAME`).
"""

from __future__ import annotations

import csv
import io
import os
import re
import tempfile
import zipfile
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from envs.errors import InteractionDataError
from envs.scene import AgentType, Scene
from envs.tracks import read_csv_columns
from prediction.batch import HISTORY_STEPS

SCENARIO_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
"""A scenario name that may become a zip member ``<scenario>_sub.csv``: letters, digits, ``_``,
``.`` and ``-``, not starting with a dot (so no path, no ``..``, no backslash)."""

MIN_HEADING_STEP = 0.05
"""Metres: a predicted step shorter than this keeps the previous heading."""

AGENT_TYPE_NAMES = {
    int(AgentType.CAR): "car",
    int(AgentType.PEDESTRIAN_BICYCLE): "pedestrian/bicycle",
}


@dataclass(frozen=True, eq=False)
class CasePrediction:
    """The submission rows of one case.

    Attributes:
        scenario: the scenario (map) name; the file is ``<scenario>_sub.csv``.
        case_id: the case's id.
        track_ids: ``N`` track ids as the files write them (``"12"``, ``"P4"``).
        agent_type: ``[N]`` int, :class:`envs.AgentType`.
        interest: ``[N]`` bool, ``interesting_agent``.
        first_frame: frame id of the first predicted frame.
        position: ``[K, N, F, 2]`` float64 map metres, modes most likely first.
        heading: ``[K, N, F]`` float64 radians, direction of travel.
    """

    scenario: str
    case_id: int
    track_ids: tuple[str, ...]
    agent_type: np.ndarray
    interest: np.ndarray
    first_frame: int
    position: np.ndarray
    heading: np.ndarray


def travel_heading(start: np.ndarray, start_heading: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Direction of travel along predicted paths.

    Args:
        start: ``[..., 2]`` last observed positions, metres (broadcast against ``path``).
        start_heading: ``[...]`` last observed headings, radians (used until the path moves).
        path: ``[..., F, 2]`` predicted positions, metres.

    Returns:
        ``[..., F]`` radians: step ``f`` has the heading of ``path[f] - path[f-1]`` (``path[0] -
        start`` for ``f = 0``), or the previous step's heading when that step is shorter than
        :data:`MIN_HEADING_STEP`.
    """
    start = np.broadcast_to(start, (*path.shape[:-2], 2))
    points = np.concatenate([start[..., None, :], path], axis=-2)
    step = np.diff(points, axis=-2)
    angle = np.arctan2(step[..., 1], step[..., 0])
    moving = np.hypot(step[..., 0], step[..., 1]) >= MIN_HEADING_STEP
    heading = np.empty(path.shape[:-1])
    previous = np.broadcast_to(np.asarray(start_heading, dtype=np.float64), path.shape[:-2])
    for f in range(path.shape[-2]):
        previous = np.where(moving[..., f], angle[..., f], previous)
        heading[..., f] = previous
    return heading


def track_id_text(number: int) -> str:
    """A batch track id as the files write it: ``12`` -> ``"12"``, ``-4`` -> ``"P4"``."""
    return f"P{-number}" if number < 0 else str(number)


def cases_from_batch(
    batch: TensorDict,
    trajectory: torch.Tensor,
    logits: torch.Tensor,
    *,
    last_frame: torch.Tensor | None = None,
) -> list[CasePrediction]:
    """Turn a test batch and its forecasts at the last history step into :class:`CasePrediction`s.

    Args:
        batch: the scene batch (:mod:`prediction.batch`), history frames only or more.
        trajectory: ``[B, K, N, F, 2]`` scene-frame forecasts from the last history step.
        logits: ``[B, K]`` scene-level mode scores of those forecasts.
        last_frame: ``[B]`` frame id of each case's last history frame; None means
            :data:`prediction.batch.HISTORY_STEPS` (cases numbered from frame 1, as the
            challenge's are).

    Only the agents with ``predict`` (``track_to_predict``) and ``mask`` are kept.
    """
    steps = min(HISTORY_STEPS, int(batch["agent", "valid"].shape[-1]))
    order = torch.argsort(logits.detach().float(), dim=-1, descending=True)  # [B, K]
    origin = batch["origin"].double()
    cases = []
    for b in range(batch.batch_size[0]):
        keep = (batch["agent", "predict"][b] & batch["agent", "mask"][b]).cpu().numpy()
        if not keep.any():
            continue
        modes = trajectory[b].detach().double().cpu()[order[b].cpu()]  # [K, N, F, 2]
        position = (modes + origin[b].cpu()).numpy()[:, keep]
        start = batch["agent", "position"][b, :, steps - 1].double().cpu() + origin[b].cpu()
        start_heading = batch["agent", "heading"][b, :, steps - 1].double().cpu().numpy()[keep]
        heading = travel_heading(start.numpy()[keep][None], start_heading[None], position)
        frame = HISTORY_STEPS if last_frame is None else int(last_frame[b])
        numbers = batch["agent", "track_id"][b].cpu().numpy()[keep]
        cases.append(
            CasePrediction(
                scenario=str(batch["scenario"][b]),
                case_id=int(batch["case_id"][b]),
                track_ids=tuple(track_id_text(int(x)) for x in numbers),
                agent_type=batch["agent", "type"][b].cpu().numpy()[keep],
                interest=batch["agent", "interest"][b].cpu().numpy()[keep],
                first_frame=frame + 1,
                position=position,
                heading=heading,
            )
        )
    return cases


def last_observed_frames(scenes: Iterable[Scene]) -> dict[tuple[str, int], int]:
    """``(scenario, case_id) -> frame id`` of each case's last observed frame (its last history
    frame, :data:`prediction.batch.HISTORY_STEPS`), from the cases' own frame ids.

    Raises:
        ValueError: a scene without ``case_id``, or a (scenario, case) given twice.
    """
    out: dict[tuple[str, int], int] = {}
    for scene in scenes:
        if scene.case_id is None:
            raise ValueError(f"scene of {scene.scenario!r}: a test case needs a case_id")
        key = (scene.scenario, int(scene.case_id))
        if key in out:
            raise ValueError(f"{scene.scenario} case {scene.case_id}: given twice")
        out[key] = int(scene.frame_ids[min(HISTORY_STEPS, len(scene.frame_ids)) - 1])
    return out


def check_scenario_name(name: str) -> str:
    """``name`` when it matches :data:`SCENARIO_NAME`; otherwise a ``ValueError``."""
    if not SCENARIO_NAME.fullmatch(name) or ".." in name:
        raise ValueError(
            f"scenario {name!r}: expected a name of letters, digits, '_', '.' and "
            "'-' (it becomes the zip member <scenario>_sub.csv)"
        )
    return name


def submission_header(num_modes: int) -> list[str]:
    """The CSV header for ``num_modes`` modes."""
    head = [
        "case_id",
        "track_id",
        "frame_id",
        "timestamp_ms",
        "agent_type",
        "track_to_predict",
        "interesting_agent",
    ]
    for k in range(1, num_modes + 1):
        head += [f"x{k}", f"y{k}", f"psi_rad{k}"]
    return head


def _scenario_csv(cases: list[CasePrediction]) -> str:
    num_modes = cases[0].position.shape[0]
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(submission_header(num_modes))
    for case in sorted(cases, key=lambda c: c.case_id):
        if case.position.shape[0] != num_modes:
            raise ValueError(
                f"{case.scenario} case {case.case_id}: {case.position.shape[0]} modes, "
                f"other cases have {num_modes}"
            )
        for n, track_id in enumerate(case.track_ids):
            for f in range(case.position.shape[2]):
                frame = case.first_frame + f
                row: list[object] = [
                    case.case_id,
                    track_id,
                    frame,
                    100 * frame,
                    AGENT_TYPE_NAMES.get(int(case.agent_type[n]), "car"),
                    1,
                    int(bool(case.interest[n])),
                ]
                for k in range(num_modes):
                    x, y = case.position[k, n, f]
                    row += [repr(float(x)), repr(float(y)), repr(float(case.heading[k, n, f]))]
                writer.writerow(row)
    return text.getvalue()


def write_submission(path: str | Path, cases: list[CasePrediction]) -> list[str]:
    """Write the zip of one ``<scenario>_sub.csv`` per scenario atomically; return the names.

    The zip is built in a temporary file beside ``path`` and replaces it only when complete.

    Raises:
        ValueError: no cases, a scenario name that is not a safe member name
            (:func:`check_scenario_name`), or cases with different mode counts within a scenario.
    """
    if not cases:
        raise ValueError("write_submission: no cases with agents to predict")
    by_scenario: dict[str, list[CasePrediction]] = defaultdict(list)
    for case in cases:
        by_scenario[check_scenario_name(case.scenario)].append(case)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    names = [f"{scenario}_sub.csv" for scenario in sorted(by_scenario)]
    try:
        with os.fdopen(handle, "wb") as file, zipfile.ZipFile(file, "w", zipfile.ZIP_DEFLATED) as z:
            for scenario, name in zip(sorted(by_scenario), names, strict=True):
                z.writestr(name, _scenario_csv(by_scenario[scenario]))
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return names


def read_submission(path: str | Path) -> dict[str, dict[int, dict[str, np.ndarray]]]:
    """Read a submission zip back with the project's checked CSV reader
    (:func:`envs.tracks.read_csv_columns`): scenario -> case id -> arrays.

    Each case gives ``track_ids`` (``[N]`` str, in file order), ``frame_id`` (``[F]`` int64),
    ``position`` (``[K, N, F, 2]`` float64) and ``heading`` (``[K, N, F]`` float64).

    Raises:
        InteractionDataError: a file that is not a readable zip, a member that is not
            ``<scenario>_sub.csv`` (or whose scenario name is not safe), a member given twice, a
            missing column, a value that is not a number, or a case whose agents do not share
            the same frames; member errors name ``<zip>: member <name>``.
    """
    path = Path(path)
    out: dict[str, dict[int, dict[str, np.ndarray]]] = {}
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError, NotImplementedError) as error:
        raise InteractionDataError(
            path, f"expected a zip archive of <scenario>_sub.csv files ({error})"
        ) from None
    with archive, tempfile.TemporaryDirectory() as folder:
        seen: set[str] = set()
        for info in archive.infolist():
            name = info.filename
            scenario = name[: -len("_sub.csv")]
            if (
                not name.endswith("_sub.csv")
                or "/" in name
                or not SCENARIO_NAME.fullmatch(scenario)
                or ".." in scenario
            ):
                raise InteractionDataError(
                    path,
                    f"member {name!r} is not a <scenario>_sub.csv "
                    "(scenario of letters, digits, '_', '.', '-')",
                )
            if name in seen:
                raise InteractionDataError(
                    path, f"member {name!r} appears twice; expected one file per scenario"
                )
            seen.add(name)
            member = Path(folder) / name
            try:
                member.write_bytes(archive.read(info))
            except Exception as error:  # zipfile raises many types for damaged members
                raise InteractionDataError(
                    path, f"member {name!r} cannot be read ({error})"
                ) from None
            try:
                out[scenario] = _read_scenario(member)
            except InteractionDataError as error:
                raise InteractionDataError(
                    f"{path}: member {name}", error.problem, line=error.line, field=error.field
                ) from None
    return out


def _read_scenario(path: Path) -> dict[int, dict[str, np.ndarray]]:
    with path.open(encoding="utf-8", errors="replace") as file:
        header = file.readline().strip().split(",")
    num_modes = sum(1 for name in header if name.startswith("psi_rad"))
    if num_modes == 0:
        raise InteractionDataError(
            path, "expected the columns x1, y1, psi_rad1, ... of at least one mode", line=1
        )
    columns = submission_header(num_modes)
    data = read_csv_columns(path, columns)
    case_id = data.ints("case_id")
    track_id = data.text("track_id")
    frame_id = data.ints("frame_id")
    values = np.stack([data.floats(name) for name in columns[7:]], axis=-1)  # [R, 3K]
    values = values.reshape(len(data), num_modes, 3)
    cases = {}
    for case in dict.fromkeys(case_id.tolist()):
        rows = np.flatnonzero(case_id == case)
        tracks = list(dict.fromkeys(track_id[rows].tolist()))
        frames = [frame_id[rows][track_id[rows] == t] for t in tracks]
        if any(len(f) != len(frames[0]) or (f != frames[0]).any() for f in frames):
            raise data.error(
                f"case {case}: its agents do not share the same frames", int(rows[0]), "frame_id"
            )
        block = np.stack([values[rows][track_id[rows] == t] for t in tracks])  # [N, F, K, 3]
        block = block.transpose(2, 0, 1, 3)
        cases[int(case)] = {
            "track_ids": np.array(tracks),
            "frame_id": frames[0],
            "position": block[..., :2],
            "heading": block[..., 2],
        }
    return cases
