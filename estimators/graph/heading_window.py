"""Incremental fixed-lag window of the heading chain: Kalman filter + RTS smoother of the linearised problem.

The window's problem (states ``x_i = [delta]`` or ``[delta, rate]``, d <= 2; a hinge factor per valid
sample, a drift factor per interval, a Gaussian prior on the oldest state) is a chain. Eliminated in
time order it is a Kalman filter; the back substitution is the Rauch-Tung-Striebel (RTS) smoother.
The window keeps, per state, its prediction, its filtered mean and covariance and the RTS gains
``x_i = c_i + G_i x_{i+1}``, ``P_i = M_i + G_i P_{i+1} G_i^T``. Hence:

- a new sample costs one prediction, one (scalar) update and the gains of the previous state: the
  factorisation of the older part of the window is kept, not recomputed;
- making the oldest state final costs nothing: the filter of the remaining states already holds its
  information (the marginalisation of gtsam's fixed-lag smoothers), and its smoothed mean and
  covariance are the RTS pass at that moment;
- the hinge factors are nonlinear (and robust: the IRLS weight depends on the residual). Each one
  is linearised at a point ``dbar_i`` kept with the state, together with its linearisation-error
  slope ``s_i`` (:func:`_linearize`). After the RTS pass, the factors whose linearisation error
  ``|e| max(s, |e| / 2)`` (``e``: the smoothed ``delta`` less ``dbar``; an offset of the factor's
  pseudo-measurement, rad, and a bound of the error it causes in any state) exceeds ``relin_tol``
  are relinearised at the new estimate and the filter is recomputed from the oldest of them (a
  relinearisation sweep, at most ``max_sweeps`` per sample; iSAM2's fluid relinearisation on a
  chain, with a criterion on the error rather than on the displacement). The newest state is
  first iterated alone (an iterated Kalman update). With ``relin_tol`` at the Gauss-Newton
  tolerance the window is relinearised to its optimum: the full re-solve.

The factor rows are those of :mod:`factors`: the hinge from :func:`factors.hinge.hinge_whitened`
(its Gauss-Newton information ``w |J|^2`` and gradient ``w J.r`` become a scalar pseudo-measurement
of ``delta``), the drift from :func:`factors.drift.process_row` (``F``, ``Q``).

State arrays (plain arrays, so that numba's dispatcher types a call in its compiled fast path):
``W`` (cap, :data:`NCOL`) one row per state (columns below); ``ctr`` (:data:`NCTR`,) int64: first row
of the window, number of states, index of the next sample, whether a first sample was seen, and the
counts of relinearisation sweeps, relinearised factors and recomputed filter rows; ``glob``
(:data:`NGLOB`,): posterior of the last final state (mean, covariance) and its time, for a window that
ran empty (``lag`` shorter than a sample interval).

References
----------
H. E. Rauch, F. Tung, C. T. Striebel, "Maximum likelihood estimates of linear dynamic systems",
AIAA Journal 3(8), 1965, doi:10.2514/3.3166.

M. Kaess, H. Johannsson, R. Roberts, V. Ila, J. Leonard, F. Dellaert, "iSAM2: Incremental smoothing
and mapping using the Bayes tree", IJRR 31(2), 2012, doi:10.1177/0278364911430419 (fluid
relinearisation).

G. Sibley, L. Matthies, G. Sukhatme, "Sliding window filter with application to planetary landing",
J. Field Robotics 27(5), 2010, doi:10.1002/rob.20360.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from factors.drift import DriftParams, process_row
from factors.hinge import HingeParams, hinge_whitened

__all__ = ["NCOL", "NGLOB", "NPAR", "NCTR", "new_state", "params", "add_sample", "keep", "window_kernel", "converge",
           "smoothed"]

# --- columns of a state row ---------------------------------------------------------------------------------------
# what the RTS pass reads and writes first (columns 0..17: three cache lines a row), the rest after
G00, G01, G10, G11, C0, C1 = 0, 1, 2, 3, 4, 5         # RTS gain to the next state, offset
M00, M01, M11 = 6, 7, 8                               # RTS covariance offset
XS0, XS1, PS00, PS01, PS11 = 9, 10, 11, 12, 13        # smoothed
HAS, DBAR, SENS = 14, 15, 16   # 1 if the row has a hinge factor; its linearisation point and error slope (_linearize)
T, H1X, H1Y, H2X, H2Y, QD, IDX = 17, 18, 19, 20, 21, 22, 23
HA, HB = 24, 25                                       # information w|J|^2 and gradient w J.r (of delta)
F01, Q00, Q01, Q11 = 26, 27, 28, 29                   # transition and process noise of the interval ending here
XP0, XP1, PP00, PP01, PP11 = 30, 31, 32, 33, 34       # prediction
XF0, XF1, PF00, PF01, PF11 = 35, 36, 37, 38, 39       # filtered
Q1W, Q2W, UO = 40, 44, 48          # the sample's orientations (4 each) and odometry path (for the outputs)
NCOL = 49

# --- ctr: counters -------------------------------------------------------------------------------------------------
C_LO, C_N, C_NEXT, C_STARTED, C_SWEEPS, C_RELIN, C_ROWS = range(7)
NCTR = 7

# --- glob: the last final state's posterior ----------------------------------------------------------------------
GM0, GM1, GP00, GP01, GP11, GT = 0, 1, 2, 3, 4, 5
NGLOB = 6

# --- par: the scalars of a run -------------------------------------------------------------------------------------
P_SIGMA, P_ROBUST, P_K, P_DIM, P_QRATE, P_LAG, P_EPS, P_RELIN, P_SWEEPS, P_STD0, P_STD1 = range(11)
NPAR = 11

#: Once a sweep is due, the factors displaced by more than this fraction of the threshold are relinearised
#: too: states move together, so the next crossings are taken in the same sweep (a third fewer forward rows
#: on the benchmark at the same accuracy).
HYSTERESIS = 0.5


def new_state(cap: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Empty window arrays ``(W, ctr, glob)`` of capacity ``cap`` rows."""
    return np.zeros((cap, NCOL)), np.zeros(NCTR, dtype=np.int64), np.full(NGLOB, math.nan)


