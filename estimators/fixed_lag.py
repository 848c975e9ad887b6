"""Moving-horizon (fixed-lag) heading smoother on the same factors as the batch smoother.

A window holds the states of the last ``lag`` seconds. Each new sample adds a state
(initialised by the drift model's prediction), its hinge factor and a drift factor;
the window's nonlinear least-squares problem is solved by Gauss-Newton (to the
tolerance, re-linearising every hinge factor of the window in each iteration). States
older than ``lag`` are final: they are output and marginalised into a Gaussian prior
on the oldest remaining state (hinge linearised at the final estimate), as gtsam's
fixed-lag smoothers do. With a lag longer than the recording nothing is
marginalised, and the result is the batch smoother's.

The window solve is the compiled block-tridiagonal Gauss-Newton of
:mod:`estimators._graph` (the batch smoother's ``"banded"`` solver); gtsam's
``IncrementalFixedLagSmoother`` with the same factors is measured against it in
``benchmarks/bench_smoother.py`` (docs/smoothers.md). :meth:`FixedLagSmoother.step`
calls the same kernel on one sample, so online and batch results agree bit for bit.

References
----------
D. Laidig, P. Schauer, T. Seel, ICORR 2017, doi:10.1109/ICORR.2017.8009375.

F. Dellaert and GTSAM contributors, https://github.com/borglab/gtsam
(``BatchFixedLagSmoother``, ``IncrementalFixedLagSmoother``);
G. Sibley, L. Matthies, G. Sukhatme, "Sliding window filter with application to
planetary landing", J. Field Robotics 27(5), 2010, doi:10.1002/rob.20360.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from factors.odometry import increment, odometry_path
from imujoint import Estimate, Recording
from imujoint.angles import axis_to_z, correct
from imujoint.quat import wrap_to_pi
from imujoint.recording import InputError

from ._graph import _gauss_newton, _hinge_lin, _inv, _process, interval_q_delta
from ._scalar import qmul, rotate, wrap_mod
from .base import check_params_field, check_step_time, checked_run, require_orientations, step_gyr, step_quat
from .heading_smoother import HeadingGraphParams, uses_odometry

__all__ = ["FixedLagSmoother", "FixedLagSmootherParams", "FixedLagStep"]

Array = NDArray[np.float64]

#: Tolerance (s) of the comparison ``t_i <= t_k - lag`` that makes a state final.
TIME_EPS = 1e-9


@dataclass(frozen=True, kw_only=True)
class FixedLagSmootherParams(HeadingGraphParams):
    """Parameters of :class:`FixedLagSmoother`: those of :class:`HeadingGraphParams` and

    Attributes
    ----------
    lag : float, s
        Length of the window: the estimate of the sample at ``t_k - lag`` is final
        when sample ``k`` arrives. 0 gives a causal iterated smoother (the newest
        estimate). Default 1.0 s.
    """

    lag: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        check_params_field("lag", self.lag, 0.0, math.inf, lo_open=False)


@dataclass(frozen=True)
class FixedLagStep:
    """Output of one :meth:`FixedLagSmoother.step`.

    ``t``, ``delta``, ``delta_std``, ``angle`` (s, rad): the newest estimate (sample
    just given). ``final_t``, ``final_delta``, ``final_delta_std``, ``final_angle``
    (arrays, usually one element once the window is full): the samples that became
    final during this step, ``t_i <= t - lag``.
    """

    t: float
    delta: float
    delta_std: float
    angle: float
    final_t: Array = field(repr=False)
    final_delta: Array = field(repr=False)
    final_delta_std: Array = field(repr=False)
    final_angle: Array = field(repr=False)


@numba.njit(cache=True)
def _marginalize_first(wx, wh, wv, wt, wq, n_w, d, par, pm, pl):  # pragma: no cover - compiled
    """Fold state 0 of the window (prior, hinge at its estimate, drift to state 1) into a prior on state 1.

    With a single state: its own posterior (prior + hinge) replaces ``pm``, ``pl``.
    """
    sigma, rcode, k, qr = par[0], int(par[1]), par[2], par[4]
    A = np.zeros((2, 2))
    eta = np.zeros(2)
    for a in range(d):
        for b in range(d):
            A[a, b] = pl[a, b]
            eta[a] += pl[a, b] * pm[b]
    if wv[0]:
        hs, gr, _ = _hinge_lin(wx[0, 0], wh[0, 0], wh[0, 1], wh[0, 2], wh[0, 3], sigma, rcode, k)
        A[0, 0] += hs
        eta[0] += hs * wx[0, 0] - gr
    if n_w == 1:
        Ai = np.zeros((2, 2))
        _inv(A, d, Ai)
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += Ai[a, b] * eta[b]
                pl[a, b] = A[a, b]
            pm[a] = acc
        return
    F = np.zeros((2, 2))
    Qi = np.zeros((2, 2))
    _process(wt[1] - wt[0], d, wq[1], qr, F, Qi)
    QiF = np.zeros((2, 2))
    for a in range(d):
        for b in range(d):
            for c in range(d):
                QiF[a, b] += Qi[a, c] * F[c, b]
    for a in range(d):
        for b in range(d):
            for c in range(d):
                A[a, b] += F[c, a] * QiF[c, b]
    Ai = np.zeros((2, 2))
    _inv(A, d, Ai)
    # Schur complement on state 1: L' = Qi - QiF Ai (QiF)^T, eta' = QiF Ai eta
    M = np.zeros((2, 2))
    for a in range(d):
        for b in range(d):
            for c in range(d):
                M[a, b] += QiF[a, c] * Ai[c, b]
    L = np.zeros((2, 2))
    e1 = np.zeros(2)
    for a in range(d):
        for b in range(d):
            acc = Qi[a, b]
            for c in range(d):
                acc -= M[a, c] * QiF[b, c]
            L[a, b] = acc
        for c in range(d):
            e1[a] += M[a, c] * eta[c]
    Li = np.zeros((2, 2))
    _inv(L, d, Li)
    for a in range(d):
        acc = 0.0
        for b in range(d):
            acc += Li[a, b] * e1[b]
            pl[a, b] = L[a, b]
        pm[a] = acc


@numba.njit(cache=True)
def _proj(q1, q2, j1, j2, tilt_ratio, h, valid, raw):  # pragma: no cover - compiled
    """Horizontal axis projections ``h`` (M, 4) = [h1, h2] (eqs. 6-7), validity and eq. (8) offset.

    ``tilt_ratio`` = tilt_sigma / sigma > 0 scales both projections by
    :func:`factors.odometry.tilt_scale`.
    """
    for i in range(q1.shape[0]):
        ok = math.isfinite(q1[i, 0]) and math.isfinite(q2[i, 0])
        valid[i] = ok
        if not ok:
            for a in range(4):
                h[i, a] = 0.0
            raw[i] = 0.0
            continue
        h[i, 0], h[i, 1], z1 = rotate(q1[i, 0], q1[i, 1], q1[i, 2], q1[i, 3], j1[0], j1[1], j1[2])
        h[i, 2], h[i, 3], z2 = rotate(q2[i, 0], q2[i, 1], q2[i, 2], q2[i, 3], j2[0], j2[1], j2[2])
        if tilt_ratio > 0.0:
            sc = 1.0 / math.sqrt(1.0 + tilt_ratio * tilt_ratio * (z1 * z1 + z2 * z2))
            for a in range(4):
                h[i, a] *= sc
        r = math.atan2(h[i, 3], h[i, 2]) - math.atan2(h[i, 1], h[i, 0])
        raw[i] = wrap_mod(r)


@numba.njit(cache=True)
def _turn(q2, U, out):  # pragma: no cover - compiled
    """``out[i] = Rz(-U[i]) * q2[i]``: sensor-2 orientations in the odometry frame (one code path for step and run)."""
    for i in range(q2.shape[0]):
        c = math.cos(0.5 * U[i])
        s = -math.sin(0.5 * U[i])
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = qmul(c, 0.0, 0.0, s, q2[i, 0], q2[i, 1], q2[i, 2], q2[i, 3])


@numba.njit(cache=True)
def _angles(q1, q2, r1, r2, delta, method, out):  # pragma: no cover - compiled
    """Hinge angle of ``q_rel = (q1 r1)^-1 (Rz(-delta) q2 r2)`` (eq. 13 or eq. 11), as imujoint.angles.joint_angle."""
    for i in range(q1.shape[0]):
        c = math.cos(0.5 * delta[i])
        s = -math.sin(0.5 * delta[i])
        b = qmul(c, 0.0, 0.0, s, q2[i, 0], q2[i, 1], q2[i, 2], q2[i, 3])
        s1 = qmul(q1[i, 0], q1[i, 1], q1[i, 2], q1[i, 3], r1[0], r1[1], r1[2], r1[3])
        s2 = qmul(b[0], b[1], b[2], b[3], r2[0], r2[1], r2[2], r2[3])
        w, x, y, z = qmul(s1[0], -s1[1], -s1[2], -s1[3], s2[0], s2[1], s2[2], s2[3])
        if method == 0:
            out[i] = wrap_mod(2.0 * math.atan2(z, w))
        else:
            out[i] = math.atan2(2.0 * z * w - 2.0 * y * x, w * w + y * y - x * x - z * z)


@numba.njit(cache=True)
def _shift(wt, wh, wv, wx, wvar, widx, wq, n_w):  # pragma: no cover - compiled
    for i in range(n_w - 1):
        wt[i] = wt[i + 1]
        wq[i] = wq[i + 1]
        wv[i] = wv[i + 1]
        wvar[i] = wvar[i + 1]
        widx[i] = widx[i + 1]
        for a in range(4):
            wh[i, a] = wh[i + 1, a]
        for a in range(2):
            wx[i, a] = wx[i + 1, a]


@numba.njit(cache=True)
def _fl_kernel(t, h, valid, raw0, qnew, lag, eps, par, pl0, wt, wh, wv, wx, wvar, widx, wq, st, pm, pl,
               new_x, new_var, out_idx, out_x, out_var):  # pragma: no cover - compiled
    """Process samples ``t`` (M,) into the window; returns the number of finalised states written to ``out_*``.

    ``qnew`` (M,): ``q_delta`` of the interval ending at each sample. ``st`` = [n_w,
    started, next index, t of the last finalised state].
    """
    d = int(par[7])
    n_w = int(st[0])
    started = st[1] != 0.0
    nxt = int(st[2])
    F = np.zeros((2, 2))
    Qi = np.zeros((2, 2))
    n_out = 0
    for j in range(t.shape[0]):
        xn = np.zeros(2)
        if n_w == 0:
            if not started:
                pm[0] = raw0[j]
                pm[1] = 0.0
                for a in range(2):
                    for b in range(2):
                        pl[a, b] = pl0[a, b]
                started = True
            else:
                # predict the last final state's marginal to this sample: P = F L^-1 F^T + Q
                _process(t[j] - st[3], d, qnew[j], par[4], F, Qi)
                Pi = np.zeros((2, 2))
                _inv(pl, d, Pi)
                P = np.zeros((2, 2))
                Q = np.zeros((2, 2))
                _inv(Qi, d, Q)
                m = np.zeros(2)
                for a in range(d):
                    for b in range(d):
                        m[a] += F[a, b] * pm[b]
                        acc = Q[a, b]
                        for c in range(d):
                            for e in range(d):
                                acc += F[a, c] * Pi[c, e] * F[b, e]
                        P[a, b] = acc
                _inv(P, d, pl)
                for a in range(d):
                    pm[a] = m[a]
            for a in range(d):
                xn[a] = pm[a]
        else:
            _process(t[j] - wt[n_w - 1], d, qnew[j], par[4], F, Qi)
            for a in range(d):
                for b in range(d):
                    xn[a] += F[a, b] * wx[n_w - 1, b]
        wt[n_w] = t[j]
        wq[n_w] = qnew[j]
        wv[n_w] = valid[j]
        widx[n_w] = nxt
        for a in range(4):
            wh[n_w, a] = h[j, a]
        for a in range(2):
            wx[n_w, a] = xn[a]
        n_w += 1
        nxt += 1
        _gauss_newton(wt, wh, wv, wx, n_w, d, par, pm, pl, True, wvar, wq)
        new_x[j, 0] = wx[n_w - 1, 0]
        new_x[j, 1] = wx[n_w - 1, 1]
        new_var[j] = wvar[n_w - 1]
        while n_w > 0 and wt[0] <= t[j] - lag + eps:
            out_idx[n_out] = widx[0]
            out_x[n_out, 0] = wx[0, 0]
            out_x[n_out, 1] = wx[0, 1]
            out_var[n_out] = wvar[0]
            n_out += 1
            st[3] = wt[0]
            _marginalize_first(wx, wh, wv, wt, wq, n_w, d, par, pm, pl)
            _shift(wt, wh, wv, wx, wvar, widx, wq, n_w)
            n_w -= 1
    st[0] = n_w
    st[1] = 1.0 if started else 0.0
    st[2] = nxt
    return n_out


class FixedLagSmoother:
    """Fixed-lag (moving-horizon) smoother of the heading offset.

    Parameters
    ----------
    **params
        Keyword parameters of :class:`FixedLagSmootherParams`: ``lag`` (s, default 1)
        and the factor-graph parameters of the batch smoother (``sigma``, ``robust``,
        ``robust_k``, ``drift``, ``q_delta``, ``q_rate``, ``delta0_std``,
        ``rate0_std``, ``max_iter``, ``tol``, ``angle_method``).

    Notes
    -----
    :meth:`run` returns, for each sample, the estimate that became final ``lag``
    seconds later (the last ``lag`` seconds: the estimate at the end of the
    recording); ``info["delta_newest"]``/``info["angle_newest"]`` hold the causal
    estimate of each sample at its own arrival. ``delta`` is unwrapped inside and
    reported wrapped to (-pi, pi].

    Examples
    --------
    >>> est = FixedLagSmoother(lag=1.0).run(rec)                 # doctest: +SKIP
    >>> fl = FixedLagSmoother(); fl.reset(rec.axis1, rec.axis2)
    >>> steps = [fl.step(t, a, b) for t, a, b in zip(rec.t, rec.quat1, rec.quat2)]  # doctest: +SKIP
    >>> rest = fl.window()   # estimates of the samples not yet final     # doctest: +SKIP
    """

    name = "mhe"

    def __init__(self, **params: object) -> None:
        self.params = FixedLagSmootherParams(**params)  # type: ignore[arg-type]
        self._configure(False)
        self._axes: tuple[Array, Array] | None = None
        self._r: tuple[Array, Array] = (np.zeros(4), np.zeros(4))
        self._method = 0 if self.params.angle_method == "eq13" else 1
        self._alloc(64)

    # --- state ---------------------------------------------------------------------
    def _configure(self, odometry: bool) -> None:
        """Coefficients for a run with or without gyroscope odometry (they set the default ``q_delta``)."""
        self._odometry = odometry
        self._spec = self.params.graph_spec(odometry)
        self._par = self._spec.packed()
        self._pl0 = np.zeros((2, 2))
        for a in range(self._spec.dim):
            self._pl0[a, a] = 1.0 / self._spec.prior_std[a] ** 2

    def _alloc(self, cap: int) -> None:
        self._cap = cap
        self._wt = np.zeros(cap)
        self._wq = np.zeros(cap)  # q_delta of the interval ending at each window sample
        self._wh = np.zeros((cap, 4))
        self._wv = np.zeros(cap, dtype=np.bool_)
        self._wx = np.zeros((cap, 2))
        self._wvar = np.zeros(cap)
        self._widx = np.zeros(cap, dtype=np.int64)
        self._st = np.array([0.0, 0.0, 0.0, math.nan])
        self._odo: tuple[Array, Array, float, float] | None = None  # previous q1, q2, t, U
        self._configured = False  # odometry decided (at run, or at the first step)
        self._pm = np.zeros(2)
        self._pl = np.zeros((2, 2))
        self._quats: deque[tuple[float, Array, Array]] = deque()

    def _ensure(self, extra: int) -> None:
        need = int(self._st[0]) + extra + 1
        if need <= self._cap:
            return
        cap = max(need, 2 * self._cap)
        for name in ("_wt", "_wq", "_wh", "_wv", "_wx", "_wvar", "_widx"):
            old = getattr(self, name)
            new = np.zeros((cap,) + old.shape[1:], dtype=old.dtype)
            new[: old.shape[0]] = old
            setattr(self, name, new)
        self._cap = cap

    def reset(self, axis1: ArrayLike, axis2: ArrayLike) -> None:
        """Start afresh for joint axes ``axis1``, ``axis2`` (3,) in sensor coordinates."""
        rec = Recording(t=np.zeros(1), axis1=axis1, axis2=axis2)  # validates and normalises
        assert rec.axis1 is not None and rec.axis2 is not None
        self._axes = (rec.axis1, rec.axis2)
        self._r = (axis_to_z(rec.axis1), axis_to_z(rec.axis2))
        n = min(int(self.params.lag * 200.0) + 4, 1 << 16) if math.isfinite(self.params.lag) else 1024
        self._alloc(max(n, 8))

    # --- processing ------------------------------------------------------------------
    def _process(self, t: Array, q1: Array, q2: Array, qnew: Array):
        assert self._axes is not None
        m = t.size
        h = np.empty((m, 4))
        valid = np.empty(m, dtype=np.bool_)
        raw0 = np.empty(m)
        _proj(q1, q2, self._axes[0], self._axes[1], self.params.tilt_sigma / self.params.sigma, h, valid, raw0)
        self._ensure(m)
        new_x = np.zeros((m, 2))
        new_var = np.zeros(m)
        cap_out = int(self._st[0]) + m
        out_idx = np.zeros(cap_out, dtype=np.int64)
        out_x = np.zeros((cap_out, 2))
        out_var = np.zeros(cap_out)
        n_out = _fl_kernel(np.ascontiguousarray(t, dtype=float), h, valid, raw0,
                           np.ascontiguousarray(qnew, dtype=float), float(self.params.lag), TIME_EPS,
                           self._par,
                           self._pl0, self._wt, self._wh, self._wv, self._wx, self._wvar, self._widx, self._wq,
                           self._st,
                           self._pm, self._pl, new_x, new_var, out_idx, out_x, out_var)
        return new_x, new_var, out_idx[:n_out], out_x[:n_out], out_var[:n_out]

    def _angle(self, q1: Array, q2: Array, delta: Array) -> Array:
        out = np.empty(delta.size)
        _angles(q1, q2, self._r[0], self._r[1], np.ascontiguousarray(delta, dtype=float), self._method, out)
        return out

    def _odometry_step(self, t: float, q1: Array, q2: Array, gyr1: ArrayLike | None,
                       gyr2: ArrayLike | None) -> tuple[float, float]:
        """The odometry path ``U`` (rad) at this sample (0 without gyroscopes or with odometry off) and the
        ``q_delta`` of the interval ending here (``q_delta_gap`` where odometry is on but has no increment).

        The first step decides: odometry is used when ``gyro_odometry`` is "on", or
        "auto" with gyroscopes given. A later step without them adds no increment.
        """
        have = gyr1 is not None and gyr2 is not None
        if self.params.gyro_odometry == "on" and not have:
            raise InputError('FixedLagSmoother.step(gyro_odometry="on"): expected gyr1 and gyr2, got None')
        if not self._configured:
            self._configure(have and self.params.gyro_odometry != "off")
            self._configured = True
        if not self._odometry:
            return 0.0, self._spec.q_delta
        Up = self._odo[3] if self._odo is not None else 0.0
        U = Up
        gap = True
        if have and self._odo is not None:
            p1, p2, tp, _ = self._odo
            u = increment(p2, q2, np.asarray(gyr2), t - tp) - increment(p1, q1, np.asarray(gyr1), t - tp)
            gap = not math.isfinite(u)
            U = Up + (0.0 if gap else u)
        self._odo = (q1, q2, t, U)
        return U, (self._spec.q_delta_gap if gap else self._spec.q_delta)

    def step(self, t: float, quat1: ArrayLike, quat2: ArrayLike, gyr1: ArrayLike | None = None,
             gyr2: ArrayLike | None = None) -> FixedLagStep:
        """Process one sample at time ``t`` (s) with orientations ``quat1``, ``quat2`` (4,).

        ``gyr1``, ``gyr2`` (3,) rad/s, optional: the gyroscope samples, for the
        odometry (``gyro_odometry``), minus the bias the orientation estimate
        subtracted where it is known (``rec.gyr1 - rec.bias1``, as :meth:`run` uses).
        Call :meth:`reset` first (or :meth:`run`, to continue after its last sample).
        Returns the newest estimate and the samples that became final. Same numbers
        as :meth:`run`. ``t`` must increase from step to step; an all-NaN quaternion
        is a dropout.
        """
        who = "FixedLagSmoother.step"
        if self._axes is None:
            raise InputError(f"{who}: call reset(axis1, axis2) before the first step")
        n_w = int(self._st[0])
        last = self._wt[n_w - 1] if n_w else self._st[3]
        t = check_step_time(who, t, float(last) if self._st[1] else None)
        q1 = step_quat(who, "quat1", quat1)
        q2 = step_quat(who, "quat2", quat2)
        gyr1 = None if gyr1 is None else step_gyr(who, "gyr1", gyr1)
        gyr2 = None if gyr2 is None else step_gyr(who, "gyr2", gyr2)
        U, qd = self._odometry_step(t, q1[0], q2[0], gyr1, gyr2)
        self._quats.append((t, q1[0], q2[0], U))
        q2e = np.empty((1, 4))
        _turn(q2, np.array([U]), q2e)
        new_x, new_var, idx, xs, var = self._process(np.array([t]), q1, q2e, np.array([qd]))
        finals = [self._quats.popleft() for _ in range(idx.size)]
        fq1 = np.array([f[1] for f in finals]).reshape(-1, 4)
        fq2 = np.array([f[2] for f in finals]).reshape(-1, 4)
        fd = wrap_to_pi(xs[:, 0] + np.array([f[3] for f in finals]))
        d_new = float(wrap_to_pi(new_x[0, 0] + U))
        return FixedLagStep(
            t=t, delta=d_new, delta_std=float(np.sqrt(new_var[0])),
            angle=float(self._angle(q1, q2, np.array([d_new]))[0]),
            final_t=np.array([f[0] for f in finals]), final_delta=fd, final_delta_std=np.sqrt(var),
            final_angle=self._angle(fq1, fq2, fd) if idx.size else np.zeros(0),
        )

    def window(self) -> dict[str, Array]:
        """Current estimates of the samples not yet final: ``t``, ``delta`` (wrapped), ``delta_std``, ``index``."""
        n_w = int(self._st[0])
        idx = self._widx[:n_w].copy()
        # the samples of the window are those still queued (run() queues its window too)
        U = np.array([f[3] for f in self._quats][-n_w:] if n_w else [], dtype=float)
        du = self._wx[:n_w, 0] + U
        return {"t": self._wt[:n_w].copy(), "delta": wrap_to_pi(du), "delta_unwrapped": du,
                "rate": self._wx[:n_w, 1].copy(), "delta_std": np.sqrt(self._wvar[:n_w]), "index": idx}

    def min_duration(self) -> tuple[float, str]:
        """Duration (s) a recording needs for a fixed-lag estimate, and what needs it (see :func:`checked_run`)."""
        lag = float(self.params.lag)
        return lag, f"the {lag:g} s window (lag) of FixedLagSmoother: every sample is then still in it"

    @checked_run
    def run(self, rec: Recording) -> Estimate:
        """Run over a whole recording (needs ``quat1, quat2, axis1, axis2``)."""
        t0 = time.perf_counter()
        q1, q2, j1, j2 = require_orientations(rec, "FixedLagSmoother")
        self.reset(j1, j2)
        q1 = np.ascontiguousarray(q1)
        q2 = np.ascontiguousarray(q2)
        odo = uses_odometry(rec, self.params.gyro_odometry, "FixedLagSmoother")
        self._configure(odo)
        self._configured = True
        if odo:
            U, gaps = odometry_path(q1, rec.gyr1, q2, rec.gyr2, rec.t, rec.bias1, rec.bias2)
            q2e = np.empty_like(q2)
            _turn(q2, U, q2e)
        else:
            U, q2e, gaps = np.zeros(rec.n), q2, None
        new_x, new_var, idx, xs, var = self._process(rec.t, q1, q2e, interval_q_delta(self._spec, rec.n, gaps))
        # queue the window's samples as step() would have, so that step() can continue after run()
        self._quats = deque((float(rec.t[i]), q1[i], q2[i], float(U[i])) for i in self._widx[: int(self._st[0])])
        if odo:
            self._odo = (q1[-1], q2[-1], float(rec.t[-1]), float(U[-1]))
        n = rec.n
        du = np.full(n, np.nan)
        std = np.full(n, np.nan)
        rate = np.full(n, np.nan)
        du[idx] = xs[:, 0] + U[idx]
        std[idx] = np.sqrt(var)
        rate[idx] = xs[:, 1]
        w = self.window()
        du[w["index"]] = w["delta_unwrapped"]
        std[w["index"]] = w["delta_std"]
        rate[w["index"]] = w["rate"]
        delta = wrap_to_pi(du)
        d_new = wrap_to_pi(new_x[:, 0] + U)
        info = {
            "method": self.name, "params": self.params, "delta_unwrapped": du,
            "rate": rate if self._spec.dim == 2 else None, "odometry": U,
            "delta_newest": d_new, "delta_newest_std": np.sqrt(new_var),
            "angle_newest": self._angle(q1, q2, d_new),
            "n_final": int(idx.size), "solve_time": time.perf_counter() - t0,
        }
        return Estimate(t=rec.t, angle=self._angle(q1, q2, delta),
                        delta=delta, quat1=np.array(q1), quat2=correct(q2, delta), delta_std=std, info=info)
