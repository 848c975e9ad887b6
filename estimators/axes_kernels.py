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

:func:`relative_scatter`, :func:`turned_scatter` and :func:`axis_moments` are the sums of the
orientation-based principal-axis fit (``estimators.axes._principal_axes``): one pass each over the
orientations, no per-sample temporaries.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from imujoint.scalar import log_quat, qmul, rotate

__all__ = ["XTOL", "FTOL", "MAX_ITER", "MAX_DIRECT_LAGS", "perp_norm_row", "tangent", "residual_rows", "solve",
           "lag_correlation_length", "bartlett_cross", "sandwich_terms", "relative_scatter", "turned_scatter",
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


@numba.njit(cache=True)
def _normal_equations(j1, j2, T1, T2, w1, w2, f_scale, H, g):  # pragma: no cover - compiled
    """Huber cost ``sum rho(r)`` at ``(j1, j2)``; fills the Gauss-Newton ``H`` (4, 4) (inliers) and gradient ``g``.

    ``rho(r) = r^2 / 2`` for ``|r| <= f_scale``, ``f_scale |r| - f_scale^2 / 2`` beyond (the
    cost of ``least_squares(loss="huber")``); ``f_scale = inf``: plain least squares. The
    Jacobian row is ``(dn1/dj1 . T1, -dn2/dj2 . T2)`` from :func:`perp_norm_row`.
    """
    h00 = h10 = h11 = h20 = h21 = h22 = h30 = h31 = h32 = h33 = 0.0
    g0 = g1 = g2 = g3 = 0.0
    cost = 0.0
    p00, p10, p20, p01, p11, p21 = T1[0, 0], T1[1, 0], T1[2, 0], T1[0, 1], T1[1, 1], T1[2, 1]
    q00, q10, q20, q01, q11, q21 = T2[0, 0], T2[1, 0], T2[2, 0], T2[0, 1], T2[1, 1], T2[2, 1]
    for i in range(w1.shape[0]):
        n1, a0, a1, a2 = perp_norm_row(j1[0], j1[1], j1[2], w1[i, 0], w1[i, 1], w1[i, 2])
        n2, b0, b1, b2 = perp_norm_row(j2[0], j2[1], j2[2], w2[i, 0], w2[i, 1], w2[i, 2])
        r = n1 - n2
        r0 = a0 * p00 + a1 * p10 + a2 * p20
        r1 = a0 * p01 + a1 * p11 + a2 * p21
        r2 = -(b0 * q00 + b1 * q10 + b2 * q20)
        r3 = -(b0 * q01 + b1 * q11 + b2 * q21)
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
    for k in range(n):
        for a in range(d):
            sa = s[k, a]
            for b in range(d):
                out[a, b] += sa * (A[b] - c * B[b])
        for b in range(d):
            old = s[k - m, b] if k >= m else 0.0
            B[b] += A[b] + s[k, b] - (m + 1.0) * old
            A[b] += s[k, b] - old
    return out


@numba.njit(cache=True)
def sandwich_terms(J, r, f_scale):  # pragma: no cover - compiled
    """Huber terms of the sandwich covariance: ``H = sum_inliers J_k^T J_k`` (d, d), ``psi = clip(r, -f, f)`` (n,),
    the score rows ``s = J * psi`` (n, d) and ``S0 = s^T s`` (d, d); ``J`` (n, d), ``r`` (n,)."""
    n, d = J.shape
    H = np.zeros((d, d))
    S0 = np.zeros((d, d))
    psi = np.empty(n)
    s = np.empty((n, d))
    for k in range(n):
        inl = abs(r[k]) <= f_scale
        ps = min(max(r[k], -f_scale), f_scale)
        psi[k] = ps
        for a in range(d):
            s[k, a] = J[k, a] * ps
        for a in range(d):
            for b in range(d):
                S0[a, b] += s[k, a] * s[k, b]
                if inl:
                    H[a, b] += J[k, a] * J[k, b]
    return H, S0, psi, s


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
