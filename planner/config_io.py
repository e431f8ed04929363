"""Config dataclasses <-> plain nested dicts (JSON), and the one parser of their string modes.

A config is a dataclass whose fields are numbers, strings, booleans, None, ``StrEnum`` modes or
other configs. ``config_to_dict`` writes it as nested dicts with the modes as their strings;
``config_from_dict(cls, d)`` builds ``cls`` back, every key optional (missing: the default),
and raises InputError naming the key path (``gate.delta``) of an unknown key or a value of the
wrong type. Each config validates its values in ``__post_init__``; a mode is parsed there with
``parse_mode``, which names the field, the bad value and the choices.
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing

from planner.errors import InputError

__all__ = ["parse_mode", "config_to_dict", "config_from_dict"]

E = typing.TypeVar("E", bound=enum.StrEnum)
C = typing.TypeVar("C")


def parse_mode(kind: type[E], value, field: str) -> E:
    """``value`` (a member or its string) as a member of ``kind``; else InputError naming
    ``field``, the value and the choices."""
    if isinstance(value, kind):
        return value
    try:
        return kind(value)
    except ValueError:
        choices = ", ".join(m.value for m in kind)
        raise InputError(f"{field} = {value!r}: expected one of {choices}") from None


def config_to_dict(config) -> dict:
    """The nested plain dict of a config dataclass (modes as strings, tuples as lists)."""
    out = {}
    for f in dataclasses.fields(config):
        out[f.name] = _plain(getattr(config, f.name))
    return out


def _plain(value):
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return config_to_dict(value)
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def config_from_dict(cls: type[C], data, path: str = "") -> C:
    """``cls`` from a (partial) nested dict; InputError names the key path of an unknown key or a
    wrong type (``path`` prefixes the names, e.g. ``config.closed_loop``)."""
    where = path or cls.__name__
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected a table of {cls.__name__} settings, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        names = ", ".join(_join(path, k) for k in unknown)
        raise InputError(f"{names}: unknown setting of {cls.__name__} (expected {', '.join(fields)})")
    values = {name: _value(hints[name], value, _join(path, name)) for name, value in data.items()}
    return cls(**values)


def _join(path: str, key) -> str:
    return f"{path}.{key}" if path else str(key)


def _value(hint, value, path: str):
    """``value`` checked against the annotation ``hint`` (configs recursed into)."""
    options = (
        typing.get_args(hint)
        if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union
        else (hint,)
    )
    if value is None:
        if type(None) in options:
            return None
        raise InputError(f"{path} = null: expected {_describe(options)}")
    for option in options:
        if option is type(None):
            continue
        if dataclasses.is_dataclass(option):
            if isinstance(value, dict):
                return config_from_dict(option, value, path)
            continue
        if isinstance(option, type) and issubclass(option, enum.Enum):
            if isinstance(value, str):
                return parse_mode(option, value, path)
            continue
        if option is bool:
            if isinstance(value, bool):
                return value
        elif option is int:
            if isinstance(value, int) and not isinstance(value, bool):
                return value
        elif option is float:
            if isinstance(value, int | float) and not isinstance(value, bool):
                return float(value)
        elif option is str:
            if isinstance(value, str):
                return value
        elif isinstance(value, option):
            return value
    raise InputError(f"{path} = {value!r}: expected {_describe(options)}")


def _describe(options) -> str:
    names = []
    for option in options:
        if option is type(None):
            names.append("null")
        elif dataclasses.is_dataclass(option):
            names.append(f"a table of {option.__name__} settings")
        elif isinstance(option, type) and issubclass(option, enum.Enum):
            names.append("one of " + ", ".join(m.value for m in option))
        else:
            names.append({bool: "true/false", int: "an integer", float: "a number", str: "a string"}.get(
                option, getattr(option, "__name__", str(option))))  # fmt: skip
    return " or ".join(names)
