"""Joint-axis identification for a hinge: :func:`estimate_hinge_axes`.

Two methods, one result type ``(axis1, axis2, info)``:

``"gyro"``
    From the raw gyroscopes alone (no magnetometer, no orientation, no starting
    guess). For a hinge, ``w2 = R21(t) w1 + dtheta/dt j2`` in sensor-2 coordinates, so
    the rate components perpendicular to the axis have equal norms,
    ``|j1 x w1| = |j2 x w2|`` (Seel, Schauer, Raisch 2012). The axes are the
    robust (Huber, threshold chosen from the data) nonlinear least-squares solution of
    that residual on the unit spheres (analytic Jacobian, each axis in a tangent chart
    around its current value), started from a linear relaxation (below) and from the
    pairs of sensor coordinate axes; the best cost wins. Two solvers of the same
    residual (:mod:`estimators.axes_kernels` holds it once): ``solver="compiled"``
    (default; Levenberg-Marquardt compiled with numba, the starts first screened into
    their basins on a subsample) and ``solver="reference"``
    (``scipy.optimize.least_squares`` from every start); they agree to 1e-6 rad (tested;
    measured 4e-10 rad or less) wherever the axes are identifiable (an axis with
    ``uncertainty_deg`` inf lies in a flat valley of the cost, where the two may stop at
    different points), speed in ``benchmarks/bench_axes.py``.
    The residual cannot tell either axis from its negative:

    - *relative sign* (both axes pointing the same way across the joint), from the
      data: with consistent signs, the rate components perpendicular to the axis,
      written as complex numbers ``z1``, ``z2`` in right-handed bases about ``j1`` and
      ``j2``, satisfy ``z2 = exp(-i theta) z1 exp(i c)``, so the phase of
      ``z2 conj(z1)`` turns at ``-dtheta/dt = j1.w1 - j2.w2``. With ``j2`` flipped the
      phase does not follow the rate. The sign whose phase increments match the
      rates (median absolute mismatch) wins; ``info["sign_margin"]`` is the ratio
      of the two mismatches. Where that test is weak (planar motion: the rates have
      no component perpendicular to the axis), the accelerometers decide if present:
      the specific force along the axis is nearly equal in both sensors
      (``corr(j1.a1, j2.a2)`` near +1 with consistent signs, near -1 with ``j2``
      flipped), ``info["acc_correlation"]``; ``info["sign_source"]`` says which test decided;
    - *global sign* (documented convention): the component of largest magnitude
      of ``axis1`` is positive (both axes flip together, which flips the hinge
      angle's sign only).

    Time convention: both gyroscopes are sampled at the same instants ``rec.t``;
    sample ``k`` of one sensor is paired with sample ``k`` of the other, and a row
    where either is a dropout (NaN) is left out. Sample ``k`` is read as the mean
    rate over ``(t[k-1], t[k]]`` (an IMU's delta angle, the convention of vqf and of
    :mod:`sim`), i.e. the interval rotation ``d = exp(w dt)``. For it the
    constraint holds exactly in chord form: ``j2 . (d2 j2) = j1 . (d1 j1)`` (the axis
    is carried equally far by each segment's interval rotation), which is
    ``|j1 x c1| = |j2 x c2|`` for the chord rates ``c = w * 2 sin(|w| dt / 2) / (|w| dt)``.
    The fit uses the chord rates (a relative change of ``(|w| dt)^2 / 24``: 4e-6 at
    1 rad/s and 100 Hz); for instantaneous rates the error of that reading is of
    the same order. The phase test compares the phase
    increment over ``(t[k-1], t[k]]`` with the mean of the rates of samples ``k-1``
    and ``k``.

    Linear relaxation: ``|j x w|^2 = |w|^2 - w^T (j j^T) w`` is linear in the
    symmetric matrices ``J_i = j_i j_i^T``; with ``trace J_i = 1`` (which removes
    the one-parameter family ``(1 - c) J + c I`` that also fits) the squared
    constraint is a linear least-squares problem in ten unknowns, and the principal
    eigenvectors of its ``J_i`` start the nonlinear fit.

``"orientation"``
    The principal-axis method of :func:`hinge_axes` on orientations in one common
    frame: it starts from the ``gyro`` estimate (or the given axes), runs the
    :class:`~estimators.heading_smoother.HeadingSmoother` with them to put sensor 2
    into the frame of sensor 1, and identifies the axes from the corrected relative
    orientation. Needs ``quat1, quat2``.

``"auto"``
    ``gyro`` when the recording has both gyroscopes, else ``orientation``. The gyro
    fit is the more accurate on the rig (docs/axes.md): the orientations carry the
    fusion's relative tilt error (about 1 deg on the rig).

Quality (``info``): ``residual_rms`` (rad/s, of the fitted constraint),
``excitation`` (rad/s: the square root of the smallest eigenvalue of the mean
Gauss-Newton information per sample, i.e. how fast the residual grows per radian of
axis error in the worst direction), ``uncertainty_deg`` (2,) the standard deviation
of each axis direction in degrees (square root of the trace of its block of a
sandwich covariance ``H^-1 S H^-1`` with the Huber weights, ``S`` summed over lags
with Bartlett weights up to the residual's correlation length, so that serially
correlated errors are not counted as independent samples), ``warnings`` (list of
str) for insufficient excitation: a segment at rest, too little joint motion,
motion about the joint axis only (e.g. the axis permanently vertical).

References
----------
T. Seel, T. Schauer, J. Raisch, "Joint axis and position estimation from inertial
measurement data by exploiting kinematic constraints", IEEE CCA 2012,
doi:10.1109/CCA.2012.6402423.
F. Olsson, M. Kok, T. Seel, K. Halvorsen, "Robust plug-and-play joint axis
estimation using inertial sensors", Sensors 20(12), 2020, doi:10.3390/s20123534.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import scipy.optimize
from numpy.typing import ArrayLike, NDArray

from imujoint import Recording
from imujoint.angles import correct
from imujoint.checks import is_real
from imujoint.recording import InputError
from imujoint.stats import median

from . import axes_kernels as K
from .base import check_params_field

__all__ = [
    "AxesFirst",
    "AxisParams",
    "METHODS",
    "SOLVERS",
    "estimate_hinge_axes",
    "gyro_hinge_axes",
    "hinge_axes",
    "sign_convention",
    "angle_between_deg",
]

Array = NDArray[np.float64]

#: Valid ``method`` values of :func:`estimate_hinge_axes`.
METHODS = ("auto", "gyro", "orientation")

#: Valid ``solver`` values of :class:`AxisParams`.
SOLVERS = ("compiled", "reference")

#: Samples (evenly spread) on which every start is fitted before the full-data refinement from the best.
MULTISTART_SAMPLES = 2000

#: Compiled solver: samples (evenly spread among those) on which the starts are first screened into their basins.
SCREEN_SAMPLES = 500

#: Step (rad) below which a screening solve stops.
SCREEN_XTOL = 1e-6

_MAD = 1.4826  # MAD -> standard deviation for normal data


@dataclass(frozen=True, kw_only=True)
class AxisParams:
    """Parameters of :func:`estimate_hinge_axes`.

    Attributes
    ----------
    rest_rate : float, rad/s
        A sensor whose RMS angular rate is below this counts as at rest (its axis
        is not identifiable from its gyroscope). Default 0.1 rad/s (5.7 deg/s): well
        above the noise and bias of MEMS gyroscopes (about 1 deg/s), well below any
        deliberate motion.
    min_joint_rate : float, rad/s
        RMS hinge-angle rate ``|j2.w2 - j1.w1|`` below this counts as too little joint
        motion (the two segments then move as one body and the axis is free in its
        plane). Default 0.1 rad/s.
    min_perpendicular : float
        RMS of ``|j1 x w1|`` below this fraction of the RMS of ``|w1|``: the segments
        turn about the joint axis only (planar motion, e.g. the axis stays vertical),
        the relative sign is undetermined. Default 0.05.
    vertical_deg : float, deg
        With accelerometers: the joint axis counts as vertical when within this
        angle of the (1 s moving-average) accelerometer direction. Default 10 deg, the
        project's "near vertical" (``eval.metrics.NEAR_VERTICAL_DEG``), where the heading
        correction also loses its information.
    vertical_fraction : float
        Warn when the axis is vertical in more than this fraction of the samples.
        Default 0.9.
    max_uncertainty_deg : float, deg
        Warn when an axis' uncertainty exceeds this. Default 5 deg.
    sign_margin : float
        The rate-phase test decides the relative sign when the wrong sign's mismatch is
        at least this many times the right one's. Default 1.5 (rich motion gives 10-20,
        random signs about 1).
    acc_correlation : float
        Otherwise the accelerometers decide when ``|corr(j1.a1, j2.a2)|`` is at least
        this. Default 0.5.
    huber_k : tuple of float
        Candidate Huber thresholds in units of the residuals' robust standard deviation
        (1.4826 MAD); ``inf`` is plain least squares. The fit is made with each, and the
        one whose sandwich covariance has the smallest trace is kept (adaptive
        M-estimation: the data say how heavy their tails are). Default (1, 1.345, 2, 3,
        inf); 1.345 is Huber's 95 %-efficiency choice under normal errors. On the rig
        the small thresholds win, in simulation (normal noise) the large ones.
    robust_rounds : int
        Rounds of re-estimating the residual scale (for the Huber threshold) and
        refitting, per candidate threshold. Default 2.
    orientation_rounds : int
        ``orientation`` method: rounds of heading smoothing and principal-axis fit.
        Default 1 (more rounds do not improve the axes on the rig; docs/smoothers.md).
    min_rotation : float, rad
        ``orientation`` method: samples turned by more than this from the mean
        relative orientation enter the principal-axis fit. Default 0.3.
    solver : {"compiled", "reference"}
        ``gyro`` method: ``compiled`` (default) fits with the compiled Levenberg-Marquardt of
        :mod:`estimators.axes_kernels` and sums the covariance's few lags directly;
        ``reference`` with ``scipy.optimize.least_squares`` and FFTs. Both evaluate the
        same residual and Jacobian (:func:`estimators.axes_kernels.residual_rows`) and
        agree to 1e-6 rad where the axes are identifiable (tested; speed:
        ``benchmarks/bench_axes.py``).
    """

    rest_rate: float = 0.1
    min_joint_rate: float = 0.1
    min_perpendicular: float = 0.05
    vertical_deg: float = 10.0
    vertical_fraction: float = 0.9
    max_uncertainty_deg: float = 5.0
    sign_margin: float = 1.5
    acc_correlation: float = 0.5
    huber_k: tuple[float, ...] = (1.0, 1.345, 2.0, 3.0, math.inf)
    robust_rounds: int = 2
    orientation_rounds: int = 1
    min_rotation: float = 0.3
    solver: str = "compiled"

    def __post_init__(self) -> None:
        for name in ("rest_rate", "min_joint_rate", "min_perpendicular", "max_uncertainty_deg", "min_rotation"):
            check_params_field(name, getattr(self, name), 0.0, math.inf)
        check_params_field("vertical_deg", self.vertical_deg, 0.0, 90.0)
        check_params_field("vertical_fraction", self.vertical_fraction, 0.0, 1.0)
        check_params_field("sign_margin", self.sign_margin, 1.0, math.inf, lo_open=False)
        check_params_field("acc_correlation", self.acc_correlation, 0.0, 1.0)
        k = self.huber_k
        if not isinstance(k, tuple) or not k or not all(is_real(x) and x > 0 for x in k):
            raise ValueError(f"invalid huber_k={k!r} (valid: a non-empty tuple of numbers > 0, inf allowed)")
        if self.solver not in SOLVERS:
            raise ValueError(f'invalid solver="{self.solver}" (valid: {", ".join(SOLVERS)})')
        for name in ("robust_rounds", "orientation_rounds"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"invalid {name}={v!r} (valid: integer >= 1)")


# --- small geometry -----------------------------------------------------------------------------------------------


def _unit(v: ArrayLike) -> Array:
    a = np.asarray(v, dtype=float)
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def _tangent(b: Array) -> Array:
    """Orthonormal basis (3, 2) of the plane perpendicular to unit ``b``, right-handed about ``b``
    (:func:`estimators.axes_kernels.tangent`)."""
    return K.tangent(np.ascontiguousarray(b, dtype=float))


def angle_between_deg(a: ArrayLike, b: ArrayLike) -> float:
    """Angle (deg) between two directions (3,), sign included (antiparallel = 180)."""
    u, v = _unit(a), _unit(b)
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(u, v)), float(u @ v))))


def sign_convention(axis1: ArrayLike, axis2: ArrayLike) -> tuple[Array, Array]:
    """Both axes flipped together if needed so that ``axis1``'s component of largest magnitude is positive."""
    a1, a2 = _unit(axis1), _unit(axis2)
    s = 1.0 if a1[int(np.argmax(np.abs(a1)))] >= 0 else -1.0
    return s * a1, s * a2


