"""Parameter checks shared by every frozen parameter dataclass of the project (core, sim, estimators, evaluation).

One style: each check raises ``ValueError("invalid NAME=VALUE (valid: ...)")`` naming
the field, the value it got and what is valid.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

__all__ = ["is_real", "is_integer", "check_range", "check_choice", "check_type", "check_bool"]


def is_real(value: object) -> bool:
    """True for a real number (Python or numpy int/float scalar), False for bool, str, arrays, None, ..."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def is_integer(value: object) -> bool:
    """True for a Python or numpy integer, False for bool and for floats (even integral ones like 30.0)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_)


def check_range(
    name: str, value: float, lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False,
    hi_open: bool = False, integer: bool = False,
) -> None:
    """Raise ``ValueError`` naming the field, the value and the valid range unless ``lo <= value <= hi``.

    ``value`` must be a real number (not a bool or a numeric string), with ``integer`` an
    integer (not a float). ``lo_open`` / ``hi_open`` make the respective bound exclusive
    (an infinite bound is always exclusive: infinity is never a valid value). NaN is
    always invalid.
    """
    lo_open = lo_open or lo == -math.inf
    hi_open = hi_open or hi == math.inf
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    rng = f"{left}{lo}, {hi}{right}"
    kind = "an integer" if integer else "a real number"
    if not (is_integer(value) if integer else is_real(value)):
        raise ValueError(f"invalid {name}={value!r} (valid: {kind} in {rng}, got {type(value).__name__})")
    v = value if is_integer(value) else float(value)  # ints compare exactly, also beyond float range
    ok = not (isinstance(v, float) and math.isnan(v))
    ok = ok and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        raise ValueError(f"invalid {name}={value!r} (valid: {rng})")


def _same_kind(value: object, option: object) -> bool:
    if option is None:
        return value is None
    if isinstance(option, str):
        return isinstance(value, str)
    if isinstance(option, bool):
        return isinstance(value, bool | np.bool_)
    if isinstance(option, int):
        return is_integer(value)
    return type(value) is type(option)


def _fmt(v: object) -> str:
    return v if isinstance(v, str) else repr(v)


def check_choice(name: str, value: object, valid: tuple[object, ...] | list[object] | dict) -> None:
    """Raise ``ValueError`` naming the field, the value and the valid options unless ``value`` is one of ``valid``.

    The value must be of the options' kind: ``True`` is not ``1``, ``30.0`` is not the trial ``30``.
    A dict's keys are its options.
    """
    valid = tuple(valid)
    if any(_same_kind(value, v) and value == v for v in valid):
        return
    opts = ", ".join(_fmt(v) for v in valid)
    if any(_same_kind(value, v) for v in valid):
        shown = f'"{value}"' if isinstance(value, str) else repr(value)
        raise ValueError(f"invalid {name}={shown} (valid: {opts})")
    kind = "an integer in" if all(is_integer(v) for v in valid) else "one of"
    raise ValueError(f"invalid {name}={value!r} (valid: {kind} {opts}, got {type(value).__name__})")


def check_bool(name: str, value: object) -> None:
    """Raise ``ValueError`` naming the field unless ``value`` is True or False."""
    check_choice(name, value, (True, False))


def check_type(name: str, value: object, cls: type) -> None:
    """Raise ``ValueError`` naming the field unless ``value`` is None or a ``cls``."""
    if value is not None and not isinstance(value, cls):
        raise ValueError(f"invalid {name}={value!r} (valid: {cls.__name__} or None, got {type(value).__name__})")
