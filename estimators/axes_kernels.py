"""Compiled kernels of the gyroscope hinge-axis fit (:func:`estimators.axes.gyro_hinge_axes`).

One definition of the mathematics, used by both solvers of :mod:`estimators.axes`:

- :func:`perp_norm_row`: ``|j x w|`` of one sample and its gradient with respect to ``j``
  (``(|w|^2 j - (j.w) w) / |j x w|``), the residual ``|j1 x c1| - |j2 x c2|`` is the
  difference of two of them;
- :func:`tangent`: the right-handed tangent basis about an axis that every chart uses;
- :func:`residual_rows`: residuals (n,) and Jacobian rows (n, 4) in a chart with given
  axis derivatives ``D1, D2`` (3, 2): what ``scipy.optimize.least_squares`` calls in the
  reference solver and what the covariance (``estimators.axes._covariance``) takes.

The compiled solver :func:`solve` (Levenberg-Marquardt on the two unit spheres, re-charted
at every accepted step, Huber loss or plain least squares) accumulates the normal
equations from :func:`perp_norm_row` directly, without storing the rows. It minimises the
same cost as the reference (``sum rho(r)``, ``rho`` the Huber function of threshold
``f_scale``), to a step below ``XTOL`` rad, so both land on the same minimum up to their
tolerances (tested: within 1e-6 rad).

:func:`lag_correlation_length` and :func:`bartlett_cross` compute the serial-correlation
terms of the sandwich covariance by direct sums (the correlation length, usually a few
lags) and running sums (the Bartlett-weighted lag sum, O(n)), where the reference uses
FFTs of the whole sequence (``estimators.axes._bartlett_lags``, ``_bartlett_cross``);
they agree to rounding (tested).

:func:`sandwich_rows` evaluates the rows of :func:`chart_row` (those of the solver) once for every term of the
sandwich covariance (residuals, clipped scores, the information of the inliers, the Gauss-Newton matrix);
:func:`chord_rates`, :func:`phase_mismatches` (the rate-phase test of the relative sign),
:func:`axis_gravity_statistics` (the accelerometer test), :func:`vertical_count` and :func:`rate_statistics`
(the warnings' figures) are one pass each over the samples for what ``estimators.axes`` computed with numpy
temporaries; each is tested against its numpy formula (tests/test_axes_solver.py), the chord rates bitwise.

:func:`relative_scatter`, :func:`turned_scatter` and :func:`axis_moments` are the sums of the
orientation-based principal-axis fit (``estimators.axes._principal_axes``): one pass each over the
orientations, no per-sample temporaries.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from imujoint.scalar import atan2, log_quat, qmul, rotate, wrap_mod

__all__ = ["XTOL", "FTOL", "MAX_ITER", "MAX_DIRECT_LAGS", "perp_norm_row", "tangent", "residual_rows", "chart_row",
           "chord_rates", "solve", "lag_correlation_length", "bartlett_cross", "sandwich_rows", "rate_statistics",
           "phase_mismatches", "axis_gravity_statistics", "vertical_count", "relative_scatter", "turned_scatter",
           "axis_moments"]

Array = NDArray[np.float64]

#: The compiled solver stops when an accepted step moves the axes by less than this (rad).
XTOL = 1e-9
#: ... or when the predicted decrease of the cost is below this fraction of it (rounding).
FTOL = 1e-15
#: Iteration cap of one compiled solve (steps tried, accepted or not).
MAX_ITER = 200
#: Lags searched directly by :func:`lag_correlation_length`; beyond, the FFT path is used.
MAX_DIRECT_LAGS = 256


@numba.njit(cache=True, inline="always")
def perp_norm_row(j0, j1, j2, w0, w1, w2):  # pragma: no cover - compiled
    """``(|j x w|, d|j x w|/dj)`` of unit ``j`` and one rate ``w`` as scalars ``(n, g0, g1, g2)``.

    ``|j x w| = sqrt(|w|^2 - (j.w)^2)``; its gradient ``(|w|^2 j - (j.w) w) / |j x w|``
    is set to zero where ``|j x w| <= 1e-12`` (the rate along the axis: no direction).
    """
    jw = j0 * w0 + j1 * w1 + j2 * w2
    ww = w0 * w0 + w1 * w1 + w2 * w2
    n = math.sqrt(max(ww - jw * jw, 0.0))
    if n > 1e-12:
        u = 1.0 / n
        return n, (ww * j0 - jw * w0) * u, (ww * j1 - jw * w1) * u, (ww * j2 - jw * w2) * u
    return n, 0.0, 0.0, 0.0


@numba.njit(cache=True)
def tangent(b):  # pragma: no cover - compiled
    """Orthonormal basis (3, 2) of the plane perpendicular to unit ``b`` (3,), right-handed about ``b``.

    First column ``normalize(b x e_k)`` with ``e_k`` the coordinate axis of the smallest
    ``|b_k|`` (first of ties), second ``b x`` first.
    """
    k = 0
    for i in range(1, 3):
        if abs(b[i]) < abs(b[k]):
            k = i
    ref = np.zeros(3)
    ref[k] = 1.0
    e = np.empty(3)
    e[0] = b[1] * ref[2] - b[2] * ref[1]
    e[1] = b[2] * ref[0] - b[0] * ref[2]
    e[2] = b[0] * ref[1] - b[1] * ref[0]
    s = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    T = np.empty((3, 2))
    for i in range(3):
        T[i, 0] = e[i] / s
    T[0, 1] = b[1] * T[2, 0] - b[2] * T[1, 0]
    T[1, 1] = b[2] * T[0, 0] - b[0] * T[2, 0]
    T[2, 1] = b[0] * T[1, 0] - b[1] * T[0, 0]
    return T


@numba.njit(cache=True)
def residual_rows(j1, j2, D1, D2, w1, w2, want_jac):  # pragma: no cover - compiled
    """Residuals ``|j1 x w1| - |j2 x w2|`` (n,) and, with ``want_jac``, their Jacobian (n, 4) (else (0, 4)).

    The Jacobian is with respect to chart coordinates ``(x1, x2)`` whose axis
    derivatives are ``D1 = dj1/dx1``, ``D2 = dj2/dx2`` (3, 2).
    """
    m = w1.shape[0]
    r = np.empty(m)
    J = np.empty((m if want_jac else 0, 4))
    for i in range(m):
        n1, a0, a1, a2 = perp_norm_row(j1[0], j1[1], j1[2], w1[i, 0], w1[i, 1], w1[i, 2])
        n2, b0, b1, b2 = perp_norm_row(j2[0], j2[1], j2[2], w2[i, 0], w2[i, 1], w2[i, 2])
        r[i] = n1 - n2
        if want_jac:
            for c in range(2):
                J[i, c] = a0 * D1[0, c] + a1 * D1[1, c] + a2 * D1[2, c]
                J[i, 2 + c] = -(b0 * D2[0, c] + b1 * D2[1, c] + b2 * D2[2, c])
    return r, J


@numba.njit(cache=True, inline="always")
def _columns(T):  # pragma: no cover - compiled
    """The two columns of a tangent basis ``T`` (3, 2) as one 6-tuple ``(T00, T10, T20, T01, T11, T21)``."""
    return T[0, 0], T[1, 0], T[2, 0], T[0, 1], T[1, 1], T[2, 1]


@numba.njit(cache=True, inline="always")
def chart_row(j1, j2, P, Q, w1, w2, i):  # pragma: no cover - compiled
    """Residual ``|j1 x w1_i| - |j2 x w2_i|`` of sample ``i`` and its Jacobian row ``(r0, r1, r2, r3)`` in the
    tangent charts about ``j1``, ``j2``: ``(dn1/dj1 . T1, -dn2/dj2 . T2)`` from :func:`perp_norm_row`, the
    bases given as :func:`_columns` ``P`` of ``T1`` and ``Q`` of ``T2``. Returns the 5-tuple ``(r, r0, r1, r2, r3)``.
    """
    n1, a0, a1, a2 = perp_norm_row(j1[0], j1[1], j1[2], w1[i, 0], w1[i, 1], w1[i, 2])
    n2, b0, b1, b2 = perp_norm_row(j2[0], j2[1], j2[2], w2[i, 0], w2[i, 1], w2[i, 2])
    return (n1 - n2, a0 * P[0] + a1 * P[1] + a2 * P[2], a0 * P[3] + a1 * P[4] + a2 * P[5],
            -(b0 * Q[0] + b1 * Q[1] + b2 * Q[2]), -(b0 * Q[3] + b1 * Q[4] + b2 * Q[5]))


@numba.njit(cache=True)
def chord_rates(w, dt):  # pragma: no cover - compiled
    """Chord rates ``w * 2 sin(|w| dt / 2) / (|w| dt)`` (n, 3) of interval-mean rates ``w`` (n, 3), ``dt`` (n,) s:
    ``w sinc(h / pi)`` with ``h = |w| dt / 2`` and numpy's ``sinc`` (``sin(pi x) / (pi x)``, ``x = 1e-20`` at 0)."""
    out = np.empty_like(w)
    for i in range(w.shape[0]):
        h = 0.5 * math.sqrt(w[i, 0] * w[i, 0] + w[i, 1] * w[i, 1] + w[i, 2] * w[i, 2]) * dt[i]
        x = h / math.pi
        y = math.pi * (x if x != 0.0 else 1.0e-20)
        f = math.sin(y) / y
        for c in range(3):
            out[i, c] = w[i, c] * f
    return out