# --- the gyroscope constraint --------------------------------------------------------------------------------------


_NO_D = np.zeros((3, 2))


def _chord(w: Array, dt: Array) -> Array:
    """Chord rates ``w * 2 sin(|w| dt / 2) / (|w| dt)`` (n, 3) of interval-mean rates ``w`` (n, 3), ``dt`` (n,) s
    (:func:`estimators.axes_kernels.chord_rates`)."""
    return K.chord_rates(np.ascontiguousarray(w, dtype=float), np.ascontiguousarray(dt, dtype=float))


def _residual(j1: Array, j2: Array, w1: Array, w2: Array) -> Array:
    """``|j1 x w1| - |j2 x w2|`` (n,) (:func:`estimators.axes_kernels.residual_rows`)."""
    return K.residual_rows(np.ascontiguousarray(j1, dtype=float), np.ascontiguousarray(j2, dtype=float), _NO_D,
                           _NO_D, w1, w2, False)[0]


class _Chart:
    """Both axes as ``normalize(b_i + T_i x_i)``, ``x = (x1, x2)`` (4,) about base axes ``b1, b2``."""

    def __init__(self, b1: Array, b2: Array) -> None:
        self.b = (_unit(b1), _unit(b2))
        self.T = (_tangent(self.b[0]), _tangent(self.b[1]))

    def axes(self, x: Array) -> tuple[Array, Array]:
        return (_unit(self.b[0] + self.T[0] @ x[:2]), _unit(self.b[1] + self.T[1] @ x[2:]))

    def jac_axes(self, x: Array) -> tuple[Array, Array]:
        """d j_i / d x_i, each (3, 2)."""
        out = []
        for i, xi in enumerate((x[:2], x[2:])):
            y = self.b[i] + self.T[i] @ xi
            r = np.linalg.norm(y)
            j = y / r
            out.append((np.eye(3) - np.outer(j, j)) @ self.T[i] / r)
        return out[0], out[1]

    def fun(self, x: Array, w1: Array, w2: Array) -> Array:
        j1, j2 = self.axes(x)
        return _residual(j1, j2, w1, w2)

    def jac(self, x: Array, w1: Array, w2: Array) -> Array:
        return self.rows(x, w1, w2)[1]

    def rows(self, x: Array, w1: Array, w2: Array) -> tuple[Array, Array]:
        """Residuals (n,) and Jacobian (n, 4) at ``x`` in one pass."""
        j1, j2 = self.axes(x)
        D1, D2 = self.jac_axes(x)
        return K.residual_rows(j1, j2, np.ascontiguousarray(D1), np.ascontiguousarray(D2), w1, w2, True)