#: Step (rad) at which :func:`_linearize` probes the hinge factor's gradient.
PROBE = 1e-3


@numba.njit(cache=True)
def _linearize(W, i, delta, hp):  # pragma: no cover - compiled
    """Hinge factor of row ``i`` linearised at ``delta`` (:func:`factors.hinge.hinge_whitened`); no factor at a dropout.

    Also its linearisation error slope ``s`` (column ``SENS``): the difference between the factor's own
    (IRLS) gradient and the linearised one, a :data:`PROBE` away, over the information times the probe.
    A state displaced by ``e`` from the linearisation point then carries a gradient error of about
    ``s e`` times the information: the factor acts as a measurement offset by ``s e`` (rad). ``s`` holds
    the Gauss-Newton curvature the hinge leaves out (its radial residual) and the change of the robust
    weight; it is small on an exact hinge, large on an approximate one.
    """
    W[i, DBAR] = delta
    if W[i, HAS] != 0.0:
        h1x, h1y, h2x, h2y = W[i, H1X], W[i, H1Y], W[i, H2X], W[i, H2Y]
        r0, r1, j0, j1, _, w = hinge_whitened(delta, h1x, h1y, h2x, h2y, hp)
        a = w * (j0 * j0 + j1 * j1)
        b = w * (j0 * r0 + j1 * r1)
        W[i, HA] = a
        W[i, HB] = b
        r0, r1, j0, j1, _, w = hinge_whitened(delta + PROBE, h1x, h1y, h2x, h2y, hp)
        W[i, SENS] = abs(w * (j0 * r0 + j1 * r1) - (b + a * PROBE)) / (a * PROBE) if a > 0.0 else 0.0
    else:
        W[i, HA] = 0.0
        W[i, HB] = 0.0
        W[i, SENS] = 0.0


