"""Readers of task-file values: one line naming the field on anything malformed (:class:`TaskError`)."""

from __future__ import annotations

import math

from ..errors import TaskError


def num(value, fld: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TaskError(fld, f"expected a number, got {value!r}")
    x = float(value)
    if math.isnan(x) and not positive:
        raise TaskError(fld, f"expected a number, got {value!r}")
    if math.isnan(x) or (positive and not x > 0):
        raise TaskError(fld, f"expected a positive number, got {value!r}")
    return x


def flag(value, fld: str) -> bool:
    """``true`` or ``false`` (TOML booleans only, not 0/1)."""
    if not isinstance(value, bool):
        raise TaskError(fld, f"must be true or false, got {value!r}")
    return value


def interval(value, fld: str, allow_scalar: bool = True) -> tuple[float, float]:
    """A number (equality) or ``[lo, hi]`` (``inf``/``-inf`` allowed, TOML spelling ``inf``)."""
    if isinstance(value, list):
        if len(value) != 2:
            raise TaskError(fld, f"expected [lo, hi], got {len(value)} values")
        lo, hi = num(value[0], fld), num(value[1], fld)
        if lo > hi:
            raise TaskError(fld, f"lower bound {lo} is above upper bound {hi}")
        if lo == hi and math.isinf(lo):
            raise TaskError(fld, f"[{lo}, {hi}] admits no value; give a finite bound, e.g. [0.2, inf]")
        return lo, hi
    if not allow_scalar:
        raise TaskError(fld, f"expected [lo, hi], got {value!r}")
    x = num(value, fld)
    if math.isinf(x):
        raise TaskError(fld, "an equality must be finite; use [lo, hi] for a bound")
    return x, x


def table(doc: dict, key: str) -> dict:
    value = doc.get(key, {})
    if not isinstance(value, dict):
        raise TaskError(key, f"must be a table ([{key}]), got {type(value).__name__}")
    return value


def check_keys(table: dict, allowed, prefix: str):
    for k in table:
        if k not in allowed:
            raise TaskError(f"{prefix}.{k}", f"unknown key; allowed: {', '.join(allowed)}")


def bounds(value, fld: str, finite: bool) -> tuple[float, float]:
    """``[lo, hi]`` with ``lo < hi`` (m); ``finite``: no infinite bound."""
    if not isinstance(value, list) or len(value) != 2:
        raise TaskError(fld, f"expected [lo, hi] in m, got {value!r}")
    lo, hi = num(value[0], fld), num(value[1], fld)
    if not lo < hi:
        raise TaskError(fld, f"lower bound {lo} must be below the upper bound {hi}")
    if finite and not (math.isfinite(lo) and math.isfinite(hi)):
        raise TaskError(fld, "a box needs finite bounds")
    return lo, hi
