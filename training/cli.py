"""The trainers' one command-line mechanism: a frozen settings dataclass turned into options.

Both trainers (``training/joint.py`` with :class:`training.config.TrainConfig`,
``training/marl.py`` with :class:`training.marl_settings.Args`) take every field of their
dataclass two ways, parsed by the field's type annotation (:func:`parse_value`):

- ``--field-name VALUE`` (underscores as dashes), with the field's documentation as its
  ``--help`` text: the entry of the dataclass docstring's ``Attributes:`` section
  (:func:`field_help`; a field without one is a ``TypeError`` when the parser is made);
- ``field_name=VALUE`` overrides (:func:`parse_overrides`), the form ``joint.py`` has always
  taken.

A value that does not parse is an error naming the flag or the override, e.g.
``argument --streaming: expected a boolean (true/false), got 'maybe'``. A ``--flag`` wins over a
``key=value`` of the same field.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import types
import typing
from collections.abc import Callable, Iterable
from typing import Any

import yaml

_ATTRIBUTE = re.compile(r"^(\s*)(\w+):\s*(.*)$")
_ROLE = re.compile(r":\w+:`~?([^`]+)`")


def plain(text: str) -> str:
    """reST markup as plain text for ``--help``: ``:func:`~a.b``` -> ``a.b``, double backquotes
    dropped."""
    return _ROLE.sub(r"\1", text).replace("``", "")


def field_help(cls: type) -> dict[str, str]:
    """Per field of dataclass ``cls``, its entry in the class docstring's ``Attributes:``
    section (Google style: ``name: text``, continuation lines indented further), on one line.

    Raises:
        TypeError: a field without an entry (so no option is left without help).
    """
    lines = (cls.__doc__ or "").splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == "Attributes:")
    except StopIteration:
        start = len(lines)
    entries: dict[str, list[str]] = {}
    indent, current = None, None
    for line in lines[start + 1 :]:
        if not line.strip():
            continue
        match = _ATTRIBUTE.match(line)
        width = len(line) - len(line.lstrip())
        if indent is None and match:
            indent = width
        if indent is not None and width < indent:
            break  # the section ended
        if match and width == indent:
            current = match.group(2)
            entries[current] = [match.group(3)]
        elif current is not None:
            entries[current].append(line.strip())
    names = [f.name for f in dataclasses.fields(cls)]
    missing = [name for name in names if name not in entries]
    if missing:
        raise TypeError(f"{cls.__name__}: no Attributes entry in its docstring for {missing}")
    return {name: " ".join(entries[name]) for name in names}


def flag_of(name: str) -> str:
    """The option of field ``name``: ``max_cycles`` -> ``--max-cycles``."""
    return "--" + name.replace("_", "-")


def optional_inner(annotation: Any) -> tuple[Any, bool]:
    """``X | None`` -> ``(X, True)``; anything else -> ``(annotation, False)``."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return annotation, False


def _parse_yaml_scalar(text: str) -> Any:
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def parse_value(text: str, annotation: Any, *, what: str) -> Any:
    """Parse the command-line text of one value by its field's type annotation.

    ``bool`` accepts true/false/yes/no/1/0/on/off (any case); ``int`` only integers; ``float``
    any number; an optional field also accepts ``none`` / ``null``; ``list`` and ``dict`` fields
    take YAML flow sequences and mappings.

    Raises:
        ValueError: ``what`` (the flag or override), what was expected, and ``text``.
    """
    inner, optional = optional_inner(annotation)
    stripped = text.strip()
    if optional and stripped.lower() in ("none", "null", "~", ""):
        return None
    if inner is bool:
        lowered = stripped.lower()
        if lowered in ("true", "yes", "1", "on"):
            return True
        if lowered in ("false", "no", "0", "off"):
            return False
        raise ValueError(f"{what}: expected a boolean (true/false), got {text!r}")
    if inner is int:
        try:
            return int(stripped)
        except ValueError:
            raise ValueError(f"{what}: expected an integer, got {text!r}") from None
    if inner is float:
        try:
            return float(stripped)
        except ValueError:
            raise ValueError(f"{what}: expected a number, got {text!r}") from None
    if inner is str:
        return text
    if typing.get_origin(inner) is list:
        value = _parse_yaml_scalar(text)
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, list):
            raise ValueError(f"{what}: expected a list such as [a, b], got {text!r}")
        return value
    if typing.get_origin(inner) is dict:
        value = _parse_yaml_scalar(text)
        if not isinstance(value, dict):
            raise ValueError(f"{what}: expected a mapping such as {{a: 1}}, got {text!r}")
        return value
    raise TypeError(f"{what}: no parser for type {annotation}")