@numba.njit(cache=True, inline="always")
def _error(x, dbar, s):  # pragma: no cover - compiled
    """Linearisation error (rad) of a hinge factor linearised at ``dbar`` with error slope ``s`` whose state is at
    ``x``: ``|e| max(s, |e| / 2)`` for the displacement ``e = x - dbar`` (``|e| / 2``: the second-order term)."""
    e = abs(x - dbar)
    h = 0.5 * e
    return e * (s if s > h else h)


@numba.njit(cache=True, inline="always")
def _predict(W, i, m0, m1, p00, p01, p11, d):  # pragma: no cover - compiled
    """Prediction of row ``i`` from the posterior ``(m, P)`` of the state before: ``F m``, ``F P F^T + Q``."""
    f = W[i, F01]
    if d == 2:
        W[i, XP0] = m0 + f * m1
        W[i, XP1] = m1
        W[i, PP00] = p00 + 2.0 * f * p01 + f * f * p11 + W[i, Q00]
        W[i, PP01] = p01 + f * p11 + W[i, Q01]
        W[i, PP11] = p11 + W[i, Q11]
    else:
        W[i, XP0] = m0
        W[i, PP00] = p00 + W[i, Q00]


@numba.njit(cache=True, inline="always")
def _update(W, i, d):  # pragma: no cover - compiled
    """Filtered row ``i``: the prediction with the linearised hinge ``0.5 a (delta - dbar)^2 + b (delta - dbar)``."""
    a = W[i, HA]
    p00 = W[i, PP00]
    s = 1.0 + a * p00
    u = W[i, HB] + a * (W[i, XP0] - W[i, DBAR])
    W[i, XF0] = W[i, XP0] - p00 * u / s
    W[i, PF00] = p00 / s
    if d == 2:
        p01 = W[i, PP01]
        W[i, XF1] = W[i, XP1] - p01 * u / s
        W[i, PF01] = p01 / s
        W[i, PF11] = W[i, PP11] - a * p01 * p01 / s


@numba.njit(cache=True, inline="always")
def _gains(W, i, d):  # pragma: no cover - compiled
    """RTS gain of row ``i`` to row ``i + 1``: ``G = Pf F^T Pp^-1``, ``c = xf - G xp``, ``M = Pf - G F Pf``."""
    j = i + 1
    f = W[j, F01]
    if d == 2:
        a00, a01, a11 = W[i, PF00], W[i, PF01], W[i, PF11]
        # Pf F^T, F = [[1, f], [0, 1]]
        b00, b01, b10, b11 = a00 + f * a01, a01, a01 + f * a11, a11
        q00, q01, q11 = W[j, PP00], W[j, PP01], W[j, PP11]
        det = q00 * q11 - q01 * q01
        i00, i01, i11 = q11 / det, -q01 / det, q00 / det
        g00 = b00 * i00 + b01 * i01
        g01 = b00 * i01 + b01 * i11
        g10 = b10 * i00 + b11 * i01
        g11 = b10 * i01 + b11 * i11
        W[i, G00], W[i, G01], W[i, G10], W[i, G11] = g00, g01, g10, g11
        W[i, C0] = W[i, XF0] - g00 * W[j, XP0] - g01 * W[j, XP1]
        W[i, C1] = W[i, XF1] - g10 * W[j, XP0] - g11 * W[j, XP1]
        # G F Pf = G (Pf F^T)^T = G B^T
        W[i, M00] = a00 - (g00 * b00 + g01 * b01)
        W[i, M01] = a01 - (g00 * b10 + g01 * b11)
        W[i, M11] = a11 - (g10 * b10 + g11 * b11)
    else:
        a00 = W[i, PF00]
        g = a00 / W[j, PP00]
        W[i, G00] = g
        W[i, C0] = W[i, XF0] - g * W[j, XP0]
        W[i, M00] = a00 - g * a00


@numba.njit(cache=True)
def _forward(W, lo, hi, d):  # pragma: no cover - compiled
    """Filter rows ``lo..hi-1`` from the prediction stored at ``lo``, and the RTS gains of rows ``lo..hi-2``
    (those of ``lo - 1`` depend on its filter and the prediction of ``lo`` only: unchanged)."""
    for i in range(lo, hi):
        if i > lo:
            _predict(W, i, W[i - 1, XF0], W[i - 1, XF1], W[i - 1, PF00], W[i - 1, PF01], W[i - 1, PF11], d)
            _gains(W, i - 1, d)
        _update(W, i, d)