def _linear_start(w1: Array, w2: Array) -> tuple[Array, Array]:
    """Principal eigenvectors of ``J1, J2`` of the linear relaxation (module docstring)."""
    def quad(w: Array) -> Array:  # coefficients of (Jxx, Jyy, Jxy, Jxz, Jyz) in w^T J w with Jzz = 1 - Jxx - Jyy
        x, y, z = w[:, 0], w[:, 1], w[:, 2]
        return np.column_stack([x * x - z * z, y * y - z * z, 2 * x * y, 2 * x * z, 2 * y * z]), z * z

    A1, c1 = quad(w1)
    A2, c2 = quad(w2)
    # |w1|^2 - w1^T J1 w1 = |w2|^2 - w2^T J2 w2  ->  A1 p1 - A2 p2 = |w1|^2 - |w2|^2 - c1 + c2
    A = np.hstack([A1, -A2])
    b = np.sum(w1 * w1, axis=1) - np.sum(w2 * w2, axis=1) - c1 + c2
    scale = np.maximum(np.sum(w1 * w1, axis=1) + np.sum(w2 * w2, axis=1), 1e-6)  # equal weight per sample
    As, bs = A / scale[:, None], b / scale
    N = As.T @ As
    # the normal equations (10 x 10; a start of the fit, which refines it): 0.6 ms against 60 ms for an SVD
    # least-squares solve at 15,000 samples here; lstsq where they are (nearly) singular (too little motion)
    if np.linalg.cond(N) < 1e10:
        p = np.linalg.solve(N, As.T @ bs)
    else:
        p = np.linalg.lstsq(As, bs, rcond=None)[0]
    axes = []
    for q in (p[:5], p[5:]):
        J = np.array([[q[0], q[2], q[3]], [q[2], q[1], q[4]], [q[3], q[4], 1.0 - q[0] - q[1]]])
        axes.append(np.linalg.eigh(J)[1][:, -1])
    return axes[0], axes[1]


def _starts(w1: Array, w2: Array) -> list[tuple[Array, Array]]:
    """Deterministic starts: the linear relaxation, then every pair of sensor coordinate axes."""
    out = [_linear_start(w1, w2)]
    eye = np.eye(3)
    out += [(eye[a], eye[b]) for a in range(3) for b in range(3)]
    return out