@numba.njit(cache=True)
def _normal_equations(j1, j2, T1, T2, w1, w2, f_scale, H, g):  # pragma: no cover - compiled
    """Huber cost ``sum rho(r)`` at ``(j1, j2)``; fills the Gauss-Newton ``H`` (4, 4) (inliers) and gradient ``g``.

    ``rho(r) = r^2 / 2`` for ``|r| <= f_scale``, ``f_scale |r| - f_scale^2 / 2`` beyond (the
    cost of ``least_squares(loss="huber")``); ``f_scale = inf``: plain least squares. The
    rows are :func:`chart_row`'s.
    """
    h00 = h10 = h11 = h20 = h21 = h22 = h30 = h31 = h32 = h33 = 0.0
    g0 = g1 = g2 = g3 = 0.0
    cost = 0.0
    P, Q = _columns(T1), _columns(T2)
    for i in range(w1.shape[0]):
        r, r0, r1, r2, r3 = chart_row(j1, j2, P, Q, w1, w2, i)
        if abs(r) <= f_scale:
            cost += 0.5 * r * r
            psi = r
            h00 += r0 * r0
            h10 += r1 * r0
            h11 += r1 * r1
            h20 += r2 * r0
            h21 += r2 * r1
            h22 += r2 * r2
            h30 += r3 * r0
            h31 += r3 * r1
            h32 += r3 * r2
            h33 += r3 * r3
        else:
            psi = f_scale if r > 0 else -f_scale
            cost += f_scale * abs(r) - 0.5 * f_scale * f_scale
        g0 += r0 * psi
        g1 += r1 * psi
        g2 += r2 * psi
        g3 += r3 * psi
    H[0, 0], H[1, 1], H[2, 2], H[3, 3] = h00, h11, h22, h33
    H[1, 0] = H[0, 1] = h10
    H[2, 0] = H[0, 2] = h20
    H[2, 1] = H[1, 2] = h21
    H[3, 0] = H[0, 3] = h30
    H[3, 1] = H[1, 3] = h31
    H[3, 2] = H[2, 3] = h32
    g[0], g[1], g[2], g[3] = g0, g1, g2, g3
    return cost