@numba.njit(cache=True)
def _back(W, lo, hi, d, tol, cov):  # pragma: no cover - compiled
    """RTS back substitution over rows ``lo..hi-1``: smoothed means ``x_i = c_i + G_i x_{i+1}`` and, if ``cov``,
    covariances ``P_i = M_i + G_i P_{i+1} G_i^T``. Returns the oldest row with a hinge factor whose smoothed
    ``delta`` is more than ``tol`` from its linearisation point, -1 if none."""
    first = -1
    i = hi - 1
    m0, m1 = W[i, XF0], W[i, XF1]
    p00, p01, p11 = W[i, PF00], W[i, PF01], W[i, PF11]
    W[i, XS0], W[i, XS1] = m0, m1
    W[i, PS00], W[i, PS01], W[i, PS11] = p00, p01, p11
    if W[i, HAS] != 0.0 and _error(m0, W[i, DBAR], W[i, SENS]) > tol:
        first = i
    if d == 2:
        for i in range(hi - 2, lo - 1, -1):
            g00, g01, g10, g11 = W[i, G00], W[i, G01], W[i, G10], W[i, G11]
            n0 = W[i, C0] + g00 * m0 + g01 * m1
            m1 = W[i, C1] + g10 * m0 + g11 * m1
            m0 = n0
            W[i, XS0], W[i, XS1] = m0, m1
            if W[i, HAS] != 0.0 and _error(m0, W[i, DBAR], W[i, SENS]) > tol:
                first = i
            if cov:
                t00 = g00 * p00 + g01 * p01
                t01 = g00 * p01 + g01 * p11
                t10 = g10 * p00 + g11 * p01
                t11 = g10 * p01 + g11 * p11
                p00 = W[i, M00] + t00 * g00 + t01 * g01
                p01 = W[i, M01] + t00 * g10 + t01 * g11
                p11 = W[i, M11] + t10 * g10 + t11 * g11
                W[i, PS00], W[i, PS01], W[i, PS11] = p00, p01, p11
    else:
        for i in range(hi - 2, lo - 1, -1):
            g = W[i, G00]
            m0 = W[i, C0] + g * m0
            W[i, XS0] = m0
            if W[i, HAS] != 0.0 and _error(m0, W[i, DBAR], W[i, SENS]) > tol:
                first = i
            if cov:
                p00 = W[i, M00] + g * g * p00
                W[i, PS00] = p00
    return first


@numba.njit(cache=True)
def _relinearize(W, lo, hi, d, hp, tol, max_sweeps, cov, ctr):  # pragma: no cover - compiled
    """Relinearisation sweeps over rows ``lo..hi-1``, leaving the smoothed means (and, if ``cov``, covariances)
    up to date. The newest state is iterated alone first (an iterated Kalman update, O(1) per iteration);
    then, while a hinge factor's linearisation error (:func:`_error`) exceeds ``tol`` (at most ``max_sweeps``
    times): those factors (and those above :data:`HYSTERESIS` times ``tol``) are relinearised at the
    smoothed estimate, the filter recomputed from the oldest of them, the RTS pass repeated. Counts sweeps,
    relinearised factors and recomputed filter rows in ``ctr``; returns the sweeps."""
    k = hi - 1
    for _ in range(max_sweeps):
        if W[k, HAS] == 0.0 or _error(W[k, XF0], W[k, DBAR], W[k, SENS]) <= tol:
            break
        _linearize(W, k, W[k, XF0], hp)
        _update(W, k, d)
        ctr[C_RELIN] += 1
    sweeps = 0
    first = _back(W, lo, hi, d, tol, cov)
    while first >= 0 and sweeps < max_sweeps:
        sweeps += 1
        for i in range(first, hi):
            if W[i, HAS] != 0.0 and _error(W[i, XS0], W[i, DBAR], W[i, SENS]) > HYSTERESIS * tol:
                _linearize(W, i, W[i, XS0], hp)
                ctr[C_RELIN] += 1
        _forward(W, first, hi, d)
        ctr[C_ROWS] += hi - first
        first = _back(W, lo, hi, d, tol, cov)
    ctr[C_SWEEPS] += sweeps
    return sweeps


