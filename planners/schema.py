"""Typed configuration sections read from plain mappings (YAML), with errors a person can act on.

Every section of a protocol is a frozen dataclass whose fields carry their constraints in
``metadata`` (see :func:`option`).  :func:`parse` turns a mapping into that dataclass and
raises :class:`ConfigError` naming the file, the dotted field path and what is allowed —
never a traceback from deep inside the planner.
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

T = TypeVar("T")


#: seeds are 32-bit: what every generator of the stack takes (numpy's legacy RandomState,
#: pybullet, C's unsigned int), and short enough to be part of a file name
MAX_SEED = 2**32 - 1
#: an error message is at most this long (UTF-8 bytes): one line a person reads, whatever the
#: input (a YAML alias bomb's field path, a 4 kB file name, a value pasted in whole)
MAX_MESSAGE_BYTES = 1024


def _clip(text: str, limit: int) -> str:
    data = str(text).encode()
    if len(data) <= limit:
        return str(text)
    return data[:limit - 3].decode(errors="ignore") + "…"


def error_text(source: str, field: str, message: str) -> str:
    """``source: field 'field': message`` in at most MAX_MESSAGE_BYTES: source and field
    at most 256 bytes each, the message what is left."""
    head = f"{_clip(source, 256)}: field '{_clip(field, 256)}': "
    return head + _clip(message, MAX_MESSAGE_BYTES - len(head.encode()))


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range (its text: error_text)."""

    def __init__(self, source: str, field: str, message: str):
        self.source, self.field, self.message = source, field, message
        super().__init__(error_text(source, field, message))


def option(default: Any = dataclasses.MISSING, *, doc: str = "", lo: float | None = None,
           hi: float | None = None, choices: Sequence[Any] | None = None,
           length: int | None = None, default_factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field with its documentation and allowed range (inclusive bounds)."""
    meta = {"doc": doc, "lo": lo, "hi": hi, "choices": tuple(choices) if choices else None,
            "length": length}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _allowed(meta: Mapping[str, Any]) -> str:
    parts = []
    if meta.get("choices"):
        parts.append("one of " + ", ".join(repr(c) for c in meta["choices"]))
    if meta.get("lo") is not None and meta.get("hi") is not None:
        parts.append(f"between {meta['lo']} and {meta['hi']}")
    elif meta.get("lo") is not None:
        parts.append(f"at least {meta['lo']}")
    elif meta.get("hi") is not None:
        parts.append(f"at most {meta['hi']}")
    if meta.get("length") is not None:
        parts.append(f"{meta['length']} values")
    return "; ".join(parts)


def _check_number(x: Any, kind: type, source: str, path: str, meta: Mapping[str, Any]) -> Any:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ConfigError(source, path, f"expected a number, got {x!r}")
    if kind is int:
        if isinstance(x, float) and not x.is_integer():
            raise ConfigError(source, path, f"expected a whole number, got {x!r}")
        x = int(x)
    else:
        x = float(x)
        if not math.isfinite(x):
            raise ConfigError(source, path, f"expected a finite number, got {x!r}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        raise ConfigError(source, path, f"{x!r} is out of range: allowed {_allowed(meta)}")
    return x


def _convert(value: Any, tp: Any, source: str, path: str, meta: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) > 1 and isinstance(value, Sequence) and not isinstance(value, str):
            # e.g. float | tuple[float, ...]: a list takes the list alternative
            inner = [a for a in inner if typing.get_origin(a) in (tuple, list)] or inner
        return _convert(value, inner[0], source, path, meta)
    if dataclasses.is_dataclass(tp):
        return parse(tp, value, source, path)
    if tp is Any:
        return value
    if tp in (float, int):
        return _check_number(value, tp, source, path, meta)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, path, f"expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(source, path, f"expected text, got {value!r}")
        if meta.get("choices") and value not in meta["choices"]:
            raise ConfigError(source, path, f"{value!r} is not allowed: {_allowed(meta)}")
        return value
    if origin in (tuple, list):
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            raise ConfigError(source, path, f"expected a list, got {value!r}")
        n = meta.get("length")
        if n is not None and len(value) != n:
            raise ConfigError(source, path, f"expected {n} values, got {len(value)}")
        item_tp = args[0] if args else Any
        item_meta = {k: meta.get(k) for k in ("lo", "hi", "choices")}
        return tuple(_convert(v, item_tp, source, f"{path}[{i}]", item_meta)
                     for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(source, path, f"expected a mapping, got {value!r}")
        key_tp, val_tp = args if args else (str, Any)
        return {str(k): _convert(v, val_tp, source, f"{path}.{k}", {}) for k, v in value.items()}
    raise TypeError(f"unsupported config type {tp!r} at {path}")  # programming error


def parse(cls: type[T], data: Any, source: str, path: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; unknown or missing fields raise ConfigError."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(source, path or "<top>", f"expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(map(str, data)) - set(fields))
    if unknown:
        where = f"{path}.{unknown[0]}" if path else unknown[0]
        raise ConfigError(source, where, f"unknown field; allowed fields here: {', '.join(fields)}")
    values = {}
    for name, f in fields.items():
        where = f"{path}.{name}" if path else name
        if name in data:
            values[name] = _convert(data[name], hints[name], source, where, f.metadata)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            doc = f.metadata.get("doc", "")
            raise ConfigError(source, where, "missing" + (f" ({doc})" if doc else ""))
    obj = cls(**values)
    check = getattr(obj, "validate", None)
    if check is not None:
        problem = check()
        if problem:
            field, message = problem
            raise ConfigError(source, f"{path}.{field}" if path else field, message)
    return obj


def check_field(cls: type, name: str, value: Any, source: str, path: str) -> Any:
    """``value`` checked against the type and range of field ``name`` of ``cls``, errors naming
    ``source`` and ``path`` (a value from another file that will take that field's place)."""
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    return _convert(value, typing.get_type_hints(cls)[name], source, path, f.metadata)


def to_dict(obj: Any) -> Any:
    """Plain-data form of a config dataclass (tuples become lists), for JSON/YAML output."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj
