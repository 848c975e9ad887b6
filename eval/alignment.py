"""Estimator-independent alignment of an optical reference to the IMU signals.

An optical motion-capture reference is not directly comparable with the IMU
signals: the marker body frame B of each rigid body is not exactly the sensor
frame S, and the reference is sampled with a small time lag relative to the
IMUs. This module estimates, from the raw gyroscope rates and the reference
orientations alone (no estimator output is used):

1. for each IMU the fixed rotation ``q_body_imu`` (S -> B), the least-squares
   rotation (Kabsch/SVD) between the gyroscope rates and the body-frame rates
   derived from consecutive reference quaternions, robustly re-weighted and
   restricted to moving samples (with a constant gyroscope bias fitted jointly);
2. one common sub-sample time lag of the reference (both rigid bodies share
   the optical system's clock), by minimising the rate residual of both IMUs
   over a lag grid with parabolic refinement, the reference being resampled at
   the shifted times by slerp; then the clock-rate difference (drift) of the
   optical clock against the IMUs', the lag growing linearly over the recording;
3. glitch samples: jumps of the reference that the gyroscope does not show,
   where the rate residual (as an orientation jump per sample interval)
   exceeds ``max(median + k * 1.4826 * MAD, glitch_min)``.

The aligned reference orientation of sensor i is

    q_ref_imu(t_k) = q_ref_body(t_k + lag + drift (t_k - t_mid)) * q_body_imu

(the reference body orientation resampled at the reference time of ``t_k`` and carried from S
to B by the fixed rotation), so ``lag > 0`` means the reference is late.

Timing convention
-----------------
The gyroscope sample ``g_k`` is taken as the mean rate over the interval
``(t_{k-1}, t_k]``, the convention of strapdown integration (vqf, qmt: the
orientation at sample k is the orientation at k-1 advanced by ``g_k * ts``).
The reference rate over that interval,
``to_rotvec(q_{k-1}^-1 q_k) / ts``, is compared with ``g_k``. With this
convention the aligned reference has the timing of orientations integrated
from the gyroscope, which is what the hinge angles of such estimators are
scored against. Treating ``g_k`` as an instantaneous rate at ``t_k`` instead
would shift the lag by half a sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from imujoint import Recording, Truth
from imujoint import quat as Q
from imujoint.angles import joint_angle
from imujoint.recording import InputError

__all__ = [
    "AlignmentParams",
    "ReferenceAlignment",
    "interval_rates",
    "resample_quat",
    "fit_rotation",
    "estimate_alignment",
    "aligned_recording",
    "align_reference",
    "axis_inclination",
]

Array = NDArray[np.float64]
_MAD_SCALE = 1.4826  # MAD -> standard deviation for normal data


@dataclass(frozen=True, kw_only=True)
class AlignmentParams:
    """Parameters of :func:`estimate_alignment`.

    Attributes
    ----------
    lag_max : float, s
        Largest lag magnitude searched. Default 0.06 s (three samples at 50 Hz).
    lag_step : float, s
        Step of the coarse lag grid, refined parabolically and then on a fine
        grid. Default 0.002 s.
    lag_tol : float, s
        Step of the fine lag grid around the coarse optimum. Default 0.0001 s.
    min_rate : float, rad/s
        Samples whose gyroscope rate norm is below this are not used to fit the
        rotation and lag (they carry no information about the rotation).
        Default 0.3 rad/s.
    outlier_k : float
        Rate residuals above ``median + outlier_k * 1.4826 * MAD`` are dropped
        from the rotation and lag fits. Default 5.
    glitch_k : float
        Rate residuals above ``median + glitch_k * 1.4826 * MAD`` mark reference
        glitches. Default 12.
    glitch_min : float, rad
        The glitch threshold, expressed as the orientation jump over one sample
        interval (rate residual times the interval), is at least this: smaller
        jumps do not matter for scoring. Default 0.04 rad (2.3 deg; 2 rad/s at 50 Hz).
    glitch_gap : int, samples
        Flagged intervals separated by at most this many samples form one
        glitch episode; the samples inside an episode are excluded. Default 5.
    fit_bias : bool
        Fit a constant gyroscope bias jointly with the rotation. Default True.
    fit_drift : bool
        Also fit a clock-rate difference between the reference and the IMUs (the lag then grows
        linearly in time, :attr:`ReferenceAlignment.drift`). Default True: the rig's optical clock runs
        85-150 ppm apart from the IMUs' (windowed lags), 10-25 ms over a trial, which a constant lag
        leaves as a time error of up to +-12 ms at the ends of the trial.
    drift_max : float
        Largest clock-rate difference searched (s/s). Default 1e-3 (1000 ppm).
    """

    lag_max: float = 0.06
    lag_step: float = 0.002
    lag_tol: float = 0.0001
    min_rate: float = 0.3
    outlier_k: float = 5.0
    glitch_k: float = 12.0
    glitch_min: float = 0.04
    glitch_gap: int = 5
    fit_bias: bool = True
    fit_drift: bool = True
    drift_max: float = 1e-3

    def __post_init__(self) -> None:
        for name, lo in (("lag_max", 0.0), ("lag_step", 0.0), ("lag_tol", 0.0), ("outlier_k", 0.0),
                         ("glitch_k", 0.0)):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > lo):
                raise ValueError(f"invalid {name}={v!r} (valid: ({lo}, inf))")
        for name in ("min_rate", "glitch_min", "drift_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"invalid {name}={v!r} (valid: [0, inf))")
        if self.lag_step > self.lag_max:
            raise ValueError(f"invalid lag_step={self.lag_step!r} (valid: (0, lag_max={self.lag_max!r}])")
        if not (isinstance(self.glitch_gap, int) and self.glitch_gap >= 1):
            raise ValueError(f"invalid glitch_gap={self.glitch_gap!r} (valid: integer >= 1)")


@dataclass(frozen=True, kw_only=True)
class ReferenceAlignment:
    """Result of :func:`estimate_alignment`.

    Attributes
    ----------
    q_body_imu1, q_body_imu2 : (4,)
        Fixed rotation from sensor i's frame to its reference body frame
        (w, x, y, z): ``q_ref_imu = q_ref_body * q_body_imu``.
    lag : float, s
        Common lag of the reference at the middle of the recording: the aligned reference at IMU
        time ``t`` is the reference resampled at ``t + lag + drift (t - t_mid)``
        (:meth:`reference_time`), ``t_mid`` the midpoint of the recording.
    glitch : (N,) bool
        Samples of the aligned reference excluded from scoring (reference glitches).
    bias1, bias2 : (3,) rad/s
        Constant gyroscope biases fitted with the rotations (zero if not fitted).
    residual_rms : (2,) rad/s
        RMS of the rate residual ``|w_ref - R (g - b)|`` per IMU after alignment,
        over the moving, non-outlier intervals.
    residual_rms_raw : (2,) rad/s
        The same with no rotation, no lag and no bias, over the same intervals.
    glitch_threshold : (2,) rad
        Threshold of the glitch detector per IMU, as an orientation jump over
        one sample interval (rate residual times the interval).
    lag_grid, lag_cost : (M,) s, (M,) (rad/s)^2
        The coarse lag grid and its mean squared rate residual (diagnostics).
    drift : float, s/s
        Clock-rate difference of the reference against the IMUs (0: a constant lag).
    """

    q_body_imu1: Array
    q_body_imu2: Array
    lag: float
    glitch: NDArray[np.bool_]
    bias1: Array
    bias2: Array
    residual_rms: Array
    residual_rms_raw: Array
    glitch_threshold: Array
    lag_grid: Array = field(repr=False)
    lag_cost: Array = field(repr=False)
    drift: float = 0.0

    def reference_time(self, t: ArrayLike) -> Array:
        """Reference time (N,) s of the IMU sample times ``t`` (N,): ``t + lag + drift (t - t_mid)``."""
        tt = np.asarray(t, dtype=float)
        return tt + self.lag + self.drift * (tt - 0.5 * (tt[0] + tt[-1]))

    @property
    def n_glitch(self) -> int:
        """Number of samples marked as reference glitches."""
        return int(np.count_nonzero(self.glitch))

    @property
    def mask(self) -> NDArray[np.bool_]:
        """(N,) bool: samples to score (the complement of :attr:`glitch`)."""
        return ~self.glitch

    def rotation_deg(self) -> tuple[float, float]:
        """Angles of ``q_body_imu1``, ``q_body_imu2`` in degrees (for reports)."""
        return float(np.degrees(Q.angle(self.q_body_imu1))), float(np.degrees(Q.angle(self.q_body_imu2)))


# --- building blocks ----------------------------------------------------------------------------------------------


def interval_rates(quat: ArrayLike, t: ArrayLike) -> Array:
    """Body-frame angular rate over each sample interval, (N-1, 3) rad/s.

    Row ``k`` is ``to_rotvec(q_k^-1 q_{k+1}) / (t_{k+1} - t_k)``: the constant
    body-frame rate that carries ``q_k`` (N, 4) to ``q_{k+1}``. NaN where either
    quaternion is NaN.
    """
    q = np.asarray(quat, dtype=float)
    tt = np.asarray(t, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4 or tt.shape != (q.shape[0],):
        raise InputError(f"interval_rates: expected quat (N, 4) and t (N,), got shapes {q.shape} and {tt.shape}")
    return Q.to_rotvec(Q.mul(Q.conj(q[:-1]), q[1:])) / np.diff(tt)[:, None]


def resample_quat(t: ArrayLike, quat: ArrayLike, t_new: ArrayLike) -> Array:
    """Orientations (M, 4) at times ``t_new`` (M,) s by slerp between the samples of ``quat`` (N, 4) at ``t`` (N,).

    Times outside ``[t[0], t[-1]]`` give NaN rows; a NaN neighbour gives NaN.
    """
    tt = np.asarray(t, dtype=float)
    q = np.asarray(quat, dtype=float)
    tn = np.asarray(t_new, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4 or tt.shape != (q.shape[0],) or tn.ndim != 1:
        raise InputError(
            f"resample_quat: expected t (N,), quat (N, 4), t_new (M,), got shapes {tt.shape}, {q.shape}, {tn.shape}"
        )
    if tt.size < 2:
        raise InputError(f"resample_quat: expected at least 2 samples, got {tt.size}")
    i = np.clip(np.searchsorted(tt, tn, side="right") - 1, 0, tt.size - 2)
    s = (tn - tt[i]) / (tt[i + 1] - tt[i])
    out = Q.slerp(q[i], q[i + 1], s)
    # exact samples stay exact (slerp at s = 0 is already, up to rounding)
    outside = (tn < tt[0] - 1e-12) | (tn > tt[-1] + 1e-12)
    out[outside] = np.nan
    return out


def fit_rotation(a: ArrayLike, b: ArrayLike, *, fit_bias: bool = False, iterations: int = 3) -> tuple[Array, Array]:
    """Least-squares rotation ``R`` (and bias ``c``) with ``a_k ~ R (b_k - c)``.

    Parameters
    ----------
    a, b : (K, 3)
        Paired vectors, e.g. reference body rates (rad/s) and gyroscope rates.
    fit_bias : bool
        Also fit a constant offset ``c`` (3,) of ``b`` (alternating Kabsch and
        mean; ``iterations`` rounds).
    iterations : int
        Rounds of the alternation when ``fit_bias`` is set.

    Returns
    -------
    q : (4,)
        Unit quaternion of ``R`` (w >= 0); it maps ``b``'s frame into ``a``'s.
    c : (3,)
        The offset (zeros if not fitted), in ``b``'s units.

    Notes
    -----
    Kabsch/SVD solution: ``H = sum b_k a_k^T = U S V^T``, ``R = V diag(1, 1, d) U^T``
    with ``d = sign det(V U^T)``.
    """
    A = np.asarray(a, dtype=float)
    B = np.asarray(b, dtype=float)
    if A.ndim != 2 or A.shape[1] != 3 or A.shape != B.shape:
        raise InputError(f"fit_rotation: expected a and b of one shape (K, 3), got {A.shape} and {B.shape}")
    if A.shape[0] < 3:
        raise InputError(f"fit_rotation: expected at least 3 vector pairs, got {A.shape[0]}")
    c = np.zeros(3)
    R = np.eye(3)
    for _ in range(iterations if fit_bias else 1):
        H = (B - c).T @ A
        U, _, Vt = np.linalg.svd(H)
        d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
        R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
        if fit_bias:
            c = np.mean(B - A @ R, axis=0)  # rows: R^T a_k
    return Q.from_matrix(R), c


def _robust_threshold(r: Array, k: float, floor: float = 0.0) -> float:
    med = float(np.median(r))
    mad = float(np.median(np.abs(r - med)))
    return max(med + k * _MAD_SCALE * mad, floor)


def _residual(w_ref: Array, g: Array, q: Array, c: Array) -> Array:
    """Rate residual norm ``|w_ref - R (g - c)|`` per interval, (K,)."""
    return np.linalg.norm(w_ref - Q.rotate(q, g - c), axis=1)


def _episodes(flag: Array, gap: int, n: int) -> NDArray[np.bool_]:
    """Samples inside glitch episodes from flagged intervals (N-1,) -> (N,) bool.

    Interval ``m`` lies between samples ``m`` and ``m + 1``. Flagged intervals at
    most ``gap`` apart form one episode ``[a, b]``; a jump away and back leaves
    the samples ``a+1 .. b`` wrong. A lone flagged interval (``a == b``) cannot
    tell which side is wrong: both samples ``a`` and ``a+1`` are marked.
    """
    out = np.zeros(n, dtype=bool)
    idx = np.flatnonzero(flag)
    if idx.size == 0:
        return out
    splits = np.flatnonzero(np.diff(idx) > gap) + 1
    for grp in np.split(idx, splits):
        a, b = int(grp[0]), int(grp[-1])
        if b > a:
            out[a + 1 : b + 1] = True
        else:
            out[a : a + 2] = True
    return out


def _grid_minimum(grid: Array, costs: Array, step: float) -> tuple[float, bool]:
    """Minimiser of ``costs`` over the uniform ``grid`` (spacing ``step``), refined by a parabola through
    the three points around it; the flag says whether the minimum lies inside the grid."""
    i = int(np.argmin(costs))
    x = float(grid[i])
    inner = 0 < i < grid.size - 1
    if inner:
        c0, c1, c2 = costs[i - 1 : i + 2]
        den = c0 - 2.0 * c1 + c2
        if den > 0:
            x = float(grid[i] + 0.5 * step * (c0 - c2) / den)
    return x, inner


def _check_rec(rec: Recording) -> tuple[Array, Array, Array, Array, Array]:
    if not isinstance(rec, Recording):
        raise InputError(f"estimate_alignment: expected an imujoint.Recording, got {type(rec).__name__}")
    rec.require("gyr1", "gyr2", who="estimate_alignment")
    if rec.truth is None or rec.truth.quat1 is None or rec.truth.quat2 is None:
        raise InputError("estimate_alignment: expected a Recording with truth.quat1 and truth.quat2 (the reference)")
    if rec.n < 10:
        raise InputError(f"estimate_alignment: expected at least 10 samples, got {rec.n}")
    assert rec.gyr1 is not None and rec.gyr2 is not None  # for type checkers; checked by require
    return rec.t, rec.gyr1, rec.gyr2, rec.truth.quat1, rec.truth.quat2


# --- estimation ---------------------------------------------------------------------------------------------------


def estimate_alignment(rec: Recording, params: AlignmentParams | None = None) -> ReferenceAlignment:
    """Estimate the reference-to-IMU rotations, the common lag and the glitch samples.

    Parameters
    ----------
    rec : Recording
        Needs ``gyr1, gyr2`` (N, 3) rad/s and ``truth.quat1, truth.quat2`` (N, 4),
        the reference orientations of the two rigid bodies (body -> world).
    params : AlignmentParams, optional
        Tuning; defaults as documented there.

    Returns
    -------
    ReferenceAlignment
        Rotations as quaternions, lag (s), glitch mask (N,), biases and residuals.

    Notes
    -----
    Only the gyroscope and the reference are used, never an estimator's output,
    so every estimator is scored against the same reference.
    """
    p = params or AlignmentParams()
    t, g1, g2, r1, r2 = _check_rec(rec)
    n = t.size
    gyr = (g1[1:], g2[1:])  # g_k is the mean rate over (t_{k-1}, t_k]: pairs with interval k-1
    refs = (r1, r2)

    t_mid = 0.5 * (t[0] + t[-1])

    def rates(lag: float, drift: float = 0.0) -> tuple[Array, Array]:
        tn = t + lag + drift * (t - t_mid)
        return tuple(interval_rates(resample_quat(t, r, tn), t) for r in refs)  # type: ignore[return-value]

    # 1) rotations at zero lag, robust: moving samples, iteratively dropping outliers
    w0 = rates(0.0)
    use: list[NDArray[np.bool_]] = []
    for w, g in zip(w0, gyr):
        ok = np.isfinite(w).all(1) & np.isfinite(g).all(1) & (np.linalg.norm(g, axis=1) > p.min_rate)
        if np.count_nonzero(ok) < 10:
            raise InputError(
                f"estimate_alignment: expected at least 10 moving samples (gyro rate > {p.min_rate} rad/s), "
                f"got {int(np.count_nonzero(ok))}"
            )
        inl = ok.copy()
        for _ in range(3):
            q, c = fit_rotation(w[inl], g[inl], fit_bias=p.fit_bias)
            res = _residual(w, g, q, c)
            thr = _robust_threshold(res[ok], p.outlier_k)
            inl = ok & (res <= thr)
        # guard against lag shifts moving a glitch into a neighbouring interval
        bad = ok & ~inl
        bad[1:] |= bad[:-1].copy()
        bad[:-1] |= bad[1:].copy()
        use.append(ok & ~bad)

    def cost(lag: float, drift: float = 0.0) -> float:
        w = rates(lag, drift)
        tot, cnt = 0.0, 0
        for wi, g, u in zip(w, gyr, use):
            u = u & np.isfinite(wi).all(1)
            q, c = fit_rotation(wi[u], g[u], fit_bias=p.fit_bias)
            res = _residual(wi[u], g[u], q, c)
            tot += float(np.sum(res * res))
            cnt += res.size
        return tot / cnt

    # 2) common lag: coarse grid, parabola, fine grid
    m = int(round(p.lag_max / p.lag_step))
    grid = np.arange(-m, m + 1) * p.lag_step
    costs = np.array([cost(float(x)) for x in grid])
    lag, inner = _grid_minimum(grid, costs, p.lag_step)
    if not inner:
        raise InputError(
            f"estimate_alignment: expected the reference lag within +-{1e3 * p.lag_max:g} ms, got the smallest rate "
            f"residual at the edge of that range ({1e3 * lag:+g} ms): the reference is further out of step; "
            "widen AlignmentParams(lag_max=...) or score without alignment"
        )
    fine = lag + np.arange(-10, 11) * p.lag_tol
    lag, _ = _grid_minimum(fine, np.array([cost(float(x)) for x in fine]), p.lag_tol)
    drift = 0.0
    if p.fit_drift:
        # clock-rate difference: a coarse grid whose step moves the ends of the recording by lag_step, a fine
        # one (ends by lag_tol), then the lag again at that drift (they barely interact: the drift turns about
        # the middle)
        half = max(0.5 * float(t[-1] - t[0]), 1e-9)
        step = p.lag_step / half
        md = max(int(math.ceil(p.drift_max / step)), 1)
        dgrid = np.arange(-md, md + 1) * step
        drift, _ = _grid_minimum(dgrid, np.array([cost(lag, float(d)) for d in dgrid]), step)
        fstep = p.lag_tol / half
        nf = int(math.ceil(step / fstep))
        dgrid = drift + np.arange(-nf, nf + 1) * fstep
        drift, _ = _grid_minimum(dgrid, np.array([cost(lag, float(d)) for d in dgrid]), fstep)
        lag, _ = _grid_minimum(fine, np.array([cost(float(x), drift) for x in fine]), p.lag_tol)

    # 3) final rotations at the lag, residuals and glitches
    w_lag = rates(lag, drift)
    qs, cs, rms, rms_raw, thrs = [], [], [], [], []
    glitch = np.zeros(n, dtype=bool)
    for w, g, u, w_raw in zip(w_lag, gyr, use, w0):
        u = u & np.isfinite(w).all(1)
        q, c = fit_rotation(w[u], g[u], fit_bias=p.fit_bias)
        res = _residual(w, g, q, c)
        jump = res * np.diff(t)  # rad per interval
        fin = np.isfinite(jump)
        thr = _robust_threshold(jump[fin], p.glitch_k, p.glitch_min)
        glitch |= _episodes(fin & (jump > thr), p.glitch_gap, n)
        qs.append(q)
        cs.append(c)
        thrs.append(thr)
        rms.append(float(np.sqrt(np.mean(res[u] ** 2))))
        raw = np.linalg.norm(w_raw[u] - g[u], axis=1)
        rms_raw.append(float(np.sqrt(np.nanmean(raw**2))))
    return ReferenceAlignment(
        q_body_imu1=qs[0], q_body_imu2=qs[1], lag=lag, glitch=glitch, bias1=cs[0], bias2=cs[1],
        residual_rms=np.array(rms), residual_rms_raw=np.array(rms_raw), glitch_threshold=np.array(thrs),
        lag_grid=grid, lag_cost=costs, drift=drift,
    )


def axis_inclination(quat: ArrayLike, axis: ArrayLike) -> Array:
    """Angle (N,) rad between the joint axis ``axis`` (3,) of a sensor and the vertical line.

    ``quat`` (N, 4) is the sensor orientation in a z-up frame; 0 means the axis
    points straight up or down, pi/2 that it is horizontal.
    """
    j = Q.rotate(np.asarray(quat, dtype=float), np.asarray(axis, dtype=float))
    return np.arccos(np.clip(np.abs(j[..., 2]) / np.linalg.norm(j, axis=-1), 0.0, 1.0))


def aligned_recording(rec: Recording, alignment: ReferenceAlignment, *, nan_glitches: bool = True) -> Recording:
    """A copy of ``rec`` whose truth is the aligned reference.

    ``truth.quat_i`` becomes ``q_ref_body_i(t') * q_body_imu_i``, ``t'`` the reference time
    (:meth:`ReferenceAlignment.reference_time`: ``t + lag`` with the clock drift) (slerp
    resampling; NaN rows where ``t + lag`` leaves the recording), ``truth.angle``
    is recomputed with :func:`imujoint.angles.joint_angle` and the recording's
    axes, ``truth.axis_inclination`` is the inclination of sensor 1's joint axis
    (rad, 0 = vertical). With ``nan_glitches`` the glitch samples are NaN in all
    truth fields, so any metric skips them. ``meta["alignment"]`` holds the
    alignment.
    """
    t, _, _, r1, r2 = _check_rec(rec)
    if alignment.glitch.shape != (rec.n,):
        raise InputError(
            f"aligned_recording: expected an alignment for {rec.n} samples, got a glitch mask of shape "
            f"{alignment.glitch.shape}"
        )
    rec.require("axis1", "axis2", who="aligned_recording")
    tr = alignment.reference_time(t)
    q1 = Q.mul(resample_quat(t, r1, tr), alignment.q_body_imu1)
    q2 = Q.mul(resample_quat(t, r2, tr), alignment.q_body_imu2)
    if nan_glitches:
        q1[alignment.glitch] = np.nan
        q2[alignment.glitch] = np.nan
    ang = joint_angle(q1, q2, rec.axis1, rec.axis2)
    incl = axis_inclination(q1, rec.axis1)
    truth = Truth(angle=ang, quat1=q1, quat2=q2, axis_inclination=incl, delta=None)
    return rec.replace(truth=truth, meta=dict(rec.meta, alignment=alignment))


def align_reference(rec: Recording, params: AlignmentParams | None = None,
                    *, nan_glitches: bool = True) -> tuple[Recording, ReferenceAlignment]:
    """:func:`estimate_alignment` and :func:`aligned_recording` in one call."""
    al = estimate_alignment(rec, params)
    return aligned_recording(rec, al, nan_glitches=nan_glitches), al
