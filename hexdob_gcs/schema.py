"""TOML → frozen dataclasses, validated, with the key path in every error.

Shared by ``hexdob_gcs`` and ``sitl``. A config class is a frozen dataclass whose fields
may carry ``metadata`` made by :func:`spec`:

>>> from dataclasses import dataclass, field
>>> @dataclass(frozen=True)
... class Motor:
...     tau_s: float = field(default=0.02, metadata=spec(0.0, 1.0, "motor time constant (s)"))

:func:`from_dict` builds it from a mapping, rejecting unknown keys, wrong types and
out-of-range values with a :class:`ConfigError` naming ``path.to.key``, what was found and
what is allowed. Nested dataclass fields are read from TOML tables; ``tuple[float, ...]``
fields from arrays.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range.

    ``key_path`` names the offending key (``controller.dob.q_tau_s``; empty for the file
    itself: missing, unreadable, not TOML); ``source`` the file.
    """

    def __init__(self, key_path: str, message: str, source: str | None = None) -> None:
        self.key_path = key_path
        self.message = message
        self.source = source
        where = f"{source}: " if source else ""
        key = f"{key_path}: " if key_path else ""
        super().__init__(f"{where}{key}{message}")


def spec(
    lo: float | None = None,
    hi: float | None = None,
    doc: str = "",
    *,
    choices: tuple[str, ...] | None = None,
    lo_open: bool = False,
) -> dict[str, Any]:
    """Field metadata: allowed range ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``), choices, doc."""
    return {"lo": lo, "hi": hi, "doc": doc, "choices": choices, "lo_open": lo_open}


def _range_text(meta: Mapping[str, Any]) -> str:
    lo, hi = meta.get("lo"), meta.get("hi")
    left = "(" if meta.get("lo_open") else "["
    return f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"


def _check_number(value: Any, path: str, meta: Mapping[str, Any], want_int: bool) -> float | int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(path, f"expected a number, got {type(value).__name__} {value!r}")
    if want_int and not isinstance(value, int):
        raise ConfigError(path, f"expected an integer, got {value!r}")
    if not math.isfinite(float(value)):
        raise ConfigError(path, f"must be finite, got {value!r}")
    lo, hi = meta.get("lo"), meta.get("hi")
    bad_lo = lo is not None and (value <= lo if meta.get("lo_open") else value < lo)
    bad_hi = hi is not None and value > hi
    if bad_lo or bad_hi:
        doc = meta.get("doc") or ""
        raise ConfigError(
            path, f"{value!r} is out of range; allowed {_range_text(meta)}" + (f" ({doc})" if doc else "")
        )
    return int(value) if want_int else float(value)


def _convert_str(value: Any, path: str, meta: Mapping[str, Any]) -> str:
    if not isinstance(value, str):
        raise ConfigError(path, f"expected a string, got {value!r}")
    choices = meta.get("choices")
    if choices and value not in choices:
        raise ConfigError(path, f"{value!r} is not one of {', '.join(choices)}")
    return value


def _convert_bool(value: Any, path: str, meta: Mapping[str, Any]) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(path, f"expected true or false, got {value!r}")
    return value


_SCALARS: dict[Any, Any] = {
    float: lambda v, path, meta: _check_number(v, path, meta, want_int=False),
    int: lambda v, path, meta: _check_number(v, path, meta, want_int=True),
    bool: _convert_bool,
    str: _convert_str,
}


def _convert_array(value: Any, tp: Any, path: str, meta: Mapping[str, Any]) -> tuple[Any, ...] | list[Any]:
    """A TOML array as ``tuple[X, ...]``, a fixed ``tuple[X, Y]`` or ``list[X]``."""
    args = typing.get_args(tp)
    if not isinstance(value, list | tuple) or (typing.get_origin(tp) is list and not isinstance(value, list)):
        raise ConfigError(path, f"expected an array, got {type(value).__name__}")
    if typing.get_origin(tp) is list:
        return [_convert(v, args[0], f"{path}[{i}]", meta) for i, v in enumerate(value)]
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_convert(v, args[0], f"{path}[{i}]", meta) for i, v in enumerate(value))
    if len(value) != len(args):
        raise ConfigError(path, f"expected an array of {len(args)} values, got {len(value)}")
    return tuple(_convert(v, a, f"{path}[{i}]", meta) for i, (v, a) in enumerate(zip(value, args, strict=True)))


