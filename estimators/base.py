"""The estimator protocol shared by every estimator: Recording in, Estimate out."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from imujoint import Estimate, Recording
from imujoint.recording import InputError

__all__ = ["Estimator", "check_params_field", "require_orientations"]


@runtime_checkable
class Estimator(Protocol):
    """Anything with ``run(rec) -> Estimate``; online ones also have ``step``."""

    def run(self, rec: Recording) -> Estimate: ...


def require_orientations(rec: Recording, who: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``quat1, quat2, axis1, axis2`` of ``rec`` or an :class:`InputError` naming what is missing."""
    if not isinstance(rec, Recording):
        raise InputError(f"{who}: expected an imujoint.Recording, got {type(rec).__name__}")
    rec.require("quat1", "quat2", "axis1", "axis2", who=who)
    assert rec.quat1 is not None and rec.quat2 is not None and rec.axis1 is not None and rec.axis2 is not None
    return rec.quat1, rec.quat2, rec.axis1, rec.axis2


def check_params_field(name: str, value: float, lo: float, hi: float, lo_open: bool = True) -> None:
    """Raise ``ValueError`` naming the field, the value and the valid range."""
    ok = (lo < value if lo_open else lo <= value) and value <= hi and np.isfinite(value)
    if not ok:
        left = "(" if lo_open else "["
        right = ")" if np.isinf(hi) else "]"
        raise ValueError(f"invalid {name}={value!r} (valid: {left}{lo}, {hi}{right})")
