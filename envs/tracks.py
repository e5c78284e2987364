"""INTERACTION recorded track files (``vehicle_tracks_*.csv``, ``pedestrian_tracks_*.csv``).

A track file has one row per agent and frame. :func:`read_tracks` reads one into a
:class:`TrackTable` of columnar numpy arrays, in the file's row order, after checking every
value: bad input raises :class:`~envs.errors.InteractionDataError` naming the file, the line and
the column, and nothing half-read is returned.

The CSV helpers here (:func:`read_csv_columns`, :class:`CsvColumns`, :func:`build_track_table`)
are shared with :mod:`envs.cases`, whose case files carry the same columns plus ``case_id``.
"""

from __future__ import annotations

import contextlib
import csv
import gc
import itertools
import math
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from envs.angles import wrap_angle
from envs.errors import InteractionDataError
from envs.scene import AgentType

TRACK_COLUMNS = (
    "track_id",
    "frame_id",
    "timestamp_ms",
    "agent_type",
    "x",
    "y",
    "vx",
    "vy",
    "psi_rad",
    "length",
    "width",
)
"""Columns of ``vehicle_tracks_*.csv``, in the files' order."""

PEDESTRIAN_COLUMNS = TRACK_COLUMNS[:8]
"""Columns of ``pedestrian_tracks_*.csv``: no heading and no size."""

SHAPE_COLUMNS = ("psi_rad", "length", "width")
"""The columns pedestrians/bicycles leave out (or empty)."""

AGENT_TYPE_NAMES = {"car": AgentType.CAR, "pedestrian/bicycle": AgentType.PEDESTRIAN_BICYCLE}
"""``agent_type`` strings of the files and their :class:`~envs.scene.AgentType`."""

PEDESTRIAN_SIZE = 1.0
"""Length and width, metres, given to pedestrians/bicycles (the files give none)."""

HEADING_MIN_SPEED = 0.5
"""m/s: below this speed a pedestrian's heading is held (direction of travel is noise)."""

_MAX_EXACT_INT = 2**53

TRACK_ID_DIGITS = 15
"""Most digits of a track id's number (it becomes an int64 in the scene batch)."""

TRACK_ID = re.compile(rf"[Pp]?[0-9]{{1,{TRACK_ID_DIGITS}}}")
"""A valid ``track_id``: an integer, or ``P`` followed by one (pedestrians/bicycles)."""

VALUE_RANGES: dict[str, tuple[float, float]] = {
    "x": (-1e5, 1e5),
    "y": (-1e5, 1e5),
    "vx": (-100.0, 100.0),
    "vy": (-100.0, 100.0),
    "psi_rad": (-4 * math.pi, 4 * math.pi),
    "length": (0.0, 50.0),
    "width": (0.0, 10.0),
    "frame_id": (0, 10**7),
    "timestamp_ms": (0, 10**9),
}
"""The physical range of each numeric track column (inclusive; ``length`` and ``width`` must
also be positive): metres, m/s, radians, frames, ms. A value outside is refused as bad input
(``docs/data.md``). The bounds keep every derived quantity finite in float32 (the model's
dtype): positions within 100 km, speeds within 100 m/s (360 km/h), headings within two turns,
vehicles up to 50 m x 10 m, frame ids up to 10^7 (11.6 days at 10 Hz)."""


def file_heading(angle: np.ndarray) -> np.ndarray:
    """Headings in the files' and the :class:`~envs.scene.Scene`'s range (-pi, pi]: the mirror
    image of :func:`envs.angles.wrap_angle`; values already inside are returned unchanged
    (bit-exact).

    Args:
        angle: ``[...]`` radians.
    Returns:
        ``[...]`` float64 radians in (-pi, pi].
    """
    angle = np.asarray(angle, dtype=np.float64)
    inside = (angle > -math.pi) & (angle <= math.pi)
    return np.where(inside, angle, -wrap_angle(-angle))


