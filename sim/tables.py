"""Typed reading of TOML tables into frozen dataclasses, for scenario files.

A :class:`Table` remembers which keys were read, so unknown keys are refused by name; each value
is checked strictly by its field's type (a bool is not a number, a string is not a vector).
:func:`read_table` fills a dataclass from a table, taking its defaults from the dataclass; range
checks are declared in field metadata (:data:`POSITIVE`, :data:`NON_NEGATIVE`) and run by
:func:`validate` in ``__post_init__``, so they hold for dataclasses built in code too.
"""

from __future__ import annotations

import types
import typing
from dataclasses import MISSING, fields
from pathlib import Path
from typing import Any

from hfnav.planner.files import is_finite_number

__all__ = ["NON_NEGATIVE", "POSITIVE", "FieldError", "Table", "TableError", "one_of", "read_table", "validate"]


class TableError(ValueError):
    """A table of a file is invalid. The message names the file, the key and the problem."""


class FieldError(ValueError):
    """A field of a dataclass is out of range."""

    def __init__(self, name: str, problem: str):
        super().__init__(f"{name} {problem}")
        self.name, self.problem = name, problem


POSITIVE = {"check": (lambda v: v > 0, "must be > 0")}
NON_NEGATIVE = {"check": (lambda v: v >= 0, "must be >= 0")}


def one_of(*choices: str) -> dict:
    """Field metadata: the value must be one of ``choices``."""
    return {"check": (lambda v: v in choices, f"must be one of {', '.join(choices)}")}


def validate(obj) -> None:
    """Range checks declared in field metadata, for the scenario's own dataclasses."""
    for f in fields(obj):
        check = f.metadata.get("check")
        value = getattr(obj, f.name)
        if check is None or value is None:
            continue
        ok, problem = check
        for v in value if isinstance(value, tuple) else (value,):
            if not ok(v):
                raise FieldError(f.name, f"{problem}, got {value!r}")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class Table:
    """Typed access to one TOML table that remembers which keys were read."""

    def __init__(self, data: Any, where: str, path: Path, error: type[TableError] = TableError):
        if not isinstance(data, dict):
            raise error(f"{path}: [{where}] must be a table")
        self.data, self.where, self.path, self.used, self.error = data, where, path, set(), error

    def fail(self, key: str, problem: str) -> TableError:
        name = f"{self.where}.{key}" if self.where else key
        return self.error(f"{self.path}: '{name}' {problem}")

    def get(self, key: str, default: Any = None) -> Any:
        self.used.add(key)
        return self.data.get(key, default)

    def number(self, key: str, *, integer: bool = False) -> float | int | None:
        value = self.get(key)
        if value is None:
            return None
        if not _is_number(value):
            raise self.fail(key, f"must be a number, got {type(value).__name__}")
        if not is_finite_number(value):
            raise self.fail(key, "must be finite")
        if integer:
            if not float(value).is_integer():
                raise self.fail(key, f"must be a whole number, got {value}")
            return int(value)
        return float(value)

    def vector(self, key: str, n: int, value: Any = MISSING) -> tuple[float, ...] | None:
        value = self.get(key) if value is MISSING else value
        if value is None:
            return None
        if not isinstance(value, list) or len(value) != n:
            raise self.fail(key, f"must be a list of {n} numbers, got {value!r}")
        if not all(is_finite_number(v) for v in value):
            raise self.fail(key, f"must hold {n} finite numbers, got {value!r}")
        return tuple(float(v) for v in value)

    def vectors(self, key: str, n: int, *, min_count: int = 1) -> tuple[tuple[float, ...], ...] | None:
        value = self.get(key)
        if value is None:
            return None
        if not isinstance(value, list) or len(value) < min_count:
            raise self.fail(key, f"must be a list of at least {min_count} [{', '.join('x' * n)}] lists")
        return tuple(self.vector(key, n, v) for v in value)

    def string(self, key: str, *, choices=None) -> str | None:
        value = self.get(key)
        if value is None:
            return None
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {type(value).__name__}")
        if "\x00" in value:
            raise self.fail(key, "must not contain a NUL character")
        if choices is not None and value not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def boolean(self, key: str) -> bool | None:
        value = self.get(key)
        if value is not None and not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {value!r}")
        return value

    def table(self, key: str) -> Table:
        return Table(self.get(key, {}), f"{self.where}.{key}" if self.where else key, self.path, self.error)

    def tables(self, key: str) -> list[Table]:
        value = self.get(key, [])
        if not isinstance(value, list):
            raise self.fail(key, "must be an array of tables ([[...]])")
        name = f"{self.where}.{key}" if self.where else key
        return [Table(v, f"{name}[{i}]", self.path, self.error) for i, v in enumerate(value)]

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            prefix = f"{self.where}." if self.where else ""
            raise self.error(f"{self.path}: unknown key '{prefix}{unknown[0]}'")


def _value(table: Table, name: str, kind) -> Any:
    """Read one key by the field's type; ``MISSING`` for types the caller handles itself."""
    args = [a for a in typing.get_args(kind) if a is not type(None)]
    if typing.get_origin(kind) in (typing.Union, types.UnionType) and len(args) == 1:
        kind = args[0]  # an optional value: X | None
    if kind is bool:
        return table.boolean(name)
    if kind is int:
        return table.number(name, integer=True)
    if kind is float:
        return table.number(name)
    if kind is str:
        return table.string(name)
    if typing.get_origin(kind) is tuple and all(a is float for a in typing.get_args(kind)):
        return table.vector(name, len(typing.get_args(kind)))
    return MISSING


def read_table(cls, table: Table, *, given: dict | None = None):
    """Fill the frozen dataclass ``cls`` from ``table``: each field read by its type, its default
    (from the dataclass) where the key is absent, ``given`` for fields read by the caller."""
    kwargs = dict(given or {})
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        if f.name in kwargs:
            continue
        value = _value(table, f.name, hints[f.name])
        if value is MISSING:
            continue
        if value is None:
            if f.default is MISSING and f.default_factory is MISSING:
                raise table.error(f"{table.path}: '{table.where}' needs {f.name}")
            continue
        kwargs[f.name] = value
    table.done()
    try:
        return cls(**kwargs)
    except FieldError as exc:
        raise table.fail(exc.name, exc.problem) from None
    except (TypeError, ValueError) as exc:
        raise table.error(f"{table.path}: [{table.where}] {exc}") from None