@numba.njit(cache=True)
def params(par):  # pragma: no cover - compiled
    """The hinge and drift parameters (:class:`~factors.hinge.HingeParams`, :class:`~factors.drift.DriftParams`)
    of ``par``."""
    hp = HingeParams(par[P_SIGMA], int(par[P_ROBUST]), par[P_K])
    dp = DriftParams(int(par[P_DIM]), par[P_QRATE])
    return hp, dp


@numba.njit(cache=True)
def add_sample(W, ctr, glob, par, hp, dp, F, Qm, t, h1x, h1y, h2x, h2y, raw, qd):  # pragma: no cover - compiled
    """Add one sample to the window ``W, ctr, glob``: time ``t`` s, hinge inputs ``h1``, ``h2`` (NaN: dropout),
    eq. (8) offset ``raw`` rad (0 at a dropout, the mean of the very first prior), ``qd`` the ``q_delta`` of
    the interval ending here; relinearise; make final the states with ``t_i <= t - lag``.

    ``par`` (:data:`NPAR`,), ``hp``, ``dp`` its hinge and drift parameters, ``F``, ``Qm`` (2, 2) workspace.
    Returns ``(k, first, n_final)``: the row of the new state, the first row made final and their
    number (consecutive rows, smoothed mean and covariance up to date); ``k = -1`` (nothing changed)
    when the rows are full: grow ``W`` and call again.
    """
    d = dp.dim
    lag, eps = par[P_LAG], par[P_EPS]
    cap = W.shape[0]
    lo, n = ctr[C_LO], ctr[C_N]
    if lo + n + 1 > cap:
        if n + 1 > cap:
            return -1, 0, 0
        for i in range(n):  # compact: the window to the top rows
            for c in range(NCOL):
                W[i, c] = W[lo + i, c]
        lo = 0
        ctr[C_LO] = 0
    k = lo + n
    W[k, T], W[k, QD], W[k, IDX] = t, qd, ctr[C_NEXT]
    W[k, H1X], W[k, H1Y], W[k, H2X], W[k, H2Y] = h1x, h1y, h2x, h2y
    ok = math.isfinite(h1x) and math.isfinite(h1y) and math.isfinite(h2x) and math.isfinite(h2y)
    W[k, HAS] = 1.0 if ok else 0.0
    W[k, XP1] = W[k, PP01] = W[k, PP11] = W[k, XF1] = W[k, PF01] = W[k, PF11] = 0.0
    W[k, F01] = W[k, Q00] = W[k, Q01] = W[k, Q11] = 0.0
    if n == 0 and ctr[C_STARTED] == 0:
        W[k, XP0] = raw
        W[k, PP00] = par[P_STD0] ** 2
        if d == 2:
            W[k, PP11] = par[P_STD1] ** 2
        ctr[C_STARTED] = 1
    else:
        if n == 0:
            tp = glob[GT]
            m0, m1, p00, p01, p11 = glob[GM0], glob[GM1], glob[GP00], glob[GP01], glob[GP11]
        else:
            tp = W[k - 1, T]
            m0, m1, p00, p01, p11 = W[k - 1, XF0], W[k - 1, XF1], W[k - 1, PF00], W[k - 1, PF01], W[k - 1, PF11]
        process_row(t - tp, qd, dp, F, Qm)
        W[k, Q00] = Qm[0, 0]
        if d == 2:
            W[k, F01], W[k, Q01], W[k, Q11] = F[0, 1], Qm[0, 1], Qm[1, 1]
        _predict(W, k, m0, m1, p00, p01, p11, d)
    _linearize(W, k, W[k, XP0], hp)
    _update(W, k, d)
    if n > 0:
        _gains(W, k - 1, d)
    n += 1
    ctr[C_N] = n
    ctr[C_NEXT] += 1
    final = W[lo, T] <= t - lag + eps
    _relinearize(W, lo, lo + n, d, hp, par[P_RELIN], int(par[P_SWEEPS]), final, ctr)
    first = lo
    if final:
        while n > 0 and W[lo, T] <= t - lag + eps:
            if n == 1:  # the window runs empty: keep the posterior for the next sample's prediction
                glob[GM0], glob[GM1] = W[lo, XF0], W[lo, XF1]
                glob[GP00], glob[GP01], glob[GP11] = W[lo, PF00], W[lo, PF01], W[lo, PF11]
                glob[GT] = W[lo, T]
            lo += 1
            n -= 1
        ctr[C_LO], ctr[C_N] = lo, n
    return k, first, lo - first


