"""Parameters: one checked value per name, one place for each default and its range.

Two layers:

- value checks (`integer`, `number`, `flag`, `choice`, `check_unknown`): one message
  style, no silent coercion (500.7 is not an integer, True is not a number);
- `Params`, the base of every stage's parameter dataclass: fields declared with
  `param(default, lo=, hi=, choices=, help=)`, checked on construction, `from_dict`
  refusing unknown names, `to_dict` giving the resolved JSON values that enter a cache
  key. The CLI reads its options' defaults, ranges and help from the same fields
  (docs/architecture.md, "Stages").
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any, Mapping

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.types import json_safe

VERSION = 1


# --------------------------------------------------------------------------- value checks


def check_unknown(method: str, params: Mapping, defaults: Mapping) -> dict:
    """The defaults updated by params; an unknown name is an InvalidInputError listing the valid ones."""
    unknown = set(params) - set(defaults)
    if unknown:
        raise InvalidInputError(
            f"unknown parameter(s) for {method!r}: {', '.join(sorted(unknown))}; "
            f"valid: {', '.join(sorted(defaults))}"
        )
    return {**defaults, **params}


def integer(name: str, value, lo: int | None = 1, hi: int | None = None) -> int:
    """value as an int in [lo, hi]; floats (500.7) and bools are refused, not truncated."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InvalidInputError(f"{name} must be an integer, got {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        span = f"in [{lo}, {hi}]" if lo is not None and hi is not None else (f">= {lo}" if lo is not None else f"<= {hi}")
        raise InvalidInputError(f"{name} must be an integer {span}, got {value}")
    return int(value)


def number(name: str, value, lo: float = 0.0, hi: float = math.inf, *, lo_open: bool = False,
           hi_open: bool = False) -> float:
    """value as a finite float in the interval from lo to hi (ends closed unless *_open)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(value):
        raise InvalidInputError(f"{name} must be a finite number, got {value!r}")
    below = value <= lo if lo_open else value < lo
    above = value >= hi if hi_open else value > hi
    if below or above:
        span = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        raise InvalidInputError(f"{name} must lie in {span}, got {value}")
    return float(value)


def flag(name: str, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise InvalidInputError(f"{name} must be true or false, got {value!r}")
    return bool(value)


def choice(name: str, value, choices) -> str:
    if not isinstance(value, str) or value not in choices:
        raise InvalidInputError(f"{name} must be one of {', '.join(map(str, choices))}, got {value!r}")
    return value


# --------------------------------------------------------------------------- parameter dataclasses


def param(default=dataclasses.MISSING, *, lo=None, hi=None, choices=None, help: str = "", lo_open: bool = False):
    """A parameter field: its default (none = required), range (ints and floats) or choices
    (strings), help text."""
    meta = {"lo": lo, "hi": hi, "choices": None if choices is None else tuple(choices), "help": help,
            "lo_open": lo_open}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (dict, list)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@dataclasses.dataclass(frozen=True)
class Params:
    """Base of a stage's parameters: subclass as a frozen dataclass with `param` fields.

    Construction checks every field against its annotation (int, float, str, bool,
    `X | None`, `int | str`) and its range; `check()` is a hook for checks across fields.
    """

    def __post_init__(self):
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            value = _checked(f.name, getattr(self, f.name), hints[f.name], f.metadata)
            object.__setattr__(self, f.name, value)
        self.check()

    def check(self) -> None:
        """Checks across fields (subclasses override); raise InvalidInputError."""

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None = None):
        """Parameters from plain values (a task's JSON, the CLI's options); unknown names
        and missing required ones refused with a message."""
        values = dict(values or {})
        fields = dataclasses.fields(cls)
        names = [f.name for f in fields]
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise InvalidInputError(f"unknown parameter(s) {', '.join(unknown)}; valid: {', '.join(names)}")
        missing = [f.name for f in fields if f.name not in values
                   and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        if missing:
            raise InvalidInputError(f"missing parameter(s) {', '.join(missing)}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """The resolved values (defaults filled in), JSON-safe: what enters a cache key."""
        return {f.name: json_safe(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    @classmethod
    def field_info(cls, name: str) -> dict[str, Any]:
        """{"default", "lo", "hi", "choices", "help"} of one field (for CLI options)."""
        for f in dataclasses.fields(cls):
            if f.name == name:
                if f.default is not dataclasses.MISSING:
                    default = f.default
                elif f.default_factory is not dataclasses.MISSING:
                    default = f.default_factory()
                else:
                    default = None
                return {"default": default, **f.metadata}
        raise KeyError(name)


def _checked(name: str, value, hint, meta: Mapping):
    options = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union, _UnionType) else (hint,)
    if value is None:
        if type(None) in options:
            return None
        raise InvalidInputError(f"{name} must be given, got None")
    errors = []
    for kind in options:
        if kind is type(None):
            continue
        try:
            return _checked_as(name, value, kind, meta)
        except InvalidInputError as e:
            errors.append(e)
    raise errors[0] if len(errors) == 1 else InvalidInputError(
        f"{name}: {value!r} fits none of its forms ({'; '.join(map(str, errors))})")


def _checked_as(name: str, value, kind, meta: Mapping):
    lo, hi = meta.get("lo"), meta.get("hi")
    if kind is bool:
        return flag(name, value)
    if kind is int:
        return integer(name, value, lo, hi)
    if kind is float:
        return number(name, value, -math.inf if lo is None else lo, math.inf if hi is None else hi,
                      lo_open=bool(meta.get("lo_open")))
    if kind is str:
        if meta.get("choices"):
            return choice(name, value, meta["choices"])
        if not isinstance(value, str):
            raise InvalidInputError(f"{name} must be a string, got {value!r}")
        return value
    origin = typing.get_origin(kind) or kind
    if origin is dict:
        if not isinstance(value, Mapping):
            raise InvalidInputError(f"{name} must be a mapping, got {value!r}")
        return dict(value)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise InvalidInputError(f"{name} must be a list, got {value!r}")
        return tuple(value)
    raise TypeError(f"parameter {name}: unsupported annotation {kind!r}")


_UnionType = type(int | str)


@dataclasses.dataclass(frozen=True)
class NoParams(Params):
    """The parameters of a stage that takes none."""
