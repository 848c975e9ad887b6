"""The estimator protocol shared by every estimator: Recording in, Estimate out."""

from __future__ import annotations

import contextlib
import contextvars
import copy
import functools
import math
import warnings
from collections.abc import Callable, Iterator
from typing import Any, Protocol, TypeVar, runtime_checkable

import numpy as np

from imujoint import Estimate, Recording
from imujoint.checks import check_range, is_real
from imujoint.plausibility import UnobservableWarning, check_plausibility, observability, report, too_short
from imujoint.recording import InputError, unit_quaternions

__all__ = ["Estimator", "checked_run", "unchecked", "check_params_field", "require_orientations", "check_step_time",
           "step_quat", "step_gyr", "with_axes"]

_F = TypeVar("_F", bound=Callable[..., Estimate])
_IN_RUN: contextvars.ContextVar[bool] = contextvars.ContextVar("imujoint_checked_run", default=False)


@runtime_checkable
class Estimator(Protocol):
    """Anything with ``run(rec) -> Estimate``; online ones also have ``step``.

    Every estimator's ``run`` carries :func:`checked_run` (input plausibility before,
    ``info["observability"]`` after); one that needs a least duration says so with
    ``min_duration() -> (seconds, what)``.
    """

    def run(self, rec: Recording) -> Estimate: ...


def checked_run(run: _F) -> _F:
    """Decorator of every estimator's ``run(rec)``: the input checked before, the observability reported after.

    Before: :func:`imujoint.plausibility.check_plausibility` (an
    :class:`~imujoint.plausibility.ImplausibleInputError` where a result would be
    meaningless, :class:`~imujoint.plausibility.ImplausibleInputWarning` warnings) and,
    if the estimator has ``min_duration() -> (seconds, what)``, a warning when the
    recording is shorter. After: ``info["observability"]``
    (:func:`imujoint.plausibility.observability`: ``rating``, ``heading_observable``,
    ``moving``, ...) and an :class:`~imujoint.plausibility.UnobservableWarning` for each
    of its warnings. A ``run`` called inside another decorated ``run`` (a stage of a
    larger estimator) is not checked again.
    """

    @functools.wraps(run)
    def wrapper(self: Any, rec: Recording, *args: Any, **kwargs: Any) -> Estimate:
        if _IN_RUN.get() or not isinstance(rec, Recording):
            return run(self, rec, *args, **kwargs)
        findings = check_plausibility(rec, emit=False)
        need = getattr(self, "min_duration", None)
        if callable(need):
            findings += too_short(rec, *need())
        report(findings, stacklevel=3)
        token = _IN_RUN.set(True)
        try:
            est = run(self, rec, *args, **kwargs)
        finally:
            _IN_RUN.reset(token)
        obs = observability(rec)
        est.info["observability"] = obs
        for msg in obs["warnings"]:  # type: ignore[attr-defined]
            warnings.warn(f"{type(self).__name__}: {msg}", UnobservableWarning, stacklevel=2)
        return est

    wrapper.checked = True  # type: ignore[attr-defined]
    return wrapper  # type: ignore[return-value]


@contextlib.contextmanager
def unchecked() -> Iterator[None]:
    """Within the block, estimators' ``run`` skip :func:`checked_run`'s checks (and ``info["observability"]``).

    For a deliberate run on input the checks refuse (e.g. a simulation at a time base no
    sensor has) and for tests of the estimators themselves.
    """
    token = _IN_RUN.set(True)
    try:
        yield
    finally:
        _IN_RUN.reset(token)


def require_orientations(rec: Recording, who: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``quat1, quat2, axis1, axis2`` of ``rec`` or an :class:`InputError` naming what is missing."""
    if not isinstance(rec, Recording):
        raise InputError(f"{who}: expected an imujoint.Recording, got {type(rec).__name__}")
    rec.require("quat1", "quat2", "axis1", "axis2", who=who)
    assert rec.quat1 is not None and rec.quat2 is not None and rec.axis1 is not None and rec.axis2 is not None
    return rec.quat1, rec.quat2, rec.axis1, rec.axis2


def with_axes(rec: Recording, axis1: object, axis2: object) -> Recording:
    """``rec.replace(axis1=axis1, axis2=axis2)`` without validating the unchanged signals again.

    The axes are checked and normalised by the rule of :class:`Recording` (a one-sample recording
    carrying them); the signals are the validated, read-only arrays of ``rec`` itself. For stages of an
    estimator that re-run on identified axes (``replace`` re-checks every signal, O(N) each time).
    """
    axes = Recording(t=rec.t[:1], axis1=axis1, axis2=axis2)
    out = copy.copy(rec)
    object.__setattr__(out, "axis1", axes.axis1)
    object.__setattr__(out, "axis2", axes.axis2)
    object.__setattr__(out, "meta", dict(rec.meta))
    return out


def check_params_field(name: str, value: float, lo: float, hi: float, lo_open: bool = True) -> None:
    """:func:`imujoint.checks.check_range` with an open lower bound by default (the estimators' common case)."""
    check_range(name, value, lo, hi, lo_open=lo_open)


def check_step_time(who: str, t: object, previous: float | None) -> float:
    """``t`` of an online ``step`` as float s: finite, real, and later than ``previous`` (None: first step)."""
    if not is_real(t):
        raise InputError(f"{who}: expected t as a real number in seconds, got {type(t).__name__} {t!r}")
    tt = float(t)
    if not np.isfinite(tt):
        raise InputError(f"{who}: expected a finite t in seconds, got {tt}")
    if previous is not None and not tt > previous:
        raise InputError(f"{who}: expected t > {previous} (the previous step), got {tt}")
    return tt


def _step_row(who: str, name: str, x: object, width: int) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as e:
        raise InputError(f"{who}: expected {name} as {width} real numbers, got {x!r}") from e
    if a.shape != (width,) and a.shape != (1, width):
        raise InputError(f"{who}: expected {name} of shape ({width},), got shape {a.shape}")
    a = a.reshape(1, width)
    if not all(map(math.isfinite, a[0].tolist())):  # on a few numbers faster than numpy's reductions
        nan = np.isnan(a)
        if not nan.all():
            raise InputError(f"{who}: expected {name} all finite or all NaN (dropout), got {a[0].tolist()}")
    return a


def step_quat(who: str, name: str, q: object) -> np.ndarray:
    """One orientation (4,) of an online ``step`` as (1, 4), checked and normalised as :class:`Recording` does.

    All NaN is a dropout; partly NaN, inf, or ``|norm - 1| > QUAT_TOL`` raise :class:`InputError`
    (:func:`imujoint.recording.unit_quaternions`, the rule ``Recording`` applies).
    """
    a = _step_row(who, name, q, 4)
    w, x, y, z = a[0].tolist()
    if math.isnan(w) or abs(math.sqrt(w * w + x * x + y * y + z * z) - 1.0) < 1e-15:
        return a  # a dropout, or unit to rounding (kept as is): the common case without numpy overhead
    return unit_quaternions(f"{who}: {name}", a)


def step_gyr(who: str, name: str, w: object) -> np.ndarray:
    """One gyroscope sample (3,) rad/s of an online ``step``: all finite, or all NaN (dropout)."""
    return _step_row(who, name, w, 3)[0]