def _convert(value: Any, tp: Any, path: str, meta: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        members = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(value, members[0], path, meta)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, Mapping):
            raise ConfigError(path, f"expected a table, got {type(value).__name__}")
        return from_dict(tp, value, path)
    if tp in _SCALARS:
        return _SCALARS[tp](value, path, meta)
    if origin in (tuple, list):
        return _convert_array(value, tp, path, meta)
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(path, f"expected a table, got {type(value).__name__}")
        return dict(value)
    return value


def from_dict(cls: type[T], data: Mapping[str, Any], path: str = "") -> T:
    """Build the frozen dataclass ``cls`` from ``data``, validating every field.

    Missing keys take the field default; a missing key without default, an unknown key, a
    wrong type or an out-of-range value raises :class:`ConfigError` with the key path.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{path}." if path else ""
    unknown = sorted(set(data) - set(fields))
    if unknown:
        allowed = ", ".join(sorted(fields))
        raise ConfigError(
            f"{prefix}{unknown[0]}", f"unknown key; allowed keys here are: {allowed}"
        )
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key_path = f"{prefix}{name}"
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(key_path, "is required")
            continue
        kwargs[name] = _convert(data[name], hints[name], key_path, f.metadata)
    try:
        obj = cls(**kwargs)
    except ConfigError as exc:
        if path and not exc.key_path.startswith(path):
            raise ConfigError(f"{prefix}{exc.key_path}", exc.message) from None
        raise
    return obj


def load_toml_table(source: str | Path, section: str | None = None, *, what: str = "") -> dict[str, Any]:
    """Read a TOML file (or one top-level table of it) as a plain dict, unvalidated.

    A missing file, invalid TOML, a ``section`` that is not a table, a key outside any
    table or a file with tables but not ``section`` raises :class:`ConfigError` naming the
    file; an empty file gives ``{}``.
    """
    p = Path(source)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError("", f"no such {what or 'file'} {str(p)!r}", str(p)) from None
    except IsADirectoryError:
        raise ConfigError("", f"{str(p)!r} is a directory, not a {what or 'TOML file'}", str(p)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("", f"not valid TOML: {exc}", str(p)) from None
    if section is None:
        return raw
    if section in raw and not isinstance(raw[section], dict):
        raise ConfigError(section, f"expected a table [{section}], got {type(raw[section]).__name__}", str(p))
    stray = sorted(k for k, v in raw.items() if not isinstance(v, dict))
    if stray:
        raise ConfigError(stray[0], f"a key outside any table; this file's settings go under [{section}]", str(p))
    if raw and section not in raw:
        raise ConfigError("", f"no [{section}] table (the file has {', '.join(f'[{k}]' for k in raw)}): "
                          f"is it the right file?", str(p))
    data = raw.get(section, {})
    if not isinstance(data, dict):
        raise ConfigError(section, f"expected a table [{section}], got {type(data).__name__}", str(p))
    return data


def load_toml(cls: type[T], source: str | Path, section: str | None = None) -> T:
    """Read a TOML file into ``cls``; errors name the file and the key path.

    With ``section``, only that top-level table is read (missing table → defaults).
    """
    data = load_toml_table(source, section)
    try:
        return from_dict(cls, data, section or "")
    except ConfigError as exc:
        raise ConfigError(exc.key_path, exc.message, str(Path(source))) from None


def to_dict(obj: Any) -> dict[str, Any]:
    """A plain dict (tuples as lists) of a config dataclass, for JSON output."""
    out = dataclasses.asdict(obj)

    def fix(v: Any) -> Any:
        if isinstance(v, tuple):
            return [fix(x) for x in v]
        if isinstance(v, dict):
            return {k: fix(x) for k, x in v.items()}
        return v

    return {k: fix(v) for k, v in out.items()}
