"""Joint factors between the two sensors' Rot3 states: the hinge axis and the joint-centre acceleration.

Both are one residual, the agreement of two vectors seen from the two sensors, ``R1 u = R2 v`` in
the common earth frame, expressed in sensor 1's frame (:func:`agreement_rows`):

    r = (u - R1^T R2 v) / sigma        dr/dR1 = -[w]x / sigma,  dr/dR2 = R1^T R2 [v]x / sigma

with ``w = R1^T R2 v``. Its norm is that of ``R1 u - R2 v``, so the cost and the robust weights are
those of the earth-frame difference; but it depends on the relative rotation alone, so a common
rotation of both sensors about the vertical (the unobservable common heading) leaves the residual
vector unchanged. In the earth frame it would turn the residual vector with it, and Gauss-Newton
(which sees ``|r + J d|^2``, not ``|r|^2``) would give that nearly free direction a curvature of
``sum |e_z x r_i|^2 / sigma_i^2``: with a stiff hinge and the joint-centre residual of fast motion
that spurious curvature dominated the true one of the common-heading/bias mode, and the steps fell
short by a constant factor (rig data_1D_04: 20 iterations at a rate of 0.95, against 4 in this form).

- hinge: ``u = j1``, ``v = j2`` the joint axis in each sensor frame (unit): a hinge keeps the
  axis common to both segments. ``sigma`` (unitless, about rad) is the joint's non-hinge motion
  plus the model error, estimated per recording (:func:`residual_density`);
- joint centre (Weygers & Kok 2020): ``u = f1 + w1 x (w1 x r1) + dw1 x r1`` with ``f1`` the
  specific force, ``w1``, ``dw1`` the angular rate and acceleration and ``r1`` the lever arm from
  sensor 1 to the joint centre (sensor frame), ``v`` the same for sensor 2
  (:func:`joint_centre_vectors`): both equal the specific force of the joint centre in the earth
  frame. ``sigma`` in m/s^2.

References
----------
D. Weygers, M. Kok et al., "Drift-Free Inertial Sensor-Based Joint Kinematics for Long-Term
Arbitrary Movements", IEEE Sensors Journal 20(14), 2020, doi:10.1109/JSEN.2020.2982459.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from imujoint.recording import InputError
from imujoint.stats import median

from .imu import attach, segment

__all__ = ["agreement_row", "agreement_rows", "joint_centre_vectors", "residual_density", "agreement_custom_factor"]

Array = NDArray[np.float64]


@numba.njit(cache=True, inline="always")
def agreement_row(R1, u, R2, v, inv_sigma, r, J1, J2):  # pragma: no cover - compiled
    """One agreement factor: ``r = (u - R1^T R2 v) * inv_sigma`` (3,) and ``dr/dR1``, ``dr/dR2`` (3, 3).

    ``R1``, ``R2`` (3, 3); ``u``, ``v`` (3,); ``inv_sigma`` float; written into ``r``, ``J1``, ``J2``.
    The residual is ``R1^T (R1 u - R2 v)``: the disagreement in sensor 1's frame, a function of the
    relative rotation alone (see the module docstring).
    """
    s = inv_sigma
    v0, v1, v2 = v[0], v[1], v[2]
    # M = R1^T R2; w = M v; J2 = M [v]x s; J1 = -[w]x s
    w0 = w1 = w2 = 0.0
    for a in range(3):
        M0 = R1[0, a] * R2[0, 0] + R1[1, a] * R2[1, 0] + R1[2, a] * R2[2, 0]
        M1 = R1[0, a] * R2[0, 1] + R1[1, a] * R2[1, 1] + R1[2, a] * R2[2, 1]
        M2 = R1[0, a] * R2[0, 2] + R1[1, a] * R2[1, 2] + R1[2, a] * R2[2, 2]
        wa = M0 * v0 + M1 * v1 + M2 * v2
        r[a] = (u[a] - wa) * s
        # rows of M [v]x: (M1 v2 - M2 v1, M2 v0 - M0 v2, M0 v1 - M1 v0)
        J2[a, 0] = (M1 * v2 - M2 * v1) * s
        J2[a, 1] = (M2 * v0 - M0 * v2) * s
        J2[a, 2] = (M0 * v1 - M1 * v0) * s
        if a == 0:
            w0 = wa
        elif a == 1:
            w1 = wa
        else:
            w2 = wa
    # -[w]x
    J1[0, 0], J1[0, 1], J1[0, 2] = 0.0, w2 * s, -w1 * s
    J1[1, 0], J1[1, 1], J1[1, 2] = -w2 * s, 0.0, w0 * s
    J1[2, 0], J1[2, 1], J1[2, 2] = w1 * s, -w0 * s, 0.0


@numba.njit(cache=True)
def agreement_rows(R1, u, R2, v, inv_sigma):  # pragma: no cover - compiled
    """:func:`agreement_row` for ``n`` samples: residuals (n, 3) and ``dr/dR1``, ``dr/dR2`` (n, 3, 3).

    ``R1``, ``R2`` (n, 3, 3); ``u``, ``v`` (n, 3) (rows of NaN or ``inv_sigma`` 0: no factor).
    """
    n = R1.shape[0]
    r = np.zeros((n, 3))
    J1 = np.zeros((n, 3, 3))
    J2 = np.zeros((n, 3, 3))
    for i in range(n):
        if inv_sigma[i] != 0.0:
            agreement_row(R1[i], u[i], R2[i], v[i], inv_sigma[i], r[i], J1[i], J2[i])
    return r, J1, J2


def joint_centre_vectors(gyr: ArrayLike, acc: ArrayLike, lever: ArrayLike, t: ArrayLike) -> Array:
    """``f + w x (w x r) + dw x r`` (N, 3) m/s^2: the joint centre's specific force in the sensor frame.

    ``gyr`` (N, 3) rad/s, ``acc`` (N, 3) m/s^2, ``lever`` (3,) m from the sensor to the joint
    centre (sensor frame), ``t`` (N,) s. The angular acceleration is the central difference of
    the rate (one-sided at the ends; ``np.gradient``'s second-order formula on uneven times); NaN
    where a sample or a neighbour is missing. One compiled pass, the numbers of
    ``acc + np.cross(w, np.cross(w, r)) + np.cross(np.gradient(w, t, axis=0), r)`` bitwise.
    """
    w = np.ascontiguousarray(gyr, dtype=float)
    f = np.ascontiguousarray(acc, dtype=float)
    r = np.ascontiguousarray(lever, dtype=float)
    tt = np.asarray(t, dtype=float)
    if w.ndim != 2 or w.shape[1] != 3 or f.shape != w.shape or r.shape != (3,) or tt.shape != (w.shape[0],):
        raise InputError(f"joint_centre_vectors: expected gyr, acc (N, 3), lever (3,), t (N,), got shapes "
                         f"{w.shape}, {f.shape}, {r.shape}, {tt.shape}")
    d = np.diff(tt)
    uniform = d.size > 0 and bool((d == d[0]).all())  # np.gradient's scalar spacing then
    return _centre_vectors(w, f, r, np.ascontiguousarray(d), uniform)


@numba.njit(cache=True)
def _centre_vectors(w, f, r, d, uniform):  # pragma: no cover - compiled
    """:func:`joint_centre_vectors` with the time steps ``d`` (N - 1,) (``uniform``: all equal)."""
    n = w.shape[0]
    out = np.empty((n, 3))
    dw = np.zeros(3)
    r0, r1, r2 = r[0], r[1], r[2]
    for i in range(n):
        if n < 2:
            dw[0] = dw[1] = dw[2] = 0.0
        elif i == 0 or i == n - 1:
            lo, hi = (0, 1) if i == 0 else (n - 2, n - 1)
            h = d[0] if uniform else d[lo]
            for c in range(3):
                dw[c] = (w[hi, c] - w[lo, c]) / h
        elif uniform:
            for c in range(3):
                dw[c] = (w[i + 1, c] - w[i - 1, c]) / (2.0 * d[0])
        else:
            dx1, dx2 = d[i - 1], d[i]
            a = -dx2 / (dx1 * (dx1 + dx2))
            b = (dx2 - dx1) / (dx1 * dx2)
            cc = dx1 / (dx2 * (dx1 + dx2))
            for c in range(3):
                dw[c] = a * w[i - 1, c] + b * w[i, c] + cc * w[i + 1, c]
        w0, w1, w2 = w[i, 0], w[i, 1], w[i, 2]
        u0, u1, u2 = w1 * r2 - w2 * r1, w2 * r0 - w0 * r2, w0 * r1 - w1 * r0  # w x r
        out[i, 0] = f[i, 0] + (w1 * u2 - w2 * u1) + (dw[1] * r2 - dw[2] * r1)
        out[i, 1] = f[i, 1] + (w2 * u0 - w0 * u2) + (dw[2] * r0 - dw[0] * r2)
        out[i, 2] = f[i, 2] + (w0 * u1 - w1 * u0) + (dw[0] * r1 - dw[1] * r0)
    return out


#: Floor of an estimated joint density, rad sqrt(s): the angle random walk of a consumer MEMS gyroscope
#: (0.1-0.3 deg/sqrt(h) = 0.5-1.5e-4 rad/sqrt(s)). No joint constraint between two fused sensors holds
#: better than their own integrated rate noise; a smaller residual comes only from exact synthetic data,
#: where it would make the weights infinite.
DENSITY_FLOOR = 1e-4


@functools.cache
def _chi2_median(dof: int) -> float:
    """The median of chi^2(``dof``)."""
    from scipy.stats import chi2

    return float(chi2.ppf(0.5, dof))


def residual_density(res: ArrayLike, dt: float, dof: int = 2) -> tuple[float, float, float]:
    """White-noise density equivalent to a correlated residual: ``(density, std, tau)``.

    ``res`` (N, 3) residual vectors (NaN rows skipped) with ``dof`` effective components.
    ``std``: robust per-component scale, ``sqrt(median |r|^2 / m)`` with ``m`` the median of
    chi^2(dof). ``tau`` (s): the integral correlation time of the residual (autocorrelation
    summed up to its first zero crossing, at least one sample). A residual of std ``s``
    correlated over ``tau`` carries the information of white noise of density
    ``s sqrt(2 tau)``: its per-sample std at sample interval ``dt`` is then
    ``density / sqrt(dt)``, independent of the sampling rate. The density is at least
    :data:`DENSITY_FLOOR`.
    """
    from scipy import fft

    a = np.asarray(res, dtype=float)
    finite = np.isfinite(a)
    if not finite.all():
        a = a[finite.all(axis=1)]
    if a.shape[0] < 10:
        raise InputError(f"residual_density: expected at least 10 finite residual rows (samples with both sensors "
                         f"present), got {a.shape[0]}: the recording is too short to estimate the joint's density")
    # |r|^2; for three components by columns in numpy's order of the row sum (the same numbers, faster)
    e2 = a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1] + a[:, 2] * a[:, 2] if a.shape[1] == 3 else np.sum(a * a, axis=1)
    s = math.sqrt(median(e2) / _chi2_median(dof))
    x = np.ascontiguousarray(a.T)  # (3, n): each component contiguous for the medians and the transforms
    x -= np.array([[median(c)] for c in x])
    if not np.any(x):  # a constant (e.g. exactly zero) residual: no correlation time to measure
        return DENSITY_FLOOR, s, dt
    n = x.shape[1]
    # zero-padded to at least 2n - 1 (no circular wrap of the lags < n), a length with small prime factors; the sum
    # of the components' autocorrelations as one inverse transform of their summed power spectra
    m = fft.next_fast_len(2 * n, real=True)
    power = np.zeros(m // 2 + 1)
    for comp in x:  # one transform per component: the same numbers as one call on all, in about half the time
        f = fft.rfft(comp, n=m)
        power += f.real * f.real + f.imag * f.imag
    ac = fft.irfft(power, n=m)[:n]
    ac = ac / ac[0]
    neg = np.flatnonzero(ac <= 0.0)
    stop = int(neg[0]) if neg.size else n
    tau = max(float(np.sum(ac[:stop])) - 0.5, 0.5) * dt  # trapezoid: the lag-0 term counts half
    return max(s * math.sqrt(2.0 * tau), DENSITY_FLOOR), s, tau


def _agreement_error(seg1: tuple[Array, Array], seg2: tuple[Array, Array], u: Array, v: Array, inv_sigma: float,
                     this: Any, values: Any, jacobians: list | None) -> Array:
    k1, k2, kb1, kb2 = this.keys()
    Rs, Ds, Js = [], [], []
    for key, kb, (gyr, dt) in ((k1, kb1, seg1), (k2, kb2, seg2)):
        Rk = values.atRot3(key).matrix()
        if gyr.shape[0] > 1:
            D, J, _ = segment(gyr, dt, np.asarray(values.atVector(kb), dtype=float), 0.0, 0.0)
        else:
            D, J = np.eye(3), np.zeros((3, 3))
        Rs.append(Rk @ D)
        Ds.append(D)
        Js.append(J)
    r, J1, J2 = agreement_rows(Rs[0][None], u[None], Rs[1][None], v[None], np.array([inv_sigma]))
    if jacobians is not None:
        a1, p1 = attach(J1, Ds[0][None], Js[0][None])
        a2, p2 = attach(J2, Ds[1][None], Js[1][None])
        jacobians[0], jacobians[1], jacobians[2], jacobians[3] = a1[0], a2[0], p1[0], p2[0]
    return r[0]


def agreement_custom_factor(k1: int, k2: int, kb1: int, kb2: int, seg1: tuple[ArrayLike, ArrayLike],
                            seg2: tuple[ArrayLike, ArrayLike], u: ArrayLike, v: ArrayLike, sigma: float,
                            noise: Any) -> Any:
    """``gtsam.CustomFactor`` of :func:`agreement_rows` for one sample on ``(R1_k, R2_k, b1, b2)``.

    ``seg1``, ``seg2``: ``(gyr, dt)`` of each sensor from the keyframe to this sample (one row:
    the sample is the keyframe); ``u``, ``v`` (3,); ``sigma`` the residual std; ``noise`` a unit
    (optionally robust) 3-D noise model.
    """
    import gtsam

    def arr(s: tuple[ArrayLike, ArrayLike]) -> tuple[Array, Array]:
        return np.ascontiguousarray(s[0], dtype=float), np.ascontiguousarray(s[1], dtype=float)

    err = functools.partial(_agreement_error, arr(seg1), arr(seg2), np.asarray(u, dtype=float),
                            np.asarray(v, dtype=float), 1.0 / float(sigma))
    return gtsam.CustomFactor(noise, [k1, k2, kb1, kb2], err)
