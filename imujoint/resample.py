"""Resampling of a Recording onto a uniform time grid, only when asked and by a named method.

Irregular sampling is reported by :func:`imujoint.plausibility.time_findings`
and never corrected silently; :func:`resample` is the explicit step a user takes
(``imujoint estimate --resample linear``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import quat as Q
from .checks import is_real
from .recording import SIGNAL_FIELDS, InputError, Recording, Truth

__all__ = ["resample", "METHODS"]

Array = NDArray[np.float64]

#: name -> what it does to vectors / quaternions / angles.
METHODS = {
    "linear": "vectors linear, quaternions slerp, angles along the shorter arc",
    "nearest": "every field from the nearest original sample",
}


def _grid(t: Array, rate: float) -> Array:
    n = int(math.floor((t[-1] - t[0]) * rate * (1 + 1e-12))) + 1
    return t[0] + np.arange(n) / rate


def _bracket(t: Array, tn: Array) -> tuple[NDArray[np.intp], Array]:
    """Left neighbour ``i`` (tn in [t_i, t_i+1]) and fraction ``s`` in [0, 1] of every new time."""
    i = np.clip(np.searchsorted(t, tn, side="right") - 1, 0, t.size - 2)
    s = np.clip((tn - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
    return i, s


def _linear(a: Array, i: NDArray[np.intp], s: Array, kind: str) -> Array:
    """Rows of ``a`` at the fractions ``s`` between rows ``i`` and ``i + 1``; NaN if either neighbour is NaN."""
    a0, a1 = a[i], a[i + 1]
    if kind == "quat":
        one = np.array([1.0, 0.0, 0.0, 0.0])  # stand-in for dropout rows, which become NaN below
        out = Q.slerp(np.where(np.isfinite(a0), a0, one), np.where(np.isfinite(a1), a1, one), s)
    elif kind == "angle":
        out = Q.wrap_to_pi(a0 + s.reshape(s.shape + (1,) * (a.ndim - 1)) * Q.wrap_to_pi(a1 - a0))
    else:
        out = a0 + s.reshape(s.shape + (1,) * (a.ndim - 1)) * (a1 - a0)
    bad = ~(np.isfinite(a0) & np.isfinite(a1))
    if a.ndim > 1:
        bad = bad.any(axis=tuple(range(1, a.ndim)))
    out = np.array(out, dtype=float)
    out[bad] = np.nan
    return out


def resample(rec: Recording, *, method: str = "linear", rate: float | None = None) -> Recording:
    """``rec`` on the uniform grid ``t0 + k / rate`` (k = 0, 1, ... up to the last sample).

    Parameters
    ----------
    rec : Recording
        At least 2 samples.
    method : {"linear", "nearest"}
        ``"linear"``: vectors interpolated linearly, quaternions by slerp, angles
        (truth) along the shorter arc; a new sample between a dropout and anything is a
        dropout (NaN). ``"nearest"``: every field from the nearest original sample.
    rate : float, Hz, optional
        Rate of the grid. Default: the recording's median rate (:attr:`Recording.rate`).

    Returns
    -------
    Recording
        With ``meta["resampled"] = {"method", "rate", "from_samples"}``.
    """
    if not isinstance(rec, Recording):
        raise InputError(f"resample: expected an imujoint.Recording, got {type(rec).__name__}")
    if method not in METHODS:
        raise ValueError(f'invalid resample method "{method}" (valid: {", ".join(METHODS)})')
    if rec.n < 2:
        raise InputError(f"resample: expected at least 2 samples, got {rec.n}")
    r = rec.rate if rate is None else rate
    if not is_real(r) or not (0 < r < math.inf):
        raise ValueError(f"invalid rate={rate!r} (valid: (0, inf) Hz)")
    tn = _grid(rec.t, float(r))
    if method == "nearest":
        j = np.clip(np.searchsorted(rec.t, tn), 1, rec.n - 1)
        j = np.where(np.abs(rec.t[j - 1] - tn) <= np.abs(rec.t[j] - tn), j - 1, j)

        def take(a: Array, kind: str) -> Array:
            return np.array(a[j])
    else:
        i, s = _bracket(rec.t, tn)

        def take(a: Array, kind: str) -> Array:
            return _linear(a, i, s, kind)

    kw: dict[str, Any] = {}
    for name, width in SIGNAL_FIELDS.items():
        v = getattr(rec, name)
        kw[name] = None if v is None else take(v, "quat" if width == 4 else "vector")
    truth = None
    if rec.truth is not None:
        kinds = {"angle": "angle", "delta": "angle", "quat1": "quat", "quat2": "quat", "axis_inclination": "vector"}
        truth = Truth(**{f.name: (None if getattr(rec.truth, f.name) is None else
                                  take(getattr(rec.truth, f.name), kinds[f.name]))
                         for f in dataclasses.fields(Truth)})
    meta = {**rec.meta, "resampled": {"method": method, "rate": float(r), "from_samples": rec.n}}
    return Recording(t=tn, **kw, axis1=rec.axis1, axis2=rec.axis2, truth=truth, meta=meta)