@dataclass(frozen=True, eq=False)
class TrackTable:
    """``R`` rows of a track file as columns, in the file's row order.

    Attributes:
        track_id: ``[R]`` str, the ids as written (``"12"``, ``"P4"``).
        frame_id: ``[R]`` int64.
        timestamp_ms: ``[R]`` int64, milliseconds.
        agent_type: ``[R]`` int8, values of :class:`~envs.scene.AgentType`.
        x, y: ``[R]`` float64, metres, map frame.
        vx, vy: ``[R]`` float64, m/s, map frame.
        psi_rad: ``[R]`` float64, heading in (-pi, pi]. Pedestrians/bicycles: the direction of
            travel, held while slower than :data:`HEADING_MIN_SPEED` (before a track's first
            fast frame its first fast heading; 0 for a track that is never that fast).
        length, width: ``[R]`` float64, metres (:data:`PEDESTRIAN_SIZE` for pedestrians).
    """

    track_id: np.ndarray
    frame_id: np.ndarray
    timestamp_ms: np.ndarray
    agent_type: np.ndarray
    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    psi_rad: np.ndarray
    length: np.ndarray
    width: np.ndarray

    def __len__(self) -> int:
        return int(self.frame_id.shape[0])

    def take(self, index: np.ndarray) -> TrackTable:
        """The rows ``index`` (``[S]`` int positions or ``[R]`` bool mask), as a new table."""
        return TrackTable(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def track_ids(self) -> tuple[str, ...]:
        """The distinct track ids, in order of first appearance."""
        _, first = np.unique(self.track_id, return_index=True)
        return tuple(str(t) for t in self.track_id[np.sort(first)])

    @staticmethod
    def concat(tables: Sequence[TrackTable]) -> TrackTable:
        """The rows of ``tables`` one after another (e.g. a recording's vehicles and pedestrians).

        Raises:
            ValueError: if ``tables`` is empty or two tables share a track id.
        """
        if not tables:
            raise ValueError("TrackTable.concat needs at least one table")
        seen: set[str] = set()
        for table in tables:
            ids = set(table.track_ids())
            if ids & seen:
                raise ValueError(
                    f"TrackTable.concat: track ids in two tables: {sorted(ids & seen)}"
                )
            seen |= ids
        return TrackTable(
            **{
                f.name: np.concatenate([getattr(t, f.name) for t in tables])
                for f in fields(TrackTable)
            }
        )


@dataclass(frozen=True, eq=False)
class CsvColumns:
    """The columns of a CSV file, parsed as they were read (in chunks, so big files stay small).

    Text columns (``track_id``, ``agent_type``) are stripped strings; every other column is
    float64, NaN where a column that may be empty is empty. Line numbers for messages are found
    only when an error is raised, by reading the file again.

    Attributes:
        path: the file.
        header: the header's column names.
        text_columns: name -> ``[R]`` str.
        number_columns: name -> ``[R]`` float64.
    """

    path: Path
    header: tuple[str, ...]
    text_columns: dict[str, np.ndarray]
    number_columns: dict[str, np.ndarray]

    def __len__(self) -> int:
        first = next(iter({**self.text_columns, **self.number_columns}.values()))
        return int(first.shape[0])

    def has(self, name: str) -> bool:
        """Whether the file has column ``name`` (and it was asked for)."""
        return name in self.text_columns or name in self.number_columns

    def error(
        self, problem: str, row: int | None = None, field: str | None = None
    ) -> InteractionDataError:
        """An :class:`InteractionDataError` for data row ``row`` (0-based) and column ``field``."""
        return InteractionDataError(self.path, problem, line=self.line(row), field=field)

    def line(self, row: int | None) -> int | None:
        """The 1-based file line of data row ``row`` (0-based; blank lines are not rows)."""
        return None if row is None else _locate(self.path, row)[0]

    def raw(self, row: int, name: str) -> str:
        """The text of column ``name`` on data row ``row`` as the file has it."""
        return _locate(self.path, row)[1][self.header.index(name)].strip()

    def text(self, name: str) -> np.ndarray:
        """``[R]`` str: text column ``name``, non-empty on every row."""
        values = self.text_columns[name]
        empty = np.flatnonzero(values == "")
        if empty.size:
            raise self.error("expected a value, got an empty field", int(empty[0]), name)
        return values

    def floats(
        self, name: str, rows: np.ndarray | None = None, *, finite: bool = True
    ) -> np.ndarray:
        """``[R]`` float64: column ``name``, NaN outside ``rows`` (``[R]`` bool; all when None).

        Raises:
            InteractionDataError: with ``finite``, a NaN, inf or empty value at ``rows``.
        """
        values = self.number_columns[name]
        if rows is not None:
            values = np.where(rows, values, np.nan)
        if finite:
            bad = np.flatnonzero(~np.isfinite(values) & (True if rows is None else rows))
            if bad.size:
                text = self.raw(int(bad[0]), name)
                got = repr(text) if text else "an empty field"
                raise self.error(f"expected a finite number, got {got}", int(bad[0]), name)
        return values

    def ints(self, name: str, *, minimum: int | None = 0) -> np.ndarray:
        """``[R]`` int64: column ``name``; integral values such as ``12`` or ``12.0``, at least
        ``minimum`` (no bound when None), within :data:`VALUE_RANGES` where it names ``name``."""
        values = self.floats(name)
        bad = np.flatnonzero((values != np.round(values)) | (np.abs(values) >= _MAX_EXACT_INT))
        if bad.size:
            text = self.raw(int(bad[0]), name)
            raise self.error(f"expected an integer, got {text!r}", int(bad[0]), name)
        if minimum is not None:
            low = np.flatnonzero(values < minimum)
            if low.size:
                text = self.raw(int(low[0]), name)
                raise self.error(
                    f"expected an integer >= {minimum}, got {text!r}", int(low[0]), name
                )
        self.check_range(name, values)
        return values.astype(np.int64)

    def check_range(self, name: str, values: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Raise if a value of ``values`` (``[R]``, at ``rows`` when given) lies outside the
        physical range :data:`VALUE_RANGES` of column ``name`` (no check for other columns)."""
        if name not in VALUE_RANGES:
            return
        low, high = VALUE_RANGES[name]
        outside = ~((values >= low) & (values <= high))
        if rows is not None:
            outside &= rows
        bad = np.flatnonzero(outside)
        if bad.size:
            text = self.raw(int(bad[0]), name)
            raise self.error(
                f"expected a value in [{low:g}, {high:g}] (the physical range of this column, "
                f"docs/data.md), got {text!r}",
                int(bad[0]),
                name,
            )

    def track_ids(self) -> np.ndarray:
        """``[R]`` str: ``track_id``, each an integer (``12``) or ``P`` and an integer (``P4``,
        pedestrians/bicycles) of at most :data:`TRACK_ID_DIGITS` digits."""
        values = self.text("track_id")
        names, first = np.unique(values, return_index=True)
        bad = [
            i
            for name, i in zip(names.tolist(), first.tolist(), strict=True)
            if not TRACK_ID.fullmatch(name)
        ]
        if bad:
            row = min(bad)
            raise self.error(
                f"expected an integer track id such as 12 (or P4 for a pedestrian/bicycle), "
                f"got {str(values[row])!r}",
                row,
                "track_id",
            )
        return values

    def flags(self, name: str) -> np.ndarray:
        """``[R]`` bool: column ``name`` of 0/1 values (``0``, ``1``, ``0.0``, ``1.0``)."""
        values = self.floats(name)
        bad = np.flatnonzero((values != 0.0) & (values != 1.0))
        if bad.size:
            text = self.raw(int(bad[0]), name)
            raise self.error(f"expected 0 or 1, got {text!r}", int(bad[0]), name)
        return values == 1.0

    def agent_types(self) -> np.ndarray:
        """``[R]`` int8: ``agent_type`` as :class:`~envs.scene.AgentType` values."""
        names, index = np.unique(self.text_columns["agent_type"], return_inverse=True)
        index = index.reshape(-1)
        unknown = np.flatnonzero(~np.isin(names, list(AGENT_TYPE_NAMES))[index])
        if unknown.size:
            expected = " or ".join(repr(k) for k in AGENT_TYPE_NAMES)
            got = names[index[unknown[0]]]
            raise self.error(
                f"expected agent type {expected}, got {got!r}", int(unknown[0]), "agent_type"
            )
        codes = np.array([AGENT_TYPE_NAMES[name] for name in names.tolist()], dtype=np.int8)
        return codes[index]


TEXT_COLUMNS = ("track_id", "agent_type")
"""Columns kept as text; all others are numbers."""

_CHUNK_ROWS = 10_000


def read_csv_columns(
    path: str | Path,
    required: Sequence[str],
    optional: Sequence[str] = (),
    *,
    may_be_empty: Sequence[str] = SHAPE_COLUMNS,
) -> CsvColumns:
    """Read a CSV file's ``required`` and (when present) ``optional`` columns.

    Columns are found by header name; other columns are ignored; blank lines are skipped.
    :data:`TEXT_COLUMNS` stay text, the others are parsed as numbers (an empty field in a
    ``may_be_empty`` column reads as NaN).

    Raises:
        InteractionDataError: unreadable or non-UTF-8 file, no header, a missing required column,
            a repeated header name, a row whose field count differs from the header's, or a value
            that is not a number.
    """
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as file:
            reader = csv.reader(file, strict=True)
            try:
                with _gc_paused():
                    return _parse_csv(path, reader, required, optional, may_be_empty)
            except csv.Error as exc:
                quote = _unbalanced_quote_line(path)
                if quote is not None:
                    problem = 'malformed CSV: a quoted field is not closed (expected a closing ")'
                    raise InteractionDataError(path, problem, line=quote) from None
                line = max(reader.line_num, 1)
                raise InteractionDataError(path, f"malformed CSV ({exc})", line=line) from None
    except OSError as exc:
        raise InteractionDataError(path, f"cannot read the file ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        problem = f"expected UTF-8 text ({exc.reason} at byte {exc.start})"
        raise InteractionDataError(path, problem) from None


@contextlib.contextmanager
def _gc_paused() -> Iterator[None]:
    """Pause the cyclic garbage collector: the parse allocates millions of small lists that
    hold no cycles, and collections triggered by them would double the time."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _is_blank(row: list[str]) -> bool:
    return not row or (len(row) == 1 and not row[0].strip())


def _parse_csv(
    path: Path,
    reader: Iterator[list[str]],
    required: Sequence[str],
    optional: Sequence[str],
    may_be_empty: Sequence[str],
) -> CsvColumns:
    header = next((row for row in reader if not _is_blank(row)), None)
    if header is None:
        raise InteractionDataError(
            path, f"empty file: expected a header {','.join(required)}", line=1
        )
    names = tuple(name.strip() for name in header)
    header_line = _header_line(path)
    for name in names:
        if names.count(name) > 1:
            raise InteractionDataError(path, "column named twice", line=header_line, field=name)
    for name in required:
        if name not in names:
            problem = f"missing column (the header has {','.join(names)})"
            raise InteractionDataError(path, problem, line=header_line, field=name)
    wanted = [name for name in (*required, *optional) if name in names]
    parts: dict[str, list[np.ndarray]] = {name: [] for name in wanted}
    done = 0
    while chunk := list(itertools.islice(reader, _CHUNK_ROWS)):
        lengths = np.fromiter(map(len, chunk), dtype=np.int64, count=len(chunk))
        if np.any(lengths != len(names)):
            chunk = [row for row in chunk if not _is_blank(row)]
            lengths = np.fromiter(map(len, chunk), dtype=np.int64, count=len(chunk))
            wrong = np.flatnonzero(lengths != len(names))
            if wrong.size:
                row = done + int(wrong[0])
                problem = f"expected {len(names)} fields as in the header, got {lengths[wrong[0]]}"
                raise InteractionDataError(path, problem, line=_locate(path, row)[0])
            if not chunk:
                continue
        columns = list(zip(*chunk, strict=True))
        for name in wanted:
            values = columns[names.index(name)]
            if name in TEXT_COLUMNS:
                parts[name].append(np.char.strip(np.array(values, dtype=str)))
            else:
                parts[name].append(_numbers(path, values, name, done, name in may_be_empty))
        done += len(chunk)
    joined = {
        name: np.concatenate(chunks)
        if chunks
        else np.zeros(0, str if name in TEXT_COLUMNS else float)
        for name, chunks in parts.items()
    }
    return CsvColumns(
        path,
        names,
        {name: values for name, values in joined.items() if name in TEXT_COLUMNS},
        {name: values for name, values in joined.items() if name not in TEXT_COLUMNS},
    )


def _numbers(
    path: Path, values: Sequence[str], name: str, offset: int, may_be_empty: bool
) -> np.ndarray:
    """``[n]`` float64 of field texts; rows ``offset..`` of the file for messages."""
    try:
        return np.array(values, dtype=np.float64)
    except ValueError:
        pass
    if may_be_empty:
        try:
            return np.array([value or "nan" for value in values], dtype=np.float64)
        except ValueError:
            pass
    out = np.empty(len(values))
    for i, text in enumerate(values):
        if may_be_empty and not text.strip():
            out[i] = np.nan
            continue
        try:
            out[i] = float(text)
        except ValueError:
            got = repr(text.strip()) if text.strip() else "an empty field"
            line = _locate(path, offset + i)[0]
            raise InteractionDataError(
                path, f"expected a number, got {got}", line=line, field=name
            ) from None
    return out


def _header_line(path: Path) -> int:
    with path.open(newline="", encoding="utf-8-sig") as file:
        reader = csv.reader(file, strict=True)
        for row in reader:
            if not _is_blank(row):
                return reader.line_num
    return 1


def _locate(path: Path, row: int) -> tuple[int, list[str]]:
    """The 1-based line where data row ``row`` (0-based, after the header, blank lines skipped)
    starts, and its fields, found by reading the file again (only done to report an error)."""
    with path.open(newline="", encoding="utf-8-sig") as file:
        reader = csv.reader(file, strict=True)
        seen = -2  # the header is row -1
        while True:
            start = reader.line_num + 1
            values = next(reader, None)
            if values is None:
                break
            if _is_blank(values):
                continue
            seen += 1
            if seen == row:
                return start, values
    raise IndexError(f"{path} has no data row {row}")


def _unbalanced_quote_line(path: Path) -> int | None:
    """The first line of ``path`` that opens a quoted field it does not close, if any."""
    with path.open(newline="", encoding="utf-8-sig") as file:
        for number, line in enumerate(file, start=1):
            if line.count('"') % 2:
                return number
    return None


def build_track_table(
    data: CsvColumns, group: np.ndarray, key_name: str, key_label: Callable[[int], str]
) -> TrackTable:
    """Parse and check the track columns of ``data`` into a :class:`TrackTable`.

    Args:
        data: the file's columns; needs :data:`PEDESTRIAN_COLUMNS`, and :data:`SHAPE_COLUMNS`
            unless every row is a pedestrian/bicycle.
        group: ``[R]`` int64, the track each row belongs to (a track per file, or per case).
        key_name: how error messages name a track, e.g. ``"track_id"`` or ``"(case_id, track_id)"``.
        key_label: row -> the track's name for error messages.

    Raises:
        InteractionDataError: a bad value, a car without heading or size, a (track, frame) given
            twice, frames not increasing within a track, or a track whose type or size changes.
    """
    track_id = data.track_ids()
    frame_id = data.ints("frame_id")
    timestamp = data.ints("timestamp_ms")
    agent_type = data.agent_types()
    x, y, vx, vy = (data.floats(name) for name in ("x", "y", "vx", "vy"))
    for name, values in zip(("x", "y", "vx", "vy"), (x, y, vx, vy), strict=True):
        data.check_range(name, values)
    cars = agent_type == AgentType.CAR
    if cars.any() and not all(data.has(name) for name in SHAPE_COLUMNS):
        missing = next(name for name in SHAPE_COLUMNS if not data.has(name))
        row = int(np.flatnonzero(cars)[0])
        raise data.error(
            "a car row needs psi_rad, length and width, and the file has no such column",
            row,
            missing,
        )
    shape = {}
    for name in SHAPE_COLUMNS:
        shape[name] = data.floats(name, cars) if data.has(name) else np.full(len(data), np.nan)
    for name in ("length", "width"):
        small = np.flatnonzero(cars & (shape[name] <= 0.0))
        if small.size:
            raise data.error(
                f"expected a positive size in metres, got {data.raw(int(small[0]), name)!r}",
                int(small[0]),
                name,
            )
    for name in SHAPE_COLUMNS:
        data.check_range(name, shape[name], cars)
    _check_frames(data, group, frame_id, key_name, key_label)
    check_constant(data, group, agent_type, "agent_type", key_name, key_label)
    for name in ("length", "width"):
        check_constant(data, group, np.where(cars, shape[name], 0.0), name, key_name, key_label)
    heading = np.where(
        cars, file_heading(np.where(cars, shape["psi_rad"], 0.0)), travel_heading(vx, vy, group)
    )
    size = {name: np.where(cars, shape[name], PEDESTRIAN_SIZE) for name in ("length", "width")}
    return TrackTable(
        track_id=track_id,
        frame_id=frame_id,
        timestamp_ms=timestamp,
        agent_type=agent_type,
        x=x,
        y=y,
        vx=vx,
        vy=vy,
        psi_rad=heading,
        length=size["length"],
        width=size["width"],
    )


def _check_frames(
    data: CsvColumns,
    group: np.ndarray,
    frame: np.ndarray,
    key_name: str,
    key_label: Callable[[int], str],
) -> None:
    """Raise on a (track, frame) given twice, then on frames not increasing within a track."""
    if len(data) < 2:
        return
    order = np.lexsort((np.arange(len(data)), frame, group))
    same = (group[order[1:]] == group[order[:-1]]) & (frame[order[1:]] == frame[order[:-1]])
    if same.any():
        dup = order[1:][same]
        row = int(dup.min())
        first = int(order[:-1][same][np.argmin(dup)])
        raise data.error(
            f"duplicated ({key_name}, frame_id) = ({key_label(row)}, {frame[row]}), "
            f"first given on line {data.line(first)}",
            row,
            "frame_id",
        )
    order = np.argsort(group, kind="stable")
    back = (group[order[1:]] == group[order[:-1]]) & (frame[order[1:]] < frame[order[:-1]])
    if back.any():
        row = int(order[1:][back].min())
        raise data.error(
            f"frames out of order within {key_name} {key_label(row)}: expected increasing "
            f"frame_id, got {frame[row]} after a later frame",
            row,
            "frame_id",
        )


def check_constant(
    data: CsvColumns,
    group: np.ndarray,
    values: np.ndarray,
    name: str,
    key_name: str,
    key_label: Callable[[int], str],
) -> None:
    """Raise if ``values`` (``[R]``) changes between rows of one track."""
    order = np.argsort(group, kind="stable")
    changed = (group[order[1:]] == group[order[:-1]]) & (values[order[1:]] != values[order[:-1]])
    if changed.any():
        row = int(order[1:][changed].min())
        raise data.error(
            f"expected the same {name} on every row of {key_name} {key_label(row)}", row, name
        )


def travel_heading(vx: np.ndarray, vy: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Heading from the direction of travel, held while slower than :data:`HEADING_MIN_SPEED`.

    Args:
        vx, vy: ``[R]`` m/s.
        group: ``[R]`` int, the track of each row; within a track rows are in time order.
    Returns:
        ``[R]`` float64 radians in (-pi, pi]: per row the direction of the track's latest
        velocity at or above the threshold; before its first such row the first one's; 0 for a
        track never that fast.
    """
    count = len(group)
    order = np.argsort(group, kind="stable")
    sorted_group = group[order]
    angle = file_heading(np.arctan2(vy[order], vx[order]))
    fast = np.hypot(vx[order], vy[order]) >= HEADING_MIN_SPEED
    position = np.arange(count)
    starts = np.r_[True, sorted_group[1:] != sorted_group[:-1]] if count else np.zeros(0, bool)
    ends = np.r_[sorted_group[1:] != sorted_group[:-1], True] if count else np.zeros(0, bool)
    group_start = np.maximum.accumulate(np.where(starts, position, 0))
    group_end = np.minimum.accumulate(np.where(ends, position, count)[::-1])[::-1]
    last_fast = np.maximum.accumulate(np.where(fast, position, -1))
    next_fast = np.minimum.accumulate(np.where(fast, position, count)[::-1])[::-1]
    source = np.where(
        last_fast >= group_start, last_fast, np.where(next_fast <= group_end, next_fast, -1)
    )
    heading = np.where(source >= 0, angle[np.clip(source, 0, None)], 0.0)
    out = np.empty(count)
    out[order] = heading
    return out


def read_tracks(path: str | Path) -> TrackTable:
    """Read a ``vehicle_tracks_*.csv`` or ``pedestrian_tracks_*.csv`` file.

    Vehicle files have the columns :data:`TRACK_COLUMNS`; pedestrian files
    :data:`PEDESTRIAN_COLUMNS` (ids like ``P4``; no heading or size: see :class:`TrackTable`).
    Columns are found by name.

    Raises:
        InteractionDataError: any bad input (see :func:`read_csv_columns` and
            :func:`build_track_table`); nothing half-read is returned.
    """
    data = read_csv_columns(path, PEDESTRIAN_COLUMNS, SHAPE_COLUMNS)
    track_id = data.text("track_id")
    _, group = np.unique(track_id, return_inverse=True)
    return build_track_table(
        data, group.astype(np.int64), "track_id", lambda row: str(track_id[row])
    )