def _option_type(annotation: Any) -> Callable[[str], Any]:
    """An argparse ``type=`` for ``annotation``: argparse prefixes its message with the flag."""

    def parse(text: str) -> Any:
        try:
            return parse_value(text, annotation, what="value")
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error).removeprefix("value: ")) from None

    parse.__name__ = getattr(annotation, "__name__", str(annotation))  # argparse's fallback text
    return parse


def add_field_options(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    *,
    defaults: Any | None = None,
) -> None:
    """Add ``--field-name VALUE`` for every field of dataclass ``cls``, help from
    :func:`field_help`, the default shown from ``defaults`` (an instance; ``cls()`` if None).

    Options not given stay out of the parsed namespace (:func:`given_fields` reads them).
    """
    helps = field_help(cls)
    hints = typing.get_type_hints(cls)
    defaults = cls() if defaults is None else defaults
    for f in dataclasses.fields(cls):
        default = getattr(defaults, f.name)
        parser.add_argument(
            flag_of(f.name),
            dest=f.name,
            type=_option_type(hints[f.name]),
            default=argparse.SUPPRESS,
            metavar=_metavar(hints[f.name]),
            help=f"{plain(helps[f.name])} (default: {default!r})".replace("%", "%%"),
        )


def _metavar(annotation: Any) -> str:
    """``BOOL``, ``INT``, ``FLOAT``, ``TEXT``, ``LIST`` or ``MAPPING``, by the field's type."""
    inner, _ = optional_inner(annotation)
    names = {bool: "BOOL", int: "INT", float: "FLOAT", str: "TEXT"}
    if inner in names:
        return names[inner]
    return "LIST" if typing.get_origin(inner) is list else "MAPPING"


def given_fields(namespace: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The fields of ``cls`` whose ``--field-name`` options were given, with their values."""
    return {
        f.name: getattr(namespace, f.name)
        for f in dataclasses.fields(cls)
        if hasattr(namespace, f.name)
    }


def parse_overrides(
    items: Iterable[str], cls: type, *, nested: Iterable[str] = ()
) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """``key=value`` strings as field values of dataclass ``cls``, parsed by the field's type.

    Args:
        items: the strings, in order (a later one of a key wins).
        cls: the dataclass.
        nested: dict fields whose entries may be set one by one as ``field.key=value`` (the
            value parsed as YAML, its check left to the caller).

    Returns:
        ``(values, entries)``: field -> value, and per nested field its ``key -> value`` entries.

    Raises:
        ValueError: an item without ``=``, an unknown key (the message lists the valid ones), or
            a value that does not parse as the field's type.
    """
    hints = typing.get_type_hints(cls)
    nested = tuple(nested)
    values: dict[str, Any] = {}
    entries: dict[str, dict[str, Any]] = {name: {} for name in nested}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"override {item!r}: expected key=value")
        head, dot, tail = key.partition(".")
        if dot and head in nested and tail:
            entries[head][tail] = _parse_yaml_scalar(text)
            continue
        if key not in hints:
            also = "".join(f" (and {name}.<field> for {name} fields)" for name in nested)
            raise ValueError(
                f"override {item!r}: unknown key {key!r}; valid keys are: "
                f"{', '.join(f.name for f in dataclasses.fields(cls))}{also}"
            )
        values[key] = parse_value(text, hints[key], what=f"override {item!r}")
    return values, entries
