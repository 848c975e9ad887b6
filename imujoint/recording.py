"""The measurement interface: :class:`Recording`, :class:`Truth` and :class:`Estimate`.

Inputs are validated once, here, where they enter. Sensor dropouts are data: a
sample row may be all-NaN (the sensor delivered nothing), but a row that is
partly NaN, or holds an infinity, is rejected.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["Recording", "Truth", "Estimate", "InputError", "QUAT_TOL", "SIGNAL_FIELDS", "unit_quaternions"]

Array = NDArray[np.float64]

#: Largest accepted deviation of a quaternion's norm from 1; smaller deviations
#: are normalised on entry, larger ones rejected.
QUAT_TOL = 1e-2

#: Per-sample signal fields of a Recording and their row width.
SIGNAL_FIELDS: dict[str, int] = {
    "quat1": 4, "quat2": 4, "gyr1": 3, "gyr2": 3, "acc1": 3, "acc2": 3, "mag1": 3, "mag2": 3,
    "bias1": 3, "bias2": 3,
}


class InputError(ValueError):
    """Invalid input data: the message says what was expected and what came."""


def _real(name: str, x: Any, what: str = "real numbers (float)") -> Array:
    """A float64 copy of ``x``; bool, complex, datetime, string and object input is rejected."""
    try:
        a = np.asarray(x)
    except ValueError as e:
        raise InputError(f"{name}: expected {what}, got a ragged sequence (rows of unequal length)") from e
    kind = a.dtype.kind
    if kind not in "iuf":
        got = f"strings ({a.dtype})" if kind in "US" else str(a.dtype)
        if kind in "Mm":
            got += "; convert to seconds first, e.g. (t - t[0]) / np.timedelta64(1, 's')"
        raise InputError(f"{name}: expected {what}, got {got}")
    return np.array(a, dtype=float)  # always a copy: the caller's array stays writable and theirs


def _time(t: Any, name: str = "t") -> Array:
    a = _real(name, t, "real numbers in seconds (float)")
    if a.ndim != 1:
        raise InputError(f"{name}: expected shape (N,), got shape {a.shape}")
    if a.size == 0:
        raise InputError(f"{name}: expected at least one sample, got 0")
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.isfinite(a))[0])
        raise InputError(f"{name}: expected finite times, got {a[bad]} at index {bad}")
    if a.size > 1:
        d = np.diff(a)
        if np.any(d <= 0):
            bad = int(np.flatnonzero(d <= 0)[0])
            dup = int(np.count_nonzero(d == 0))
            if d[bad] == 0:
                raise InputError(
                    f"{name}: expected strictly increasing times, got duplicated time stamps ({dup} in all), the "
                    f"first {name}[{bad}] = {name}[{bad + 1}] = {float(a[bad])!r}; drop or merge the repeated rows"
                )
            raise InputError(
                f"{name}: expected strictly increasing times, got {name}[{bad}]={float(a[bad])!r} "
                f"followed by {name}[{bad + 1}]={float(a[bad + 1])!r}"
            )
    return a


def _signal(name: str, x: Any, n: int, width: int, allow_nan: bool = True) -> Array:
    a = _real(name, x)
    if a.shape != (n, width):
        raise InputError(f"{name}: expected shape ({n}, {width}) to match t, got shape {a.shape}")
    if np.isfinite(a).all():  # the common case, in one pass: no inf, no NaN
        a.setflags(write=False)
        return a
    if np.any(np.isinf(a)):
        bad = int(np.flatnonzero(np.isinf(a).any(axis=1))[0])
        raise InputError(f"{name}: expected finite values or all-NaN rows, got inf at row {bad}")
    nan = np.isnan(a)
    partial = nan.any(axis=1) & ~nan.all(axis=1)
    if np.any(partial):
        bad = int(np.flatnonzero(partial)[0])
        raise InputError(
            f"{name}: expected a row to be all finite or all NaN (dropout), got a partly NaN row {bad}: {a[bad]}"
        )
    if not allow_nan and np.any(nan):
        raise InputError(f"{name}: expected finite values, got NaN at row {int(np.flatnonzero(nan.any(1))[0])}")
    a.setflags(write=False)
    return a


def unit_quaternions(name: str, a: Array) -> Array:
    """Rows of ``a`` (n, 4) within ``QUAT_TOL`` of unit norm, normalised in place (NaN rows kept); else InputError.

    Rows already unit to rounding are kept bit-exact (renormalising is not idempotent).
    The one rule for every quaternion input: :class:`Recording` fields and online ``step`` calls.
    """
    norm = np.linalg.norm(a, axis=1)
    dev = np.abs(norm - 1.0)  # NaN in NaN rows, where every comparison below is False
    if np.any(dev > QUAT_TOL):
        bad = int(np.flatnonzero(dev > QUAT_TOL)[0])
        what, where = ("unit quaternions", f" at row {bad}") if a.shape[0] > 1 else ("a unit quaternion", "")
        raise InputError(f"{name}: expected {what} (w, x, y, z) with |norm - 1| <= {QUAT_TOL}, "
                         f"got norm {norm[bad]:.6g}{where}")
    fix = dev > 4e-16 * 8
    if fix.any():
        a[fix] /= norm[fix, None]
    return a


def _quat(name: str, x: Any, n: int, allow_nan: bool = True) -> Array:
    a = _signal(name, x, n, 4, allow_nan)
    a.setflags(write=True)  # _signal's own copy (it owns its data): normalised in place, then read-only again
    a = unit_quaternions(name, a)
    a.setflags(write=False)
    return a


def _axis(name: str, x: Any) -> Array:
    a = _real(name, x)
    a = a.reshape(-1) if a.ndim <= 1 else a
    if a.shape != (3,):
        raise InputError(f"{name}: expected a 3-vector, got shape {np.shape(x)}")
    norm = float(np.linalg.norm(a))
    if not np.isfinite(norm) or norm < 1e-9:
        raise InputError(f"{name}: expected a finite non-zero axis, got {a.tolist()}")
    a = a / norm
    a.setflags(write=False)
    return a


@dataclass(frozen=True, kw_only=True)
class Truth:
    """Reference values from a simulation or an optical system (all optional).

    Attributes
    ----------
    angle : (N,) or (N, k) rad
        True joint angle(s).
    delta : (N,) rad
        True heading offset of E2 relative to E1 (eq. 8 sign).
    quat1, quat2 : (N, 4)
        True sensor orientations in one common earth frame.
    axis_inclination : (N,) rad
        Angle between the true joint axis and the vertical (0 = vertical).
    """

    angle: Array | None = None
    delta: Array | None = None
    quat1: Array | None = None
    quat2: Array | None = None
    axis_inclination: Array | None = None

    def checked(self, n: int) -> Truth:
        """A validated copy whose arrays have N = ``n`` samples."""
        out: dict[str, Any] = {}
        for f in ("angle", "delta", "axis_inclination"):
            v = getattr(self, f)
            if v is None:
                out[f] = None
                continue
            a = _real(f"truth.{f}", v, "real numbers in rad (float)")
            if a.shape[:1] != (n,) or a.ndim > 2 or (f != "angle" and a.ndim != 1):
                want = "(N,) or (N, k)" if f == "angle" else "(N,)"
                raise InputError(f"truth.{f}: expected shape {want} with N={n}, got shape {a.shape}")
            if np.any(np.isinf(a)):
                raise InputError(f"truth.{f}: expected finite values or NaN, got inf")
            a.setflags(write=False)
            out[f] = a
        for f in ("quat1", "quat2"):
            v = getattr(self, f)
            out[f] = None if v is None else _quat(f"truth.{f}", v, n)
        return Truth(**out)


@dataclass(frozen=True, kw_only=True)
class Recording:
    """Signals of two IMUs across a joint; validated at construction.

    Attributes
    ----------
    t : (N,) s
        Strictly increasing sample times.
    quat1, quat2 : (N, 4)
        Orientation of sensor i, (w, x, y, z), sensor -> its own earth frame (z up).
    gyr1, gyr2 : (N, 3) rad/s
        Raw angular rate in the sensor frame.
    acc1, acc2 : (N, 3) m/s^2
        Raw specific force in the sensor frame.
    mag1, mag2 : (N, 3) any unit
        Raw magnetic field in the sensor frame.
    bias1, bias2 : (N, 3) rad/s
        Gyroscope bias that the orientation estimate of ``quat1``/``quat2``
        subtracted (its own bias estimate; :func:`imujoint.orient` fills it).
    axis1, axis2 : (3,)
        Joint axis in sensor 1 / sensor 2 coordinates, normalised on entry.
    truth : Truth or None
        Reference values.
    meta : dict
        Free-form provenance (source file, sampling rate, ...).

    A row of a signal may be all-NaN (a dropout). Quaternion norms within
    ``QUAT_TOL`` of 1 are normalised, others rejected.
    """

    t: Array
    quat1: Array | None = None
    quat2: Array | None = None
    gyr1: Array | None = None
    gyr2: Array | None = None
    acc1: Array | None = None
    acc2: Array | None = None
    mag1: Array | None = None
    mag2: Array | None = None
    bias1: Array | None = None
    bias2: Array | None = None
    axis1: Array | None = None
    axis2: Array | None = None
    truth: Truth | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = _time(self.t)
        t.setflags(write=False)
        object.__setattr__(self, "t", t)
        for name in _CHECKED_FIELDS:
            object.__setattr__(self, name, _checked_field(name, getattr(self, name), t.size))

    @property
    def n(self) -> int:
        """Number of samples N."""
        return int(self.t.size)

    @property
    def rate(self) -> float:
        """Mean sampling rate, Hz (1 / median sample interval)."""
        if self.n < 2:
            raise InputError("rate: expected at least 2 samples to derive a sampling rate, got 1")
        return float(1.0 / np.median(np.diff(self.t)))

    def require(self, *names: str, who: str = "this estimator") -> None:
        """Raise :class:`InputError` naming every listed field that is absent."""
        missing = [n for n in names if getattr(self, n) is None]
        if missing:
            have = [f for f in (*SIGNAL_FIELDS, "axis1", "axis2") if getattr(self, f) is not None]
            raise InputError(
                f"{who} needs Recording fields {', '.join(missing)}; this recording has "
                f"{', '.join(have) or 'none'}"
            )

    def replace(self, **changes: Any) -> Recording:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def slice(self, start: int | None = None, stop: int | None = None) -> Recording:
        """The samples ``start:stop``: signals, truth, and the per-sample ``meta`` arrays.

        A ``meta`` entry is per-sample when it is an array whose first dimension is
        the number of samples ``N`` (and ``N > 1``); it is sliced like the signals.
        Other entries (scalars, strings, constant vectors) are kept as they are.
        """
        sl = slice(start, stop)
        kw: dict[str, Any] = {"t": self.t[sl]}
        for name in SIGNAL_FIELDS:
            v = getattr(self, name)
            kw[name] = None if v is None else v[sl]
        truth = None
        if self.truth is not None:
            truth = Truth(**{
                f.name: (None if getattr(self.truth, f.name) is None else getattr(self.truth, f.name)[sl])
                for f in dataclasses.fields(Truth)
            })
        meta = {k: (v[sl] if _per_sample(v, self.n) else v) for k, v in self.meta.items()}
        return Recording(**kw, axis1=self.axis1, axis2=self.axis2, truth=truth, meta=meta)


#: The fields of :class:`Recording` besides ``t``, in the order they are checked.
_CHECKED_FIELDS = (*SIGNAL_FIELDS, "axis1", "axis2", "truth", "meta")


def _checked_field(name: str, value: Any, n: int) -> Any:
    """``value`` of the :class:`Recording` field ``name`` (not ``t``) validated for ``n`` samples (the one rule)."""
    if name == "meta":
        if not isinstance(value, dict):
            raise InputError(f"meta: expected a dict, got {type(value).__name__}")
        return value
    if value is None:
        return None
    if name in SIGNAL_FIELDS:
        return _quat(name, value, n) if SIGNAL_FIELDS[name] == 4 else _signal(name, value, n, SIGNAL_FIELDS[name])
    if name == "truth":
        if not isinstance(value, Truth):
            raise InputError(f"truth: expected imujoint.Truth or None, got {type(value).__name__}")
        return value.checked(n)
    return _axis(name, value)


def replace_checked(rec: Recording, **changes: Any) -> Recording:
    """``rec.replace(**changes)`` validating only the changed fields, by the rules of :class:`Recording`.

    The unchanged fields are ``rec``'s own, validated at its construction (read-only arrays), and are
    kept as they are: the same Recording as ``rec.replace(**changes)`` without checking every signal
    again (O(N) per field). For the library's own stages that add computed fields to a recording they
    were given (:func:`imujoint.orient`); ``t`` cannot change here (every signal would need checking).
    """
    if not isinstance(rec, Recording):
        raise InputError(f"replace_checked: expected an imujoint.Recording, got {type(rec).__name__}")
    unknown = sorted(set(changes) - set(_CHECKED_FIELDS))
    if unknown:
        raise TypeError(f"replace_checked: unknown or unchangeable Recording fields {unknown} "
                        f"(valid: {', '.join(_CHECKED_FIELDS)})")
    out = copy.copy(rec)
    for name, value in changes.items():
        object.__setattr__(out, name, _checked_field(name, value, rec.n))
    return out


def _per_sample(value: object, n: int) -> bool:
    """Whether a ``meta`` entry holds one row per sample (an array of first dimension ``n > 1``)."""
    return isinstance(value, np.ndarray) and value.ndim >= 1 and n > 1 and value.shape[0] == n


@dataclass(frozen=True, kw_only=True)
class Estimate:
    """Output of every estimator.

    Attributes
    ----------
    t : (N,) s
    angle : (N,) or (N, k) rad
        Joint angle(s).
    delta : (N,) rad
        Heading offset of E2 relative to E1 that the estimator applied.
    quat1, quat2 : (N, 4)
        Corrected sensor orientations in one common frame (E1).
    delta_std : (N,) rad or None
        Marginal standard deviation of ``delta`` where the estimator has one.
    info : dict
        Diagnostics: method name, iterations, solve time (s), ratings, ...
    """

    t: Array
    angle: Array
    delta: Array
    quat1: Array
    quat2: Array
    delta_std: Array | None = None
    info: dict[str, Any] = field(default_factory=dict)