def _solve(j1: Array, j2: Array, w1: Array, w2: Array, f_scale: float | None, solver: str = "compiled"
           ) -> tuple[Array, Array, int]:
    """Huber least squares (plain with ``f_scale=None``) from ``(j1, j2)``: the axes and the residual evaluations.

    ``solver="compiled"``: :func:`estimators.axes_kernels.solve`. ``"reference"``:
    ``scipy.optimize.least_squares`` (trf, analytic Jacobian) in the chart about the start,
    re-charted at the solution until it stays near the chart's base.
    """
    if solver == "compiled":
        a, b, nfev = K.solve(np.ascontiguousarray(j1, dtype=float), np.ascontiguousarray(j2, dtype=float), w1, w2,
                             math.inf if f_scale is None else float(f_scale), K.XTOL)
        return a, b, int(nfev)
    nfev = 0
    for _ in range(4):
        ch = _Chart(j1, j2)
        res = scipy.optimize.least_squares(ch.fun, np.zeros(4), jac=ch.jac, args=(w1, w2),
                                           loss="linear" if f_scale is None else "huber",
                                           f_scale=1.0 if f_scale is None else f_scale, method="trf", x_scale=1.0,
                                           xtol=1e-10, ftol=1e-12, gtol=1e-12, max_nfev=50)
        nfev += int(res.nfev)
        j1, j2 = ch.axes(res.x)
        if np.linalg.norm(res.x) < 1e-3:
            break
    return j1, j2, nfev