@numba.njit(cache=True, inline="always")
def _moved(j, T, d0, d1):  # pragma: no cover - compiled
    """``normalize(j + T (d0, d1))`` (3,)."""
    y = np.empty(3)
    s = 0.0
    for i in range(3):
        y[i] = j[i] + T[i, 0] * d0 + T[i, 1] * d1
        s += y[i] * y[i]
    s = math.sqrt(s)
    for i in range(3):
        y[i] /= s
    return y


@numba.njit(cache=True)
def solve(j1, j2, w1, w2, f_scale, xtol):  # pragma: no cover - compiled
    """Huber (``f_scale`` finite) or plain (``inf``) least squares of the hinge residual from unit ``j1, j2``.

    Levenberg-Marquardt (Nielsen's damping update) in the tangent chart about the current
    axes, re-charted after every accepted step. Stops when an accepted step is below
    ``xtol`` rad (:data:`XTOL`: the Gauss-Newton steps shrink by about 100x per iteration
    near the minimum, so the axes are then within about 1e-11 rad of it), when the
    model's predicted decrease is below :data:`FTOL` times the cost (rounding), when the
    gradient vanishes, or after :data:`MAX_ITER` tries.
    Returns ``(j1, j2, evaluations)``.
    """
    j1 = j1.copy()
    j2 = j2.copy()
    T1 = tangent(j1)
    T2 = tangent(j2)
    H = np.empty((4, 4))
    g = np.empty(4)
    Hn = np.empty((4, 4))
    gn = np.empty(4)
    cost = _normal_equations(j1, j2, T1, T2, w1, w2, f_scale, H, g)
    nfev = 1
    mu = -1.0
    nu = 2.0
    A = np.empty((4, 4))
    for _ in range(MAX_ITER):
        gmax = 0.0
        hmax = 0.0
        for a in range(4):
            gmax = max(gmax, abs(g[a]))
            hmax = max(hmax, H[a, a])
        if gmax <= 1e-300 or hmax <= 0.0:
            break
        if mu < 0.0:
            mu = 1e-6 * hmax
        A[:, :] = H
        for a in range(4):
            A[a, a] += mu
        dx = np.linalg.solve(A, -g)
        step = math.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2] + dx[3] * dx[3])
        if step > 1.0:  # a chart step beyond 45 deg: shortened (the chart's useful range)
            for a in range(4):
                dx[a] /= step
            step = 1.0
        pred = 0.0  # predicted decrease of the quadratic model: -(g.dx + dx.H.dx / 2)
        for a in range(4):
            hd = 0.0
            for b in range(4):
                hd += H[a, b] * dx[b]
            pred -= g[a] * dx[a] + 0.5 * dx[a] * hd
        if pred <= FTOL * cost:  # no decrease left that the cost could resolve
            break
        c1 = _moved(j1, T1, dx[0], dx[1])
        c2 = _moved(j2, T2, dx[2], dx[3])
        U1 = tangent(c1)
        U2 = tangent(c2)
        new = _normal_equations(c1, c2, U1, U2, w1, w2, f_scale, Hn, gn)
        nfev += 1
        if new < cost:
            rho = (cost - new) / pred
            j1, j2, T1, T2 = c1, c2, U1, U2
            H[:, :] = Hn
            g[:] = gn
            cost = new
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            if step < xtol:
                break
        else:
            mu *= nu
            nu *= 2.0
    return j1, j2, nfev


