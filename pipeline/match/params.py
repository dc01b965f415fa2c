"""Checks of the methods' numeric parameters: one message style, no silent coercion."""

from __future__ import annotations

import math

import numpy as np

from pipeline.errors import InvalidInputError


def check_unknown(method: str, params: dict, defaults: dict) -> dict:
    """The defaults updated by params; an unknown name is an InvalidInputError listing the valid ones."""
    unknown = set(params) - set(defaults)
    if unknown:
        raise InvalidInputError(
            f"unknown parameter(s) for method {method!r}: {', '.join(sorted(unknown))}; "
            f"valid: {', '.join(sorted(defaults))}"
        )
    return {**defaults, **params}


def integer(name: str, value, lo: int = 1, hi: int | None = None) -> int:
    """value as an int in [lo, hi]; floats (500.7) and bools are refused, not truncated."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InvalidInputError(f"{name} must be an integer, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        span = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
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