def _bartlett_lags(psi: Array, solver: str = "compiled") -> int:
    """Correlation length (samples) of the residual sequence: first lag with autocorrelation <= 0.05.

    ``compiled``: direct sums over the lags up to :data:`~estimators.axes_kernels.MAX_DIRECT_LAGS`
    (the FFT beyond); ``reference``: the autocorrelation of every lag by FFT.
    """
    if solver == "compiled":
        L = int(K.lag_correlation_length(np.ascontiguousarray(psi, dtype=float), K.MAX_DIRECT_LAGS))
        if L >= 0:
            return L
    n = psi.size
    x = psi - psi.mean()
    v = float(x @ x)
    if n < 4 or v <= 0:
        return 0
    m = min(n // 4, 2000)
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[: m + 1] / v
    below = np.flatnonzero(ac[1:] <= 0.05)
    return int(below[0]) + 1 if below.size else m


def _bartlett_cross(s: Array, m: int, solver: str = "compiled") -> Array:
    """``sum_{l=1..m} (1 - l / (m + 1)) C_l`` (4, 4) with ``C_l[a, b] = sum_k s[k + l, a] s[k, b]``, ``s`` (n, 4).

    ``compiled``: running sums, O(n) for any ``m`` (:func:`estimators.axes_kernels.bartlett_cross`);
    ``reference``: every lag by FFT.
    """
    if solver == "compiled":
        return K.bartlett_cross(np.ascontiguousarray(s), m)
    n2 = 1 << int(math.ceil(math.log2(2 * s.shape[0])))
    F = np.fft.rfft(s, n2, axis=0)
    C = np.fft.irfft(F[:, :, None] * np.conj(F[:, None, :]), n2, axis=0)[1:m + 1]  # every lag at once
    wgt = 1.0 - np.arange(1, m + 1) / (m + 1)
    return np.einsum("l,lab->ab", wgt, C)


def _covariance(j1: Array, j2: Array, w1: Array, w2: Array, f_scale: float, solver: str = "compiled"
                ) -> tuple[Array, Array, int, Array, Array]:
    """Sandwich covariance (4, 4) of the chart coordinates at unit ``j1, j2``, the information matrix (4, 4), the lag
    window, the residuals (n,) and the Gauss-Newton matrix ``J^T J`` (4, 4) of all samples.

    ``compiled``: every term in one pass (:func:`estimators.axes_kernels.sandwich_rows`; its residuals are those
    of :func:`_residual` at ``j1, j2``, bitwise); ``reference``: from the Jacobian rows of the chart about
    ``j1, j2`` (:meth:`_Chart.rows`) in numpy.
    """
    if solver == "compiled":
        r, psi, s, H, S, G = K.sandwich_rows(np.ascontiguousarray(j1, dtype=float),
                                             np.ascontiguousarray(j2, dtype=float), w1, w2, float(f_scale))
    else:
        r, J = _Chart(j1, j2).rows(np.zeros(4), w1, w2)
        inl = np.abs(r) <= f_scale
        psi = np.clip(r, -f_scale, f_scale)
        H = (J[inl].T @ J[inl])
        s = J * psi[:, None]
        S = s.T @ s
        G = J.T @ J
    L = _bartlett_lags(psi, solver)
    m = min(2 * L, s.shape[0] - 1)  # Bartlett window of width twice the correlation length
    if m > 0:
        Cw = _bartlett_cross(s, m, solver)
        S = S + Cw + Cw.T
    Hi = np.linalg.pinv(H)
    return Hi @ S @ Hi, H, L, r, G


def _same(a1: Array, a2: Array, b1: Array, b2: Array) -> bool:
    """Whether two solutions are the same minimum (both axes within 1e-3 rad, up to sign)."""
    return abs(a1 @ b1) >= math.cos(1e-3) and abs(a2 @ b2) >= math.cos(1e-3)


def _multistart(starts: list[tuple[Array, Array]], v1: Array, v2: Array, solver: str
                ) -> tuple[Array, Array, int, int]:
    """Plain least squares from every start on ``v1, v2``: the best solution, ``minima`` and the evaluations.

    ``minima`` is 1 plus the number of starts that end elsewhere than the best solution.
    ``reference``: every start solved on ``v1, v2``. ``compiled``: every start first
    converged (to 1e-6 rad) on every ``len(v1) // SCREEN_SAMPLES``-th sample, the starts
    that end together counted as one, and only those distinct screened solutions solved
    on ``v1, v2``; the same solution and count wherever two starts that share a basin on
    the screen share it on ``v1, v2``.
    """
    groups: list[tuple[Array, Array, int]] = [(a, b, 1) for a, b in starts]
    nfev = 0
    step = v1.shape[0] // SCREEN_SAMPLES
    if solver == "compiled" and step > 1:
        s1, s2 = np.ascontiguousarray(v1[::step]), np.ascontiguousarray(v2[::step])
        groups = []
        for a, b in starts:
            c1, c2, k = K.solve(a, b, s1, s2, math.inf, SCREEN_XTOL)
            nfev += int(k)
            for i, (g1, g2, cnt) in enumerate(groups):
                if _same(c1, c2, g1, g2):
                    groups[i] = (g1, g2, cnt + 1)
                    break
            else:
                groups.append((c1, c2, 1))
    sols = []
    for a, b, cnt in groups:
        s1, s2, k = _solve(a, b, v1, v2, None, solver)
        nfev += k
        r = _residual(s1, s2, v1, v2)
        sols.append((float(r @ r), s1, s2, cnt))
    sols.sort(key=lambda s: s[0])
    j1, j2 = sols[0][1], sols[0][2]
    minima = 1 + sum(cnt for _, a, b, cnt in sols[1:] if not _same(a, b, j1, j2))
    return j1, j2, minima, nfev


def _relative_sign(j1: Array, j2: Array, w1: Array, w2: Array, dt: Array, pair: NDArray[np.bool_]
                   ) -> tuple[float, float, int]:
    """+1 or -1 for ``j2``, the mismatch ratio (wrong / right), and the samples used (module docstring;
    :func:`estimators.axes_kernels.phase_mismatches`)."""
    e_plus, e_minus, n = K.phase_mismatches(np.ascontiguousarray(j1, dtype=float),
                                            np.ascontiguousarray(j2, dtype=float), w1, w2,
                                            np.ascontiguousarray(dt, dtype=float), pair)
    mism = [median(e_plus), median(e_minus)]
    if n < 20 or not all(math.isfinite(m) for m in mism):
        return math.nan, math.nan, n
    sign = 1.0 if mism[0] <= mism[1] else -1.0
    lo, hi = min(mism), max(mism)
    return sign, (hi / lo if lo > 0 else math.inf), n


def gyro_hinge_axes(t: ArrayLike, gyr1: ArrayLike, gyr2: ArrayLike, acc1: ArrayLike | None = None,
                    acc2: ArrayLike | None = None, params: AxisParams | None = None
                    ) -> tuple[Array, Array, dict[str, Any]]:
    """Hinge axes (3,), (3,) in the sensor frames from the gyroscopes; see the module docstring.

    Parameters
    ----------
    t : (N,) s
        Common sample times of both gyroscopes.
    gyr1, gyr2 : (N, 3) rad/s
        Angular rates in the sensor frames; all-NaN rows are dropouts.
    acc1, acc2 : (N, 3) m/s^2, optional
        For the relative sign where the rate phase cannot tell it, and the "axis
        vertical" check; not used in the fit.
    params : AxisParams, optional

    Returns
    -------
    axis1, axis2 : (3,)
        Unit axes, relative sign from the data, global sign by :func:`sign_convention`.
    info : dict
        ``method``, ``residual_rms`` rad/s, ``excitation`` rad/s, ``uncertainty_deg`` (2,),
        ``covariance`` (4, 4) rad^2 (tangent coordinates of both axes), ``samples``,
        ``starts``, ``minima`` (1 + the starts that end away from the best solution), ``sign_margin``,
        ``sign_samples``, ``sign_source``, ``acc_correlation``, ``correlation_lags``,
        ``huber_k`` (the threshold chosen, robust stds), ``huber_scale`` rad/s,
        ``joint_rate_rms`` rad/s, ``rate_rms`` (2,) rad/s, ``nfev``, ``warnings``
        (list of str), ``solve_time`` s.
    """
    t0 = time.perf_counter()
    p = AxisParams() if params is None else params
    tt = np.asarray(t, dtype=float)
    g1, g2 = np.asarray(gyr1, dtype=float), np.asarray(gyr2, dtype=float)
    ok = np.isfinite(g1).all(axis=1) & np.isfinite(g2).all(axis=1)
    n = int(ok.sum())
    if n < 10:
        raise InputError(f"estimate_hinge_axes: expected at least 10 samples where both gyroscopes are finite, "
                         f"got {n}")
    dt_all = np.diff(tt, prepend=tt[0] - (median(np.diff(tt)) if tt.size > 1 else 1.0))
    w1, w2 = _chord(g1[ok], dt_all[ok]), _chord(g2[ok], dt_all[ok])
    warnings: list[str] = []

    # plain least squares from every start on at most MULTISTART_SAMPLES evenly spread samples (fast Gauss-Newton
    # convergence into the basins), then Huber rounds on all samples from the best
    sub = slice(None, None, max(1, n // MULTISTART_SAMPLES))
    v1, v2 = np.ascontiguousarray(w1[sub]), np.ascontiguousarray(w2[sub])
    starts = _starts(v1, v2)
    j1, j2, minima, nfev = _multistart(starts, v1, v2, p.solver)
    # the Huber threshold from the data: of ``huber_k`` (units of the residuals' robust std), the one whose
    # sandwich covariance has the smallest trace (adaptive M-estimation)
    best: tuple[float, Array, Array, float, float, tuple] | None = None
    a, b = j1, j2
    r_ab: Array | None = None  # the residuals at (a, b) where already known
    for kk in sorted(p.huber_k, reverse=True):  # each candidate starts from the previous one's solution
        fs = math.inf
        for _ in range(p.robust_rounds if math.isfinite(kk) else 1):
            if math.isfinite(kk):
                r = _residual(a, b, w1, w2) if r_ab is None else r_ab
                fs = max(kk * _MAD * median(np.abs(r - median(r))), 1e-12)
            a, b, k = _solve(a, b, w1, w2, fs if math.isfinite(fs) else None, p.solver)
            nfev += k
            r_ab = None
        terms = _covariance(a, b, w1, w2, fs, p.solver)
        cov, r = terms[0], terms[3]
        r_ab = r if p.solver == "compiled" else None  # the compiled terms carry _residual(a, b) bitwise
        tr = float(np.trace(cov))
        if best is None or tr < best[0]:
            best = (tr, a, b, fs, kk, terms)
    assert best is not None
    _, j1, j2, f_scale, huber_k, terms = best
    fit1, fit2 = j1, j2

    # relative sign from the data, then the global convention
    sign_source = ""
    pair = ok[1:] & ok[:-1]
    dt = np.diff(tt)
    full1, full2 = np.where(ok[:, None], g1, 0.0), np.where(ok[:, None], g2, 0.0)
    sign, margin, n_sign = _relative_sign(j1, j2, full1, full2, dt, pair)
    acc_corr = _acc_sign_correlation(acc1, acc2, j1, j2)
    phase_ok = math.isfinite(sign) and margin >= p.sign_margin
    if math.isfinite(acc_corr) and abs(acc_corr) >= p.acc_correlation:
        acc_sign = 1.0 if acc_corr > 0 else -1.0
        if phase_ok and acc_sign != sign:
            warnings.append(f"the relative sign of the axes is contradictory: the rate phase (mismatch ratio "
                            f"{margin:.2f}) and the accelerometers (correlation {acc_corr:+.2f}) disagree; the "
                            f"rate phase is kept")
        elif not phase_ok:
            sign, sign_source = acc_sign, "accelerometers"
    if phase_ok:
        sign_source = "rate phase"
    elif sign_source != "accelerometers":
        if math.isfinite(sign):
            sign_source = "rate phase (weak)"
            warnings.append(f"the relative sign of the axes is weakly determined (mismatch ratio {margin:.2f} < "
                            f"{p.sign_margin:g}, accelerometer correlation {acc_corr:+.2f})")
        else:
            c = float(np.corrcoef(w1 @ j1, w2 @ j2)[0, 1]) if n > 2 else 0.0
            sign, sign_source = (1.0 if not c < 0 else -1.0), "axis-parallel rates"
            warnings.append(f"the relative sign of the axes is undetermined ({n_sign} samples with rotation "
                            f"perpendicular to the axis, accelerometer correlation {acc_corr:+.2f}); taken from the "
                            f"correlation of the axis-parallel rates ({c:+.2f}), so axis2 may point the other way")
    j1, j2 = sign_convention(j1, sign * j2)

    # quality
    # the chosen fit's terms in the charts of the signed axes: turning an axis over turns the second coordinate of
    # its chart (tangent(-j) = (-t0, t1), the gradient turns with it), the residuals stay
    cov, H, lags, r, G = terms
    d = np.array([1.0, float(np.sign(j1 @ fit1)), 1.0, float(np.sign(j2 @ fit2))])
    cov, G = cov * np.outer(d, d), G * np.outer(d, d)
    unc = tuple(float(np.degrees(np.sqrt(max(np.trace(cov[2 * i:2 * i + 2, 2 * i:2 * i + 2]), 0.0))))
                for i in (0, 1))
    excitation = float(np.sqrt(max(np.linalg.eigvalsh(G / n)[0], 0.0)))
    ms1, ms2, ms_joint, ms_perp = K.rate_statistics(np.ascontiguousarray(j1), np.ascontiguousarray(j2), w1, w2)
    rate_rms = (math.sqrt(ms1), math.sqrt(ms2))
    joint_rms = math.sqrt(ms_joint)
    perp = math.sqrt(ms_perp)

    unc_list = list(unc)
    for i, rr in enumerate(rate_rms):
        if rr < p.rest_rate:
            unc_list[i] = math.inf  # the linearised figure is meaningless: the axis is not identifiable
            warnings.append(f"sensor {i + 1} is at rest (RMS rate {rr:.3f} rad/s < {p.rest_rate} rad/s): its axis "
                            f"is not identifiable from its gyroscope")
    unc = (unc_list[0], unc_list[1])
    if joint_rms < p.min_joint_rate:
        warnings.append(f"too little joint motion (RMS hinge rate {joint_rms:.3f} rad/s < {p.min_joint_rate} "
                        f"rad/s): the axes are not identifiable when the segments move as one body")
    if perp < p.min_perpendicular * max(rate_rms[0], 1e-12):
        warnings.append(f"the segments turn about the joint axis only (rate perpendicular to the axis "
                        f"{perp:.3f} rad/s, {100 * perp / max(rate_rms[0], 1e-12):.1f} % of the RMS rate): planar "
                        f"motion, e.g. the axis stays vertical; the relative sign "
                        + ("rests on the accelerometers" if sign_source == "accelerometers" else "is undetermined"))
    fracs = [_vertical_fraction(tt, np.asarray(a, dtype=float), np.ascontiguousarray(j), p.vertical_deg)
             for a, j in ((acc1, j1), (acc2, j2)) if a is not None]
    if fracs:  # either sensor's view of the same line (one of them may be at rest, its axis unknown)
        frac = max(fracs)
        if frac > p.vertical_fraction:
            warnings.append(f"the joint axis is within {p.vertical_deg:g} deg of vertical in {100 * frac:.0f} % of "
                            f"the samples: too little rotation of the axis relative to gravity")
    for i, u in enumerate(unc):
        if math.isfinite(u) and not u < p.max_uncertainty_deg:
            warnings.append(f"axis{i + 1} is poorly determined (uncertainty {u:.2g} deg > "
                            f"{p.max_uncertainty_deg:g} deg): too little excitation")
    info = {
        "method": "gyro", "residual_rms": float(np.sqrt(np.mean(r**2))), "excitation": excitation,
        "uncertainty_deg": unc, "covariance": cov, "samples": n, "starts": len(starts), "minima": minima,
        "sign_margin": margin, "sign_samples": n_sign, "sign_source": sign_source, "acc_correlation": acc_corr,
        "correlation_lags": lags, "huber_k": huber_k,
        "huber_scale": f_scale,
        "joint_rate_rms": joint_rms, "rate_rms": rate_rms, "nfev": nfev, "warnings": warnings,
        "solve_time": time.perf_counter() - t0,
    }
    return j1, j2, info


def _acc_sign_correlation(acc1: ArrayLike | None, acc2: ArrayLike | None, j1: Array, j2: Array) -> float:
    """Uncentred correlation of ``j1.a1`` and ``j2.a2`` (NaN without accelerometers).

    Both are the specific force along the joint axis: gravity and the joint centre's
    acceleration project equally on it (only the lever-arm terms differ), so with
    consistent signs the correlation is near +1 whenever the axis is not always
    horizontal, and near -1 with ``j2`` flipped. It decides where the rate phase cannot
    (planar motion, e.g. a vertical axis).
    """
    if acc1 is None or acc2 is None:
        return math.nan
    a1, a2 = np.asarray(acc1, dtype=float), np.asarray(acc2, dtype=float)
    ok = np.isfinite(a1).all(axis=1) & np.isfinite(a2).all(axis=1)
    if ok.sum() < 10:
        return math.nan
    # one compiled pass (a BLAS dot of more than 10,000 samples would wake OpenBLAS's threads, which then spin)
    sxx, syy, sxy = K.axis_gravity_statistics(a1, a2, np.ascontiguousarray(j1, dtype=float),
                                              np.ascontiguousarray(j2, dtype=float), ok)
    d = math.sqrt(sxx * syy)
    return sxy / d if d > 0 else math.nan


def _vertical_fraction(t: Array, acc: Array, j: Array, limit_deg: float) -> float:
    """Fraction of samples where ``j`` is within ``limit_deg`` of the 1 s moving-average accelerometer direction
    (:func:`estimators.axes_kernels.vertical_count`)."""
    ok = np.isfinite(acc).all(axis=1)
    if ok.sum() < 2:
        return 0.0
    a = np.ascontiguousarray(acc[ok])
    k = max(1, int(round(1.0 / median(np.diff(t[ok])))))
    return K.vertical_count(a, np.ascontiguousarray(j, dtype=float), k, math.cos(math.radians(limit_deg))) / a.shape[0]


# --- the orientation method --------------------------------------------------------------------------------------

#: Least number of samples turned beyond ``min_rotation`` that the principal-axis fit needs.
MIN_TURNED_SAMPLES = 20


def _principal_axes(quat1: ArrayLike, quat2: ArrayLike, min_rotation: float
                    ) -> tuple[Array, Array, int, tuple[float, float]] | None:
    """Principal-axis fit of :func:`hinge_axes` with the direction std (rad) of each axis; None if too few samples."""
    q1 = np.ascontiguousarray(quat1, dtype=float)
    q2 = np.ascontiguousarray(quat2, dtype=float)
    ok = np.isfinite(q1).all(axis=1) & np.isfinite(q2).all(axis=1)
    C, n = K.relative_scatter(q1, q2, ok)  # sums over q_rel = q1^-1 q2, one compiled pass each (axes_kernels)
    if n < MIN_TURNED_SAMPLES:
        return None
    qm = np.ascontiguousarray(np.linalg.eigh(C)[1][:, -1])  # chordal mean: principal eigenvector of sum q q^T
    # rotations about j1 (sensor-1 frame) by the angle's deviation: their principal direction
    S, m = K.turned_scatter(q1, q2, ok, qm, float(min_rotation))
    if m < MIN_TURNED_SAMPLES:
        return None
    ev, V = np.linalg.eigh(S)
    j1 = np.ascontiguousarray(V[:, -1])
    lam = np.maximum(ev[::-1], 0.0) / m  # the squared singular values of the rotation vectors, over m
    var1 = sum(lam[0] * lam[k] / (m * (lam[0] - lam[k]) ** 2) for k in (1, 2) if lam[0] > lam[k])
    sd, M, sq = K.axis_moments(q1, q2, ok, j1)  # d = q_rel^-1 j1 per sample
    j2 = sd / np.linalg.norm(sd)
    spread = max(float((sq - j2 @ M @ j2) / n), 0.0)  # mean |d x j2|^2 (>= 0: rounding of an exact hinge)
    return j1, j2, m, (math.sqrt(var1), math.sqrt(var1 + spread / n))


def hinge_axes(quat1: ArrayLike, quat2: ArrayLike, axis1: ArrayLike, axis2: ArrayLike,
               min_rotation: float = 0.3) -> tuple[Array, Array, int]:
    """Joint axes (3,), (3,) in the sensor frames from orientations in one common frame, and the samples used.

    For a hinge, ``q_rel = quat1^-1 quat2`` is a fixed mounting rotation ``R0`` times a
    rotation about the axis ``j2`` of sensor 2 by the joint angle. With ``q_m`` the
    chordal mean of ``q_rel`` (on the same one-parameter family), ``q_rel q_m^-1`` is a
    rotation about ``j1 = R0 j2`` alone: ``j1`` is the principal direction of those
    rotation vectors (samples turned by more than ``min_rotation`` rad from the mean),
    and ``j2 = q_rel^-1 j1`` averaged. ``axis1`` fixes the sign. Returns the given axes
    unchanged (and 0) if fewer than 20 samples turn that far.
    """
    a1, a2 = _unit(axis1), _unit(axis2)
    fit = _principal_axes(quat1, quat2, min_rotation)
    if fit is None:
        return a1, a2, 0
    j1, j2, used, _ = fit
    s = 1.0 if j1 @ a1 >= 0 else -1.0
    return s * j1, s * j2, used


def _orientation_axes(rec: Recording, start: tuple[Array, Array] | None, p: AxisParams
                      ) -> tuple[Array, Array, dict[str, Any]]:
    from .heading_smoother import HeadingSmoother

    t0 = time.perf_counter()
    rec.require("quat1", "quat2", who='estimate_hinge_axes(method="orientation")')
    assert rec.quat1 is not None and rec.quat2 is not None
    info: dict[str, Any] = {"method": "orientation", "warnings": []}
    if start is None:
        if rec.gyr1 is not None and rec.gyr2 is not None:
            a1, a2, ginfo = gyro_hinge_axes(rec.t, rec.gyr1, rec.gyr2, rec.acc1, rec.acc2, p)
            info["start"] = ginfo
            info["warnings"] += ginfo["warnings"]
        else:  # no gyroscopes: the principal axes of the uncorrected relative orientation start the refinement
            fit = _principal_axes(rec.quat1, rec.quat2, p.min_rotation)
            if fit is None:
                raise InputError("estimate_hinge_axes: expected at least 20 samples turned by more than "
                                 f"{p.min_rotation} rad from the mean relative orientation, got fewer")
            a1, a2 = sign_convention(fit[0], fit[1])
            info["start"] = {"method": "principal axes of the uncorrected orientations"}
    else:
        a1, a2 = _unit(start[0]), _unit(start[1])
        info["start"] = {"method": "given"}
    j1, j2 = a1, a2
    smoother = HeadingSmoother()
    unc: tuple[float, float] = (math.nan, math.nan)
    used = 0
    for _ in range(p.orientation_rounds):
        d = smoother.run(rec.replace(axis1=j1, axis2=j2)).delta
        fit = _principal_axes(rec.quat1, correct(rec.quat2, d), p.min_rotation)
        if fit is None:
            info["warnings"].append(f"too little joint motion for the orientation method (fewer than 20 samples "
                                    f"turned by more than {p.min_rotation} rad): the starting axes are returned")
            break
        f1, f2, used, std = fit
        s = 1.0 if f1 @ j1 >= 0 else -1.0  # the start fixes the sign
        j1, j2 = s * f1, s * f2
        unc = (math.degrees(std[0]), math.degrees(std[1]))
    j1, j2 = sign_convention(j1, j2)
    info.update({"samples": used, "uncertainty_deg": unc, "solve_time": time.perf_counter() - t0})
    return j1, j2, info


# --- public entry point -------------------------------------------------------------------------------------------


def estimate_hinge_axes(rec: Recording, method: str = "auto", *, axis1: ArrayLike | None = None,
                        axis2: ArrayLike | None = None, **params: Any) -> tuple[Array, Array, dict[str, Any]]:
    """Identify the hinge axes of a recording in both sensor frames.

    Parameters
    ----------
    rec : Recording
        ``gyro`` needs ``gyr1, gyr2`` (rad/s; ``acc1`` used for a check if present);
        ``orientation`` needs ``quat1, quat2`` (and uses the gyroscopes for its start
        when present).
    method : {"auto", "gyro", "orientation"}
        See the module docstring. ``auto``: ``gyro`` if both gyroscopes are present,
        else ``orientation``.
    axis1, axis2 : (3,), optional
        ``orientation`` only: the starting axes (default: the ``gyro`` estimate).
    **params
        Fields of :class:`AxisParams`.

    Returns
    -------
    axis1, axis2 : (3,)
        Unit joint axes in sensor-1 / sensor-2 coordinates, pointing the same way
        across the joint; the component of ``axis1`` of largest magnitude is positive.
    info : dict
        ``method`` (the one used), ``uncertainty_deg`` (2,), ``warnings`` (list of str),
        and per method the quality figures (``residual_rms``, ``excitation`` ... for
        ``gyro``; see :func:`gyro_hinge_axes`), ``params``, ``solve_time`` s.

    Examples
    --------
    >>> a1, a2, info = estimate_hinge_axes(rec)              # doctest: +SKIP
    >>> rec = rec.replace(axis1=a1, axis2=a2)                # doctest: +SKIP
    """
    if not isinstance(rec, Recording):
        raise InputError(f"estimate_hinge_axes: expected an imujoint.Recording, got {type(rec).__name__}")
    if method not in METHODS:
        raise ValueError(f'invalid axis method "{method}" (valid: {", ".join(METHODS)})')
    p = AxisParams(**params)
    if (axis1 is None) != (axis2 is None):
        raise ValueError("estimate_hinge_axes: expected both axis1 and axis2 as the start, or neither")
    have_gyro = rec.gyr1 is not None and rec.gyr2 is not None
    if method == "auto":
        method = "gyro" if have_gyro else "orientation"
    if method == "gyro":
        if axis1 is not None:
            raise ValueError('estimate_hinge_axes: method="gyro" takes no starting axes (it needs no guess)')
        rec.require("gyr1", "gyr2", who='estimate_hinge_axes(method="gyro")')
        j1, j2, info = gyro_hinge_axes(rec.t, rec.gyr1, rec.gyr2, rec.acc1, rec.acc2, p)  # type: ignore[arg-type]
    else:
        start = None if axis1 is None else (np.asarray(axis1, dtype=float), np.asarray(axis2, dtype=float))
        j1, j2, info = _orientation_axes(rec, start, p)
    info["params"] = asdict(p)
    return j1, j2, info


class AxesFirst:
    """An estimator that identifies the hinge axes first when a recording has none.

    ``AxesFirst(est).run(rec)``: if ``rec`` lacks ``axis1`` or ``axis2``, they come
    from :func:`estimate_hinge_axes` (``method``, default ``"auto"``) and the inner
    estimator runs on ``rec.replace(axis1=..., axis2=...)``; the estimate's
    ``info["identified_axes"]`` then holds ``axis1``, ``axis2`` and the identification's
    ``info``. With axes present it is the inner estimator unchanged. Every other
    attribute (``name``, ``params``, ``step``, ``reset`` ...) is the inner estimator's.
    :func:`estimators.registry.make` wraps every estimator in it.
    """

    def __init__(self, estimator: Any, method: str = "auto") -> None:
        if method not in METHODS:
            raise ValueError(f'invalid axis method "{method}" (valid: {", ".join(METHODS)})')
        self.__dict__["_inner"] = estimator
        self.__dict__["_method"] = method

    def __getattr__(self, name: str) -> Any:
        inner = self.__dict__.get("_inner")
        if inner is None:  # not yet initialised (e.g. while unpickling)
            raise AttributeError(name)
        return getattr(inner, name)

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self.__dict__["_inner"], name, value)

    def __getstate__(self) -> dict[str, Any]:
        return dict(self.__dict__)

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    def __repr__(self) -> str:
        return f"AxesFirst({self.__dict__.get('_inner')!r})"

    @property
    def inner(self) -> Any:
        """The wrapped estimator."""
        return self.__dict__["_inner"]

    def run(self, rec: Recording) -> Any:
        """``inner.run(rec)``, with the axes identified first if ``rec`` has none."""
        if not isinstance(rec, Recording) or (rec.axis1 is not None and rec.axis2 is not None):
            return self.inner.run(rec)
        a1, a2, info = estimate_hinge_axes(rec, self.__dict__["_method"])
        est = self.inner.run(rec.replace(axis1=a1, axis2=a2))
        est.info["identified_axes"] = {"axis1": a1, "axis2": a2, "info": info}
        return est
