"""Type tests shared by every parameter check of the project (core, sim, estimators, evaluation)."""

from __future__ import annotations

import numbers

import numpy as np

__all__ = ["is_real", "is_integer"]


def is_real(value: object) -> bool:
    """True for a real number (Python or numpy int/float scalar), False for bool, str, arrays, None, ..."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def is_integer(value: object) -> bool:
    """True for a Python or numpy integer, False for bool and for floats (even integral ones like 30.0)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_)
