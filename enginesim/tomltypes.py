"""One typed coercion of TOML values to dataclass field types, shared by the engine files
(`spec`), the campaign files (`campaign`) and the requirements (`requirements`).

`coerce(value, hint, where)` returns `value` as the type `hint` or raises
ValueError("<where>: <problem>"), the one line the callers prefix with their file and table.
Range, choice and finiteness checks stay with the callers: they differ per field.
"""
from __future__ import annotations

import types
import typing

__all__ = ["coerce", "is_number"]


def is_number(value) -> bool:
    """A TOML integer or float (TOML's booleans are Python ints, and are not numbers here)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def coerce(value, hint, where: str):
    """`value` as `hint`: float (an integer or float, returned as float), int, bool, str,
    `X | None` / `Optional[X]`, `tuple[X, ...]` and `tuple[X, Y, ...]` (from a TOML array),
    or `typing.Any` (unchanged). ValueError naming `where` otherwise."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        errors = []
        for a in (a for a in args if a is not type(None)):
            try:
                return coerce(value, a, where)
            except ValueError as e:
                errors.append(str(e))
        raise ValueError(errors[0])
    if hint is float:
        if not is_number(value):
            raise ValueError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise ValueError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ValueError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if hint is typing.Any:
        return value
    raise TypeError(f"{where}: unsupported field type {hint!r}")  # pragma: no cover - a schema bug
