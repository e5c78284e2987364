"""The one error type of the world layer.

Every reader in :mod:`envs` raises :class:`InteractionDataError` for bad input, with a message
that names the file, the line (or OSM element id) and the field, and says what was expected.
Nothing half-read is ever returned.
"""

from __future__ import annotations

from pathlib import Path


class InteractionDataError(ValueError):
    """Bad map, track or case input.

    Args:
        path: the file that was being read.
        problem: what is wrong and what was expected, e.g. ``"expected a float, got 'abc'"``.
        line: 1-based line number in a text file (the header is line 1), when known.
        element: an OSM element reference such as ``"way 1042"``, when known.
        field: the column or attribute name, when known.
    """

    def __init__(
        self,
        path: str | Path,
        problem: str,
        *,
        line: int | None = None,
        element: str | None = None,
        field: str | None = None,
    ) -> None:
        self.path = Path(path)
        self.problem = problem
        self.line = line
        self.element = element
        self.field = field
        where = str(self.path)
        if line is not None:
            where += f", line {line}"
        if element is not None:
            where += f", {element}"
        if field is not None:
            where += f", field '{field}'"
        super().__init__(f"{where}: {problem}")
