"""Validation helpers for the frozen parameter dataclasses of :mod:`sim`."""

from __future__ import annotations

import math

__all__ = ["check_range", "check_choice"]


def check_range(
    name: str, value: float, lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False,
    hi_open: bool = False,
) -> None:
    """Raise ``ValueError`` naming the field, the value and the valid range unless ``lo <= value <= hi``.

    ``lo_open`` / ``hi_open`` make the respective bound exclusive. NaN is always invalid.
    """
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"invalid {name}={value!r} (expected a number)") from None
    ok = not math.isnan(v)
    ok = ok and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        raise ValueError(f"invalid {name}={value!r} (valid: {left}{lo}, {hi}{right})")


def check_choice(name: str, value: object, valid: tuple[object, ...]) -> None:
    """Raise ``ValueError`` naming the field, the value and the valid options unless ``value in valid``."""
    if value not in valid:
        opts = ", ".join(repr(v) if not isinstance(v, str) else v for v in valid)
        raise ValueError(f'invalid {name}="{value}" (valid: {opts})')