@numba.njit(cache=True)
def lag_correlation_length(psi, max_lag):  # pragma: no cover - compiled
    """First lag ``1 <= l <= max_lag`` whose autocorrelation of ``psi`` (n,) is <= 0.05; 0 when ``n < 4`` or
    ``psi`` is constant; -1 if no lag up to ``min(max_lag, n // 4, 2000)`` qualifies and that bound is below
    ``min(n // 4, 2000)`` (the caller then searches further)."""
    n = psi.shape[0]
    if n < 4:
        return 0
    mean = 0.0
    for k in range(n):
        mean += psi[k]
    mean /= n
    x = psi - mean
    v = 0.0
    for k in range(n):
        v += x[k] * x[k]
    if v <= 0.0:
        return 0
    m = min(n // 4, 2000)
    top = min(m, max_lag)
    for lag in range(1, top + 1):
        c = 0.0
        for k in range(n - lag):
            c += x[k + lag] * x[k]
        if c / v <= 0.05:
            return lag
    return m if top == m else -1


@numba.njit(cache=True)
def bartlett_cross(s, m):  # pragma: no cover - compiled
    """``sum_{l=1..m} (1 - l / (m + 1)) C_l`` (d, d), ``C_l[a, b] = sum_k s[k + l, a] s[k, b]``, ``s`` (n, d).

    As ``sum_k s_k u_k^T`` with ``u_k = sum_{l=1..m} (1 - l / (m + 1)) s_{k-l}`` (the weighted
    past of sample ``k``, zero before the first sample) ``= A_k - B_k / (m + 1)``,
    ``A_k = sum_l s_{k-l}``, ``B_k = sum_l l s_{k-l}``, both carried forward in O(d) per sample:
    ``A_{k+1} = A_k + s_k - s_{k-m}``, ``B_{k+1} = B_k + A_k + s_k - (m + 1) s_{k-m}``.
    """
    n = s.shape[0]
    d = s.shape[1]
    A = np.zeros(d)
    B = np.zeros(d)
    out = np.zeros((d, d))
    c = 1.0 / (m + 1.0)
    u = np.empty(d)
    for k in range(n):
        for b in range(d):
            u[b] = A[b] - c * B[b]
        for a in range(d):
            sa = s[k, a]
            for b in range(d):
                out[a, b] += sa * u[b]
        for b in range(d):
            old = s[k - m, b] if k >= m else 0.0
            B[b] += A[b] + s[k, b] - (m + 1.0) * old
            A[b] += s[k, b] - old
    return out


@numba.njit(cache=True, inline="always")
def _symmetric(u):  # pragma: no cover - compiled
    """The symmetric (4, 4) matrix of upper triangle ``u`` (10,) in row order."""
    M = np.empty((4, 4))
    m = 0
    for a in range(4):
        for b in range(a, 4):
            M[a, b] = M[b, a] = u[m]
            m += 1
    return M


@numba.njit(cache=True)
def sandwich_rows(j1, j2, w1, w2, f_scale):  # pragma: no cover - compiled
    """The terms of the sandwich covariance of the fit at unit ``j1``, ``j2`` in one pass over the rates ``w1``,
    ``w2`` (n, 3), with the Jacobian rows ``J_k`` of :func:`chart_row` in the charts of :func:`tangent`.

    Returns the residuals ``r`` (n,) (those of :func:`residual_rows` at ``j1``, ``j2``, bitwise),
    ``psi = clip(r, -f_scale, f_scale)`` (n,), the score rows ``s = J * psi`` (n, 4), ``H = sum_inliers J_k^T J_k``,
    ``S0 = s^T s`` and ``G = J^T J`` (all samples), each (4, 4).
    """
    n = w1.shape[0]
    P, Q = _columns(tangent(j1)), _columns(tangent(j2))
    r = np.empty(n)
    psi = np.empty(n)
    s = np.empty((n, 4))
    # the upper triangles of H, S0, G, each entry summed over the samples in order
    h = np.zeros(10)
    c = np.zeros(10)
    q = np.zeros(10)
    for k in range(n):
        e, J0, J1, J2, J3 = chart_row(j1, j2, P, Q, w1, w2, k)
        r[k] = e
        ps = min(max(e, -f_scale), f_scale)
        psi[k] = ps
        s0, s1, s2, s3 = J0 * ps, J1 * ps, J2 * ps, J3 * ps
        s[k, 0], s[k, 1], s[k, 2], s[k, 3] = s0, s1, s2, s3
        g00, g01, g02, g03, g11, g12, g13, g22, g23, g33 = (J0 * J0, J0 * J1, J0 * J2, J0 * J3, J1 * J1, J1 * J2,
                                                            J1 * J3, J2 * J2, J2 * J3, J3 * J3)
        q[0] += g00
        q[1] += g01
        q[2] += g02
        q[3] += g03
        q[4] += g11
        q[5] += g12
        q[6] += g13
        q[7] += g22
        q[8] += g23
        q[9] += g33
        c[0] += s0 * s0
        c[1] += s0 * s1
        c[2] += s0 * s2
        c[3] += s0 * s3
        c[4] += s1 * s1
        c[5] += s1 * s2
        c[6] += s1 * s3
        c[7] += s2 * s2
        c[8] += s2 * s3
        c[9] += s3 * s3
        if abs(e) <= f_scale:
            h[0] += g00
            h[1] += g01
            h[2] += g02
            h[3] += g03
            h[4] += g11
            h[5] += g12
            h[6] += g13
            h[7] += g22
            h[8] += g23
            h[9] += g33
    H, S0, G = _symmetric(h), _symmetric(c), _symmetric(q)
    return r, psi, s, H, S0, G


@numba.njit(cache=True)
def rate_statistics(j1, j2, w1, w2):  # pragma: no cover - compiled
    """Mean squares over the samples of ``|w1|``, ``|w2|``, the hinge rate ``j2.w2 - j1.w1`` and ``|j1 x w1|``
    (the rate perpendicular to the axis), as a 4-tuple; ``w1``, ``w2`` (n, 3) rad/s, ``n >= 1``."""
    n = w1.shape[0]
    s1 = s2 = sj = sp = 0.0
    for k in range(n):
        x0, x1, x2 = w1[k, 0], w1[k, 1], w1[k, 2]
        y0, y1, y2 = w2[k, 0], w2[k, 1], w2[k, 2]
        s1 += x0 * x0 + x1 * x1 + x2 * x2
        s2 += y0 * y0 + y1 * y1 + y2 * y2
        d = (j2[0] * y0 + j2[1] * y1 + j2[2] * y2) - (j1[0] * x0 + j1[1] * x1 + j1[2] * x2)
        sj += d * d
        c0 = j1[1] * x2 - j1[2] * x1
        c1 = j1[2] * x0 - j1[0] * x2
        c2 = j1[0] * x1 - j1[1] * x0
        sp += c0 * c0 + c1 * c1 + c2 * c2
    return s1 / n, s2 / n, sj / n, sp / n


@numba.njit(cache=True, inline="always")
def _perpendicular_phasors(j, w, z, ax):  # pragma: no cover - compiled
    """Of :func:`phase_mismatches`: ``z`` (n, 2) the real and imaginary parts of the perpendicular rate, ``ax`` (n,)
    the rate along ``j``; returns the threshold ``max(0.05, 0.1 rms|z|)``."""
    T = tangent(j)
    n = w.shape[0]
    ss = 0.0
    for k in range(n):
        d = w[k, 0] * j[0] + w[k, 1] * j[1] + w[k, 2] * j[2]
        p0, p1, p2 = w[k, 0] - d * j[0], w[k, 1] - d * j[1], w[k, 2] - d * j[2]
        re = p0 * T[0, 0] + p1 * T[1, 0] + p2 * T[2, 0]
        im = p0 * T[0, 1] + p1 * T[1, 1] + p2 * T[2, 1]
        z[k, 0], z[k, 1] = re, im
        ax[k] = d
        ss += re * re + im * im
    return max(0.05, 0.1 * math.sqrt(ss / n)) if n > 0 else 0.05


@numba.njit(cache=True)
def phase_mismatches(j1, j2, w1, w2, dt, pair):  # pragma: no cover - compiled
    """The rate-phase test of the relative sign (``estimators.axes._relative_sign``): for ``j2`` and for ``-j2``
    the phase mismatches ``|wrap(dphi_k + rate_k dt_k)|`` of the samples it uses, and their count.

    ``z_i = p_i . T_i[:, 0] + i p_i . T_i[:, 1]`` with ``p_i = w_i - (w_i . j_i) j_i`` (the rate perpendicular
    to the axis, in the basis of :func:`tangent`); ``dphi_k`` the phase increment of ``z2 conj(z1)`` (``conj(z2)``
    for ``-j2``) from sample ``k`` to ``k + 1``, ``rate_k`` the mean of ``+-j2.w2 - j1.w1`` at both samples; a pair
    ``k, k + 1`` is used where ``pair[k]`` and both samples have ``|z_i| > max(0.05, 0.1 rms|z_i|)``.
    ``w1``, ``w2`` (n, 3), ``dt`` (n - 1,) s, ``pair`` (n - 1,) bool. Returns ``(e_plus, e_minus, count)``.
    """
    n = w1.shape[0]
    z = np.empty((2, n, 2))
    ax = np.empty((2, n))
    t1, t2 = _perpendicular_phasors(j1, w1, z[0], ax[0]), _perpendicular_phasors(j2, w2, z[1], ax[1])
    t1, t2 = t1 * t1, t2 * t2
    big = np.empty(n, dtype=np.bool_)
    for k in range(n):
        big[k] = (z[0, k, 0] ** 2 + z[0, k, 1] ** 2 > t1) & (z[1, k, 0] ** 2 + z[1, k, 1] ** 2 > t2)
    ep = np.empty(max(n - 1, 0))
    em = np.empty(max(n - 1, 0))
    m = 0
    for k in range(n - 1):
        if not (pair[k] and big[k] and big[k + 1]):
            continue
        for sgn in (1.0, -1.0):
            # ph = z2' conj(z1) at both samples (z2' = z2 or conj(z2)); the increment's phase
            ar, ai = z[1, k, 0], sgn * z[1, k, 1]
            br, bi = z[0, k, 0], z[0, k, 1]
            p0r, p0i = ar * br + ai * bi, ai * br - ar * bi
            ar, ai = z[1, k + 1, 0], sgn * z[1, k + 1, 1]
            br, bi = z[0, k + 1, 0], z[0, k + 1, 1]
            p1r, p1i = ar * br + ai * bi, ai * br - ar * bi
            dphi = atan2(p1i * p0r - p1r * p0i, p1r * p0r + p1i * p0i)
            rate = 0.5 * ((sgn * ax[1, k + 1] - ax[0, k + 1]) + (sgn * ax[1, k] - ax[0, k]))
            e = abs(wrap_mod(dphi + rate * dt[k]))
            if sgn > 0:
                ep[m] = e
            else:
                em[m] = e
        m += 1
    return ep[:m], em[:m], m


@numba.njit(cache=True)
def axis_gravity_statistics(acc1, acc2, j1, j2, ok):  # pragma: no cover - compiled
    """Sums ``(sum x x, sum y y, sum x y)`` of the specific force along the axis, ``x = j1 . a1``, ``y = j2 . a2``,
    over the rows where ``ok``; ``acc1``, ``acc2`` (n, 3) m/s^2."""
    sxx = syy = sxy = 0.0
    for k in range(acc1.shape[0]):
        if ok[k]:
            x = j1[0] * acc1[k, 0] + j1[1] * acc1[k, 1] + j1[2] * acc1[k, 2]
            y = j2[0] * acc2[k, 0] + j2[1] * acc2[k, 1] + j2[2] * acc2[k, 2]
            sxx += x * x
            syy += y * y
            sxy += x * y
    return sxx, syy, sxy


@numba.njit(cache=True)
def vertical_count(acc, j, k, cos_limit):  # pragma: no cover - compiled
    """Samples of ``acc`` (n, 3) m/s^2 (all finite) whose centred ``k``-sample moving average (shortened at the
    ends) is within the angle of cosine ``cos_limit`` of the line of unit ``j`` (3,)."""
    n = acc.shape[0]
    cs = np.zeros((n + 1, 3))
    for i in range(n):
        for c in range(3):
            cs[i + 1, c] = cs[i, c] + acc[i, c]
    h = k // 2
    count = 0
    for i in range(n):
        lo = min(max(i - h, 0), n)
        hi = min(max(i + h + 1, 0), n)
        m0 = (cs[hi, 0] - cs[lo, 0]) / (hi - lo)
        m1 = (cs[hi, 1] - cs[lo, 1]) / (hi - lo)
        m2 = (cs[hi, 2] - cs[lo, 2]) / (hi - lo)
        nm = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        if abs(m0 / nm * j[0] + m1 / nm * j[1] + m2 / nm * j[2]) > cos_limit:
            count += 1
    return count


# --- the orientation-based principal-axis fit (estimators.axes._principal_axes) -------------------------------


@numba.njit(cache=True, inline="always")
def _relative(q1, q2, i):  # pragma: no cover - compiled
    """``q1_i^-1 q2_i`` (4-tuple) of unit quaternions (w, x, y, z)."""
    return qmul(q1[i, 0], -q1[i, 1], -q1[i, 2], -q1[i, 3], q2[i, 0], q2[i, 1], q2[i, 2], q2[i, 3])


@numba.njit(cache=True)
def relative_scatter(q1, q2, ok):  # pragma: no cover - compiled
    """``sum q q^T`` (4, 4) of the relative orientations ``q = q1^-1 q2`` over the rows where ``ok``, and their
    count. ``q1``, ``q2`` (n, 4) unit quaternions (w, x, y, z)."""
    S = np.zeros((4, 4))
    n = 0
    for i in range(q1.shape[0]):
        if not ok[i]:
            continue
        q = _relative(q1, q2, i)
        for a in range(4):
            for b in range(4):
                S[a, b] += q[a] * q[b]
        n += 1
    return S, n


@numba.njit(cache=True)
def turned_scatter(q1, q2, ok, qm, min_rotation):  # pragma: no cover - compiled
    """``sum r r^T`` (3, 3) of the rotation vectors ``r = log(q qm^-1)`` (``q = q1^-1 q2``, angle in [0, pi], as
    :func:`imujoint.quat.to_rotvec`) longer than ``min_rotation`` rad, over the rows where ``ok``, and their
    count."""
    S = np.zeros((3, 3))
    m = 0
    r = np.empty(3)
    for i in range(q1.shape[0]):
        if not ok[i]:
            continue
        q = _relative(q1, q2, i)
        a0, a1, a2, a3 = qmul(q[0], q[1], q[2], q[3], qm[0], -qm[1], -qm[2], -qm[3])
        r[0], r[1], r[2] = log_quat(a0, a1, a2, a3)
        if math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) > min_rotation:
            for a in range(3):
                for b in range(3):
                    S[a, b] += r[a] * r[b]
            m += 1
    return S, m


@numba.njit(cache=True)
def axis_moments(q1, q2, ok, j1):  # pragma: no cover - compiled
    """Sum (3,), second moment ``sum d d^T`` (3, 3) and ``sum |d|^2`` of ``d = q^-1 j1 q`` (``j1`` in sensor 2's
    frame, ``q = q1^-1 q2``) over the rows where ``ok``."""
    s = np.zeros(3)
    M = np.zeros((3, 3))
    sq = 0.0
    for i in range(q1.shape[0]):
        if not ok[i]:
            continue
        q = _relative(q1, q2, i)
        d = rotate(q[0], -q[1], -q[2], -q[3], j1[0], j1[1], j1[2])
        for a in range(3):
            s[a] += d[a]
            for b in range(3):
                M[a, b] += d[a] * d[b]
            sq += d[a] * d[a]
    return s, M, sq
