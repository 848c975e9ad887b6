"""The paper's heading-correction filter (Laidig, Schauer, Seel, ICORR 2017).

Per sample: the joint axis in both earth frames (eqs. 6-7), the heading offset of
their horizontal projections (eq. 8), the trust rating (eq. 14) and the clipped,
trust-weighted exponential filter (eq. 15); then the corrected ``quat2`` (eq. 9)
and the hinge angle (eq. 13, or eq. 11).

The recursion is compiled with numba; :meth:`HeadingFilter.step` calls the same
kernel on one sample, so online and batch results agree to the last bit.

References
----------
D. Laidig, P. Schauer, T. Seel, "Exploiting Kinematic Constraints to Compensate
Magnetic Disturbances when Calculating Joint Angles of Approximate Hinge Joints
from Orientation Estimates of Inertial Sensors", IEEE ICORR 2017, 971-976,
doi:10.1109/ICORR.2017.8009375.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from factors.hinge import hinge_input_row
from imujoint import Estimate, Recording
from imujoint.angles import (
    angle_eq13_row,
    angle_row,
    axis_to_z,
    correct_row,
    heading_offset_row,
    rating_row,
    relative_row,
)
from imujoint.checks import check_choice, check_range
from imujoint.recording import InputError
from imujoint.scalar import wrap

from .base import check_step_time, checked_run, require_orientations, step_quat

__all__ = ["HeadingFilter", "HeadingFilterParams", "HeadingFilterState", "FilterStep"]

_ANGLE_METHODS = {"eq13": 0, "eq11": 1}


@dataclass(frozen=True, kw_only=True)
class HeadingFilterParams:
    """Parameters of :class:`HeadingFilter`.

    Attributes
    ----------
    tau : float, s
        Time constant of the exponential filter (eq. 15). Default 0.05 s (the paper's).
    clip : float, rad
        Limit of the per-sample innovation ``delta_k - delta_f,k-1``. Default 0.2 rad.
    angle_method : {"eq13", "eq11"}
        Hinge angle by eq. (13) (default, the paper's choice) or the ISB Euler angle eq. (11).
    """

    tau: float = 0.05
    clip: float = 0.2
    angle_method: str = "eq13"

    def __post_init__(self) -> None:
        check_range("tau", self.tau, 0.0, math.inf, lo_open=True)
        check_range("clip", self.clip, 0.0, math.pi, lo_open=True)
        check_choice("angle_method", self.angle_method, _ANGLE_METHODS)


@dataclass(kw_only=True)
class HeadingFilterState:
    """Mutable state: filtered offset ``delta_f`` (rad, in (-pi, pi]), time of its last update (s)."""

    delta_f: float = 0.0
    t_last: float = math.nan
    started: bool = False

    def as_array(self) -> NDArray[np.float64]:
        return np.array([self.delta_f, self.t_last, 1.0 if self.started else 0.0])


@dataclass(frozen=True)
class FilterStep:
    """Output of one :meth:`HeadingFilter.step`: angle, filtered and raw delta (rad), rating, corrected quat2."""

    angle: float
    delta: float
    delta_raw: float
    rating: float
    quat2: NDArray[np.float64] = field(repr=False)


_BLOCK = 4096  # samples per block of the three passes (their arrays stay in the L2 cache)


@numba.njit(cache=True, error_model="numpy")
def _angles_block(a0, a1, a2, a3, b0, b1, b2, b3, raw, delta, r1, r2, angle_method, out_angle, c0, c1, c2,
                  c3):  # pragma: no cover - compiled
    """Pass 3 of :func:`_kernel` on one block in columns: ``q1`` (``a0``-``a3``), ``q2`` (``b0``-``b3``) in,
    the corrected ``quat2`` (``c0``-``c3``) and the hinge angle ``out_angle`` out, NaN where ``raw`` is.

    :func:`~imujoint.angles.correct_row`, :func:`~imujoint.angles.relative_row` and eq. (13) by
    :func:`~imujoint.angles.angle_eq13_row` (selects, no branches), so that the loop over contiguous columns
    compiles to SIMD code; eq. (11) by :func:`~imujoint.angles.angle_row`. ``error_model="numpy"``: a
    division by zero would give inf/NaN instead of raising (none occurs, every division in these rows is
    guarded); the check the default model adds to each division prevents the vectorisation.
    """
    if angle_method == 0:  # two loops: a branch on the method inside the loop prevents the vectorisation
        for i in range(raw.shape[0]):
            e0, e1, e2, e3, w, x, y, z = _corrected_relative(i, a0, a1, a2, a3, b0, b1, b2, b3, delta, r1, r2)
            _store_row(i, raw[i], angle_eq13_row(w, x, y, z), e0, e1, e2, e3, out_angle, c0, c1, c2, c3)
    else:
        for i in range(raw.shape[0]):
            e0, e1, e2, e3, w, x, y, z = _corrected_relative(i, a0, a1, a2, a3, b0, b1, b2, b3, delta, r1, r2)
            _store_row(i, raw[i], angle_row(w, x, y, z, angle_method), e0, e1, e2, e3, out_angle, c0, c1, c2, c3)


@numba.njit(cache=True, inline="always")
def _corrected_relative(i, a0, a1, a2, a3, b0, b1, b2, b3, delta, r1, r2):  # pragma: no cover - compiled
    """Sample ``i`` of :func:`_angles_block`: corrected quat2 (eq. 9) and joint orientation (eq. 10), 8 floats."""
    e0, e1, e2, e3 = correct_row((b0[i], b1[i], b2[i], b3[i]), delta[i])
    w, x, y, z = relative_row(a0[i], a1[i], a2[i], a3[i], e0, e1, e2, e3, r1, r2)
    return e0, e1, e2, e3, w, x, y, z


@numba.njit(cache=True, inline="always")
def _store_row(i, raw, angle, e0, e1, e2, e3, out_angle, c0, c1, c2, c3):  # pragma: no cover - compiled
    """Store sample ``i`` of :func:`_angles_block`: NaN where ``raw`` is (a dropout), by selects."""
    ok = math.isfinite(raw)
    out_angle[i] = angle if ok else math.nan
    c0[i] = e0 if ok else math.nan
    c1[i] = e1 if ok else math.nan
    c2[i] = e2 if ok else math.nan
    c3[i] = e3 if ok else math.nan


@numba.njit(cache=True, error_model="numpy")
def _offsets_block(a0, a1, a2, a3, b0, b1, b2, b3, j1, j2, out_raw, out_rating):  # pragma: no cover - compiled
    """Pass 1 of :func:`_kernel` on one block in columns: ``q1`` (``a0``-``a3``), ``q2`` (``b0``-``b3``) in, the
    heading offset of eq. (8) (``out_raw``) and the rating of eq. (14) (``out_rating``) out, NaN where either
    quaternion is (a dropout). :func:`~factors.hinge.hinge_input_row`, :func:`~imujoint.angles.heading_offset_row`,
    :func:`~imujoint.angles.rating_row`; selects, no branches, so that the loop compiles to SIMD code
    (``error_model`` as in :func:`_angles_block`).
    """
    for i in range(out_raw.shape[0]):
        ok = math.isfinite(a0[i]) & math.isfinite(b0[i])
        e10, e11, e20, e21 = hinge_input_row((a0[i], a1[i], a2[i], a3[i]), (b0[i], b1[i], b2[i], b3[i]), j1, j2,
                                             0.0)
        d = heading_offset_row(e10, e11, e20, e21)
        r = rating_row(e10, e11, e20, e21)
        out_raw[i] = d if ok else math.nan
        out_rating[i] = r if ok else math.nan


@numba.njit(cache=True)
def _kernel(t, q1, q2, j1, j2, r1, r2, tau, clip, angle_method, state, out_angle, out_delta, out_raw, out_rating,
            out_q2, full, soa):  # pragma: no cover - compiled
    """Run eqs. 6-15 over all samples; ``state`` = [delta_f, t_last, started] is updated in place.

    ``full`` False: the offsets only (``out_delta``); pass 3 (the corrected ``quat2`` and the angle) is
    skipped, ``out_angle``, ``out_q2`` are not touched, and ``out_raw``, ``out_rating`` may be scratch of
    ``_BLOCK`` entries (each block's values, at ``k - lo``). ``soa`` (12 or, without pass 3, 8, ``_BLOCK``):
    scratch for the block in columns.

    The per-sample mathematics is the one definition in :mod:`factors.hinge` and :mod:`imujoint.angles`
    (projections, eq. 8, rating, eq. 9, eqs. 10 and 13/11); the gain ``1 - exp(-dt / tau)`` is recomputed
    only when ``dt`` changes. Three passes over blocks of ``_BLOCK`` samples, so that only the recursion of
    eq. (15) is sequential: the per-sample geometry before and after it (passes 1 and 3) runs on the block's
    quaternions in columns, in branch-free forms of the same row functions, and compiles to SIMD code
    (:func:`_offsets_block`, :func:`_angles_block`; bitwise the results of the row functions); the block's
    arrays stay in cache between the passes.
    """
    n = t.shape[0]
    delta_f = state[0]
    t_last = state[1]
    started = state[2] != 0.0
    dt_prev = math.nan
    g = 0.0
    for lo in range(0, n, _BLOCK):
        hi = min(lo + _BLOCK, n)
        o = lo if out_raw.shape[0] < n else 0  # scratch: the block's entries at k - lo
        m = hi - lo
        # the block's rows into columns (soa rows 0-3 q1, 4-7 q2), so that the loops over independent samples
        # (passes 1 and 3) read contiguous arrays and compile to SIMD code (strided rows prevent that)
        for k in range(lo, hi):
            i = k - lo
            for c in range(4):
                soa[c, i] = q1[k, c]
                soa[4 + c, i] = q2[k, c]
        # pass 1 (independent samples): eq. (8) and the rating (eq. 14) into out_raw, out_rating
        _offsets_block(soa[0, :m], soa[1, :m], soa[2, :m], soa[3, :m], soa[4, :m], soa[5, :m], soa[6, :m],
                       soa[7, :m], j1, j2, out_raw[lo - o:hi - o], out_rating[lo - o:hi - o])
        # pass 2 (the recursion, eq. 15): out_delta; a dropout holds the estimate
        for k in range(lo, hi):
            d = out_raw[k - o]
            if not math.isfinite(d):
                out_delta[k] = delta_f if started else math.nan
                continue
            if not started:
                delta_f = d
                started = True
            else:
                dt = t[k] - t_last
                if dt != dt_prev:
                    g = 1.0 - math.exp(-dt / tau)
                    dt_prev = dt
                inn = wrap(d - delta_f)
                if inn > clip:
                    inn = clip
                elif inn < -clip:
                    inn = -clip
                delta_f = wrap(delta_f + out_rating[k - o] * g * inn)
            t_last = t[k]
            out_delta[k] = delta_f
        if not full:
            continue
        # pass 3 (independent samples): corrected quat2 = Rz(-delta_f) * q2 (eq. 9) and the hinge angle, the
        # corrected quat2 into soa rows 8-11 first (interleaved stores into out_q2 prevent SIMD code)
        _angles_block(soa[0, :m], soa[1, :m], soa[2, :m], soa[3, :m], soa[4, :m], soa[5, :m], soa[6, :m],
                      soa[7, :m], out_raw[lo - o:hi - o], out_delta[lo:hi], r1, r2, angle_method, out_angle[lo:hi],
                      soa[8, :m], soa[9, :m], soa[10, :m], soa[11, :m])
        for k in range(lo, hi):
            i = k - lo
            for c in range(4):
                out_q2[k, c] = soa[8 + c, i]
    state[0] = delta_f
    state[1] = t_last
    state[2] = 1.0 if started else 0.0


@functools.lru_cache(maxsize=256)
def _segment_rotation(axis: tuple[float, float, float]) -> NDArray[np.float64]:
    """:func:`~imujoint.angles.axis_to_z` of a joint axis (read-only), computed once per axis: a run with the
    axes of the previous one (a study of many runs) skips its O(1) but slow small-array numpy work."""
    r = axis_to_z(np.array(axis))
    r.flags.writeable = False
    return r


class HeadingFilter:
    """Heading correction by the hinge constraint with singularity treatment (eqs. 6-15).

    Parameters
    ----------
    tau : float, s
        Filter time constant (default 0.05).
    clip : float, rad
        Innovation clip (default 0.2).
    angle_method : {"eq13", "eq11"}
        Hinge-angle formula.

    Notes
    -----
    The gain of eq. (15) is ``1 - exp(-dt / tau)`` with ``dt`` the time since the
    last update: for uniform sampling that is the paper's ``1 - exp(-ts / tau)``;
    across a dropout (NaN quaternion rows) the estimate is held and the next
    update uses the elapsed time. The filter starts with ``delta_f,0 = delta_0``.

    Examples
    --------
    >>> est = HeadingFilter().run(rec)            # doctest: +SKIP
    >>> f = HeadingFilter(); f.reset(rec.axis1, rec.axis2)
    >>> out = [f.step(t, q1, q2) for t, q1, q2 in zip(rec.t, rec.quat1, rec.quat2)]  # doctest: +SKIP
    """

    name = "filter"

    def __init__(self, *, tau: float = 0.05, clip: float = 0.2, angle_method: str = "eq13") -> None:
        self.params = HeadingFilterParams(tau=tau, clip=clip, angle_method=angle_method)
        self._axes: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._segments: tuple[NDArray[np.float64], NDArray[np.float64]] = (np.zeros(4), np.zeros(4))  # axis_to_z
        self._state = np.array([0.0, math.nan, 0.0])
        self._t_prev: float | None = None  # time of the previous step, dropouts included

    # --- state -----------------------------------------------------------------
    @property
    def state(self) -> HeadingFilterState:
        """A copy of the current state (restorable by assignment)."""
        return HeadingFilterState(delta_f=float(self._state[0]), t_last=float(self._state[1]),
                                  started=bool(self._state[2]))

    @state.setter
    def state(self, s: HeadingFilterState) -> None:
        self._state = s.as_array()
        self._t_prev = s.t_last if s.started else None

    def reset(self, axis1: ArrayLike, axis2: ArrayLike) -> None:
        """Start afresh for joint axes ``axis1``, ``axis2`` (3,) in sensor coordinates."""
        rec = Recording(t=np.zeros(1), axis1=axis1, axis2=axis2)  # validates and normalises
        assert rec.axis1 is not None and rec.axis2 is not None
        self._axes = (rec.axis1, rec.axis2)
        self._segments = (_segment_rotation(tuple(rec.axis1.tolist())), _segment_rotation(tuple(rec.axis2.tolist())))
        self._state = np.array([0.0, math.nan, 0.0])
        self._t_prev = None

    # --- processing --------------------------------------------------------------
    def _process(self, t: NDArray[np.float64], q1: NDArray[np.float64], q2: NDArray[np.float64], full: bool = True):
        assert self._axes is not None
        j1, j2 = self._axes
        n = t.shape[0]
        m = n if full else 0
        w = n if full else min(n, _BLOCK)  # delta_raw, rating: per-block scratch when not returned
        out = [np.empty(m), np.empty(n), np.empty(w), np.empty(w), np.empty((m, 4))]
        soa = np.empty((12 if full else 8, min(n, _BLOCK)))  # the block in columns
        _kernel(t, q1, q2, j1, j2, *self._segments, float(self.params.tau), float(self.params.clip),
                _ANGLE_METHODS[self.params.angle_method], self._state, *out, full, soa)
        return out

    def offsets(self, t: ArrayLike, quat1: ArrayLike, quat2: ArrayLike, axis1: ArrayLike,
                axis2: ArrayLike) -> NDArray[np.float64]:
        """The filtered heading offset ``delta`` (N,) rad of :meth:`run` alone, from arrays already checked.

        ``t`` (N,) s, ``quat1``, ``quat2`` (N, 4) unit or NaN rows (as a :class:`Recording` holds
        them), ``axis1``, ``axis2`` (3,). No plausibility checks, no angle or corrected ``quat2``
        (the start of the smoothers, which have checked their recording already).
        """
        self.reset(axis1, axis2)
        return self._process(np.ascontiguousarray(t, dtype=float), np.ascontiguousarray(quat1, dtype=float),
                             np.ascontiguousarray(quat2, dtype=float), full=False)[1]

    def step(self, t: float, quat1: ArrayLike, quat2: ArrayLike) -> FilterStep:
        """Process one sample at time ``t`` (s) with orientations ``quat1``, ``quat2`` (4,).

        Call :meth:`reset` first (or :meth:`run`, to continue after its last sample).
        Same numbers as :meth:`run`. ``t`` must increase from step to step, dropouts
        included; an all-NaN quaternion is a dropout.
        """
        who = "HeadingFilter.step"
        if self._axes is None:
            raise InputError(f"{who}: call reset(axis1, axis2) before the first step")
        tt = np.array([check_step_time(who, t, self._t_prev)])
        q1 = step_quat(who, "quat1", quat1)
        q2 = step_quat(who, "quat2", quat2)
        self._t_prev = float(tt[0])
        a, d, raw, r, q2c = self._process(tt, q1, q2)
        return FilterStep(angle=float(a[0]), delta=float(d[0]), delta_raw=float(raw[0]), rating=float(r[0]),
                          quat2=q2c[0])

    @checked_run
    def run(self, rec: Recording) -> Estimate:
        """Filter a whole recording (needs ``quat1, quat2, axis1, axis2``)."""
        q1, q2, j1, j2 = require_orientations(rec, "HeadingFilter")
        self.reset(j1, j2)
        angle, delta, raw, r, q2c = self._process(rec.t, np.ascontiguousarray(q1), np.ascontiguousarray(q2))
        self._t_prev = float(rec.t[-1])
        return Estimate(
            t=rec.t, angle=angle, delta=delta, quat1=np.array(q1), quat2=q2c,
            info={"method": self.name, "params": dataclasses.asdict(self.params), "delta_raw": raw, "rating": r},
        )

