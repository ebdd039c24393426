"""A scenario file's TOML tables: each checked against its schema (every key known,
every value of its type), and the errors raised while a table is read prefixed
with the file or the key they concern.

Shared by the readers of the files: :mod:`~sparselqg.studies.cases` (scenario
files) and :mod:`~sparselqg.studies.nonlinear` (a nonlinear game's tables).
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Collection, Iterable, Iterator, Mapping
from typing import Literal, TypeAlias

from ..errors import ScenarioError, SparseLQGError

__all__ = ["NUMBER", "Schema", "check_table", "keyed", "prefixed", "type_name"]

#: What a ``[design]`` table's ``solver`` names (``design_estimator(solver=...)``).
Solver: TypeAlias = Literal["native", "clarabel"]
#: What a ``[design]`` table's ``penalty`` names (``design_estimator(penalty=...)``).
Penalty: TypeAlias = Literal["paper", "whitened"]

#: The TOML types of a number (a bool is refused apart, though Python counts it an int).
NUMBER = (int, float)


@contextlib.contextmanager
def prefixed(prefix: str) -> Iterator[None]:
    """Errors raised inside start with ``prefix`` (a file, a key), same class."""
    try:
        yield
    except SparseLQGError as exc:
        if not prefix:
            raise
        raise type(exc)(f"{prefix}{exc}") from None


def _leading_name(message: str) -> str:
    """The array or parameter a message starts with: ``Q`` of ``"Q[1] at t=0 ..."``."""
    match = re.match(r"[A-Za-z_][A-Za-z_0-9]*", message)
    return match.group(0) if match else ""


@contextlib.contextmanager
def keyed(table: str, keys: Collection[str]) -> Iterator[None]:
    """Errors of a constructor fed from ``[table]`` start with the key they concern:
    ``game.Q: Q[1] at t=0 ...`` where the message names one of ``keys``, else
    ``game: ...``."""
    try:
        yield
    except SparseLQGError as exc:
        name = _leading_name(str(exc))
        key = f"{table}.{name}" if name in keys else table
        raise type(exc)(f"{key}: {exc}") from None


def type_name(types: type | tuple[type, ...]) -> str:
    """The TOML type(s) in words, for a message: ``"a number"``, ``"a string or an array"``."""
    names = {int: "an integer", float: "a number", str: "a string", bool: "true or false",
             list: "an array", dict: "a table"}
    types = types if isinstance(types, tuple) else (types,)
    if int in types and float in types:
        types = tuple(t for t in types if t is not int)     # "a number", not "an integer or ..."
    return " or ".join(dict.fromkeys(names.get(t, t.__name__) for t in types))


#: A table's keys and the type (or types; None: any) of each one's value.
Schema = Mapping[str, type | tuple[type, ...] | None]


def check_table(where: str, table: object, schema: Schema,
                required: Iterable[str] = ()) -> None:
    """Every key known, every value of its type (bool is not a number)."""
    if not isinstance(table, dict):
        raise ScenarioError(f"{where} must be a table")
    for key, value in table.items():
        if key not in schema:
            raise ScenarioError(f"unknown key '{where}.{key}' (allowed: {', '.join(schema)})")
        types = schema[key]
        if types is None:
            continue
        types_t = types if isinstance(types, tuple) else (types,)
        if isinstance(value, bool) and bool not in types_t:
            raise ScenarioError(f"'{where}.{key}' must be {type_name(types)}, got {value!r}")
        if not isinstance(value, types_t):
            raise ScenarioError(f"'{where}.{key}' must be {type_name(types)}, got {value!r}")
    for key in required:
        if key not in table:
            raise ScenarioError(f"'{where}' needs the key '{key}'")