@numba.njit(cache=True)
def window_kernel(t, h1, h2, raw, qd, q1, q2, U, W, ctr, glob, par, new_x, new_var, out_idx, out_x,
                  out_var):  # pragma: no cover - compiled
    """:func:`add_sample` for each of the samples ``t`` (M,) s, ``h1``, ``h2`` (M, 2), ``raw``, ``qd`` (M,); the
    orientations ``q1``, ``q2`` (M, 4) and odometry path ``U`` (M,) rad are kept with each state (for the
    outputs of a later online step).

    Writes the newest estimate of each sample (``new_x`` (M, 2), ``new_var`` (M,)) and the states that became
    final (``out_idx``, ``out_x`` (., 2), ``out_var``); returns their number and the number of samples
    processed (fewer than M when the window's rows are full: grow ``W`` and call again with the rest).
    """
    hp, dp = params(par)
    F = np.zeros((2, 2))
    Qm = np.zeros((2, 2))
    n_out = 0
    for j in range(t.shape[0]):
        k, first, nf = add_sample(W, ctr, glob, par, hp, dp, F, Qm, t[j], h1[j, 0], h1[j, 1], h2[j, 0], h2[j, 1],
                                  raw[j], qd[j])
        if k < 0:
            return n_out, j
        keep(W, k, q1[j], q2[j], U[j])
        new_x[j, 0], new_x[j, 1] = W[k, XF0], W[k, XF1]
        new_var[j] = W[k, PF00]
        for i in range(first, first + nf):
            out_idx[n_out] = int(W[i, IDX])
            out_x[n_out, 0], out_x[n_out, 1] = W[i, XS0], W[i, XS1]
            out_var[n_out] = W[i, PS00]
            n_out += 1
    return n_out, t.shape[0]


@numba.njit(cache=True, inline="always")
def keep(W, k, q1, q2, u):  # pragma: no cover - compiled
    """Keep the orientations ``q1``, ``q2`` (4,) and odometry path ``u`` (rad) of the sample of row ``k``."""
    for c in range(4):
        W[k, Q1W + c] = q1[c]
        W[k, Q2W + c] = q2[c]
    W[k, UO] = u


@numba.njit(cache=True)
def converge(W, ctr, par, tol, max_sweeps):  # pragma: no cover - compiled
    """Relinearise the window until no hinge factor's linearisation error exceeds ``tol`` (at most
    ``max_sweeps`` sweeps); smoothed means and covariances up to date. Returns the sweeps."""
    hp, dp = params(par)
    lo, n = ctr[C_LO], ctr[C_N]
    if n == 0:
        return 0
    return _relinearize(W, lo, lo + n, dp.dim, hp, tol, max_sweeps, True, ctr)


def smoothed(W: np.ndarray, ctr: np.ndarray) -> dict[str, np.ndarray]:
    """The window's rows as arrays: ``t``, ``index``, smoothed ``x`` (n, 2), ``var`` of ``delta`` and the
    odometry path ``U`` (n,)."""
    lo, n = int(ctr[C_LO]), int(ctr[C_N])
    rows = W[lo:lo + n]
    return {"t": rows[:, T].copy(), "index": rows[:, IDX].astype(np.int64), "x": rows[:, [XS0, XS1]].copy(),
            "var": rows[:, PS00].copy(), "U": rows[:, UO].copy()}
