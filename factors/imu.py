"""Raw-IMU factors on Rot3 states: gyroscope preintegration with a bias, and the gravity direction.

Gyroscope model (strapdown convention, as vqf): sample ``i`` is the mean rate over
``(t_{i-1}, t_i]``, so ``R_i = R_{i-1} Exp((w_i - b) dt_i)``. Between keyframes ``a`` and ``b``
the preintegrated rotation ``D(b) = prod Exp((w_i - b) dt_i)`` has the bias Jacobian
``J`` (``D(b + db) ~ D(b) Exp(J db)``), from the recursion ``J_i = Exp(phi_i)^T J_{i-1} -
Jr(phi_i) dt_i`` (Forster et al. 2017, eq. 44, exact to first order). Every sample between
keyframes gets its own ``D``, ``J`` from its keyframe: a per-sample factor on the orientation
``R_i = R_k D_i(b)`` is a factor on ``(R_k, b)`` with the chain rule of :func:`attach`.

Factors (each one residual with its Jacobians, whitened, defined once as a compiled row kernel;
the fast path evaluates all rows at once, the gtsam factors call the same kernel for one row):

- gyroscope between keyframes (:func:`gyro_rows`): ``r = Log(D^T R_a^T R_b) / sigma``, with
  ``sigma^2 = gyro_density^2 T + gap_density^2 T_gap`` (``T`` the interval, ``T_gap`` its part
  without gyroscope samples, bridged by holding the last rate). The residual of gtsam's
  ``AHRSFactor`` at its preintegration bias, up to the sign (gtsam takes ``Log(R_b^T R_a D)``;
  tests/test_joint_graph_factors.py checks it);
- gravity direction (:func:`gravity_rows`): ``r = (R^T e_z - f / |f|) / sigma`` with ``f`` the
  specific force (the accelerometer), in units of g; ``sigma^2 = acc_density^2 / dt + (|f| / g -
  1)^2`` down-weights samples whose magnitude shows a linear acceleration (a linear
  acceleration of ``a g`` turns the measured direction by up to ``a`` rad).

References
----------
C. Forster, L. Carlone, F. Dellaert, D. Scaramuzza, "On-Manifold Preintegration for Real-Time
Visual-Inertial Odometry", IEEE T-RO 33(1), 2017, doi:10.1109/TRO.2016.2597321.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import so3

__all__ = [
    "preintegrate",
    "gyro_row",
    "gyro_rows",
    "gravity_row",
    "gravity_rows",
    "attach_row",
    "attach",
    "gravity_sigma",
    "segment",
    "gyro_custom_factor",
    "gravity_custom_factor",
]

Array = NDArray[np.float64]


@numba.njit(cache=True, nogil=True)
def preintegrate(gyr, dt, bias, stride, gyro_var, gap_var):  # pragma: no cover - compiled
    """Per-sample and per-interval preintegration at ``bias``.

    Parameters
    ----------
    gyr : (N, 3) rad/s, NaN rows are dropouts (the last valid rate is held)
    dt : (N,) s, ``dt[i] = t_i - t_{i-1}`` (``dt[0]`` unused)
    bias : (3,) rad/s
    stride : int, keyframes at samples 0, stride, 2 stride, ...
    gyro_var, gap_var : float, rad^2/s: squared densities of the rate noise and of a dropout

    Returns
    -------
    dR, Jb : (N, 3, 3) rotation from sample i's keyframe to sample i, and its bias Jacobian
    D, J : (K-1, 3, 3) the same over each keyframe interval; var : (K-1,) rad^2, its variance
    """
    n = gyr.shape[0]
    K = (n - 1) // stride + 1
    dR = np.empty((n, 3, 3))
    Jb = np.empty((n, 3, 3))
    D = np.empty((max(K - 1, 0), 3, 3))
    J = np.empty((max(K - 1, 0), 3, 3))
    var = np.empty(max(K - 1, 0))
    # scalar inner loop without allocations: E = Exp(phi) = I + a K + b K^2, Jr(phi) = I - b K + c K^2 with
    # K = [phi]x and K^2 = phi phi^T - |phi|^2 I (so3.exp_jr, expanded)
    R = np.eye(3)
    B = np.zeros((3, 3))
    E = np.empty((3, 3))
    Jr = np.empty((3, 3))
    T = np.empty((3, 3))
    Kx = np.empty((3, 3))
    v = 0.0
    w0 = w1 = w2 = 0.0
    for i in range(n):
        if i > 0:
            if np.isfinite(gyr[i, 0]):
                w0, w1, w2 = gyr[i, 0], gyr[i, 1], gyr[i, 2]
                v += gyro_var * dt[i]
            else:
                v += (gyro_var + gap_var) * dt[i]
            p0, p1, p2 = (w0 - bias[0]) * dt[i], (w1 - bias[1]) * dt[i], (w2 - bias[2]) * dt[i]
            th2 = p0 * p0 + p1 * p1 + p2 * p2
            th = math.sqrt(th2)
            if th < 1e-6:
                ca, cb, cc = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0
            else:
                sn = math.sin(th)
                ca, cb, cc = sn / th, (1.0 - math.cos(th)) / th2, (th - sn) / (th2 * th)
            Kx[0, 0], Kx[0, 1], Kx[0, 2] = 0.0, -p2, p1
            Kx[1, 0], Kx[1, 1], Kx[1, 2] = p2, 0.0, -p0
            Kx[2, 0], Kx[2, 1], Kx[2, 2] = -p1, p0, 0.0
            pp = (p0, p1, p2)
            for r in range(3):
                for c in range(3):
                    k2 = pp[r] * pp[c] - (th2 if r == c else 0.0)
                    d = 1.0 if r == c else 0.0
                    E[r, c] = d + ca * Kx[r, c] + cb * k2
                    Jr[r, c] = d - cb * Kx[r, c] + cc * k2
            for r in range(3):  # B <- E^T B - Jr dt
                for c in range(3):
                    T[r, c] = E[0, r] * B[0, c] + E[1, r] * B[1, c] + E[2, r] * B[2, c] - Jr[r, c] * dt[i]
            B[:, :] = T
            for r in range(3):  # R <- R E
                for c in range(3):
                    T[r, c] = R[r, 0] * E[0, c] + R[r, 1] * E[1, c] + R[r, 2] * E[2, c]
            R[:, :] = T
            if i % stride == 0:
                k = i // stride - 1
                D[k] = R
                J[k] = B
                var[k] = v
                R[:, :] = 0.0
                R[0, 0] = R[1, 1] = R[2, 2] = 1.0
                B[:, :] = 0.0
                v = 0.0
        dR[i] = R
        Jb[i] = B
    return dR, Jb, D, J, var


@numba.njit(cache=True, inline="always")
def gyro_row(Ra, Rb, D, J, inv_sigma, r, Ja, Jb, Jp, T, E):  # pragma: no cover - compiled
    """One gyroscope factor: ``r = Log(D^T Ra^T Rb) * inv_sigma`` (3,) and ``dr/dRa``, ``dr/dRb``, ``dr/db`` (3, 3).

    ``Ra``, ``Rb`` (3, 3) keyframe orientations, ``D``, ``J`` (3, 3) the preintegrated rotation and its
    bias Jacobian, ``inv_sigma`` float; written into ``r``, ``Ja``, ``Jb``, ``Jp`` (right perturbations).
    ``T``, ``E`` (3, 3): work arrays (overwritten; no allocation per row).
    """
    so3.mtm_to(Ra, Rb, T)  # Ra^T Rb
    so3.mtm_to(D, T, E)  # E = D^T Ra^T Rb
    so3.log_to(E, r)
    so3.jr_inv_to(r, Jb)  # Jr^-1(e); dr/dRb = Jr^-1(e) / sigma
    for a in range(3):  # dr/dRa = -Jr^-1(e) Rb^T Ra / sigma = -Jr^-1(e) T^T / sigma
        for c in range(3):
            Ja[a, c] = -(Jb[a, 0] * T[c, 0] + Jb[a, 1] * T[c, 1] + Jb[a, 2] * T[c, 2]) * inv_sigma
    so3.mtm_to(E, J, T)  # dr/db = -Jr^-1(e) E^T J / sigma
    for a in range(3):
        for c in range(3):
            Jp[a, c] = -(Jb[a, 0] * T[0, c] + Jb[a, 1] * T[1, c] + Jb[a, 2] * T[2, c]) * inv_sigma
    for a in range(3):
        r[a] *= inv_sigma
        for c in range(3):
            Jb[a, c] *= inv_sigma


@numba.njit(cache=True)
def gyro_rows(Ra, Rb, D, J, inv_sigma):  # pragma: no cover - compiled
    """:func:`gyro_row` for ``n`` factors: ``Ra``, ``Rb``, ``D``, ``J`` (n, 3, 3), ``inv_sigma`` (n,).

    Returns ``r`` (n, 3) and ``dr/dRa``, ``dr/dRb``, ``dr/db`` (n, 3, 3) each.
    """
    n = Ra.shape[0]
    r = np.empty((n, 3))
    Ja = np.empty((n, 3, 3))
    Jbb = np.empty((n, 3, 3))
    Jp = np.empty((n, 3, 3))
    T = np.empty((3, 3))
    E = np.empty((3, 3))
    for i in range(n):
        gyro_row(Ra[i], Rb[i], D[i], J[i], inv_sigma[i], r[i], Ja[i], Jbb[i], Jp[i], T, E)
    return r, Ja, Jbb, Jp


@numba.njit(cache=True, inline="always")
def gravity_row(R, f, inv_sigma, r, JR):  # pragma: no cover - compiled
    """One gravity-direction factor: ``r = (R^T e_z - f/|f|) * inv_sigma`` (3,) and ``dr/dR`` (3, 3).

    ``R`` (3, 3) the orientation, ``f`` (3,) specific force (any unit), ``inv_sigma`` float (> 0);
    written into ``r``, ``JR``.
    """
    u0, u1, u2 = R[2, 0], R[2, 1], R[2, 2]  # R^T e_z
    s = inv_sigma
    nf = math.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2)
    r[0] = (u0 - f[0] / nf) * s
    r[1] = (u1 - f[1] / nf) * s
    r[2] = (u2 - f[2] / nf) * s
    # (R Exp(d))^T e_z ~ u + u x d: the Jacobian is [u]x
    JR[0, 0], JR[0, 1], JR[0, 2] = 0.0, -u2 * s, u1 * s
    JR[1, 0], JR[1, 1], JR[1, 2] = u2 * s, 0.0, -u0 * s
    JR[2, 0], JR[2, 1], JR[2, 2] = -u1 * s, u0 * s, 0.0


@numba.njit(cache=True)
def gravity_rows(R, f, inv_sigma):  # pragma: no cover - compiled
    """:func:`gravity_row` for ``n`` samples: residuals (n, 3) and ``dr/dR`` (n, 3, 3).

    ``R`` (n, 3, 3) orientations, ``f`` (n, 3) specific force (any unit), ``inv_sigma`` (n,)
    (0 for a row without a measurement: zero residual and Jacobian).
    """
    n = R.shape[0]
    r = np.zeros((n, 3))
    JR = np.zeros((n, 3, 3))
    for i in range(n):
        if inv_sigma[i] != 0.0:
            gravity_row(R[i], f[i], inv_sigma[i], r[i], JR[i])
    return r, JR


@numba.njit(cache=True, inline="always")
def attach_row(JR, dR, Jb, Jk, Jp):  # pragma: no cover - compiled
    """Chain rule of ``R_i = R_k D_i(b)`` for one factor: ``Jk = JR D_i^T``, ``Jp = JR J_i`` ((m, 3) each, written).

    ``JR`` (m, 3) the Jacobian with respect to ``R_i``; ``dR``, ``Jb`` (3, 3) ``D_i`` and its bias Jacobian.
    """
    for a in range(JR.shape[0]):
        for c in range(3):
            Jk[a, c] = JR[a, 0] * dR[c, 0] + JR[a, 1] * dR[c, 1] + JR[a, 2] * dR[c, 2]
            Jp[a, c] = JR[a, 0] * Jb[0, c] + JR[a, 1] * Jb[1, c] + JR[a, 2] * Jb[2, c]


@numba.njit(cache=True)
def attach(JR, dR, Jb):  # pragma: no cover - compiled
    """:func:`attach_row` for ``n`` factors: ``dr/dR_k``, ``dr/db`` (n, m, 3) each."""
    n, m = JR.shape[0], JR.shape[1]
    Jk = np.empty((n, m, 3))
    Jp = np.empty((n, m, 3))
    for i in range(n):
        attach_row(JR[i], dR[i], Jb[i], Jk[i], Jp[i])
    return Jk, Jp


def gravity_sigma(acc: ArrayLike, g: float, dt: ArrayLike, acc_density: float) -> Array:
    """Per-sample std (N,) of the gravity-direction residual: ``sqrt(acc_density^2 / dt + (|f|/g - 1)^2)``.

    ``acc`` (N, 3) m/s^2 (NaN rows: no measurement, std inf), ``g`` m/s^2 (the sensor's median
    ``|f|``), ``dt`` (N,) s the sample interval, ``acc_density`` rad sqrt(s).
    """
    a = np.asarray(acc, dtype=float)
    # |f| by columns, in the order of numpy's row norm (the same numbers, faster)
    norm = np.sqrt(a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1] + a[:, 2] * a[:, 2]) if a.shape[1] == 3 else \
        np.linalg.norm(a, axis=1)
    m = norm / g - 1.0
    s = np.sqrt(acc_density**2 / np.asarray(dt, dtype=float) + m * m)
    return np.where(np.isfinite(s), s, np.inf)


def segment(gyr: Array, dt: Array, bias: Array, gyro_var: float, gap_var: float) -> tuple[Array, Array, float]:
    """Preintegration over one segment (its first sample is the keyframe): ``D``, ``J`` (3, 3) and the variance."""
    dR, Jb, D, J, var = preintegrate(gyr, dt, bias, gyr.shape[0] - 1, gyro_var, gap_var)
    return D[0], J[0], float(var[0])


# --- gtsam factors: thin wrappers that call the kernels above ------------------------------------------------------


def _gyro_error(gyr: Array, dt: Array, gyro_var: float, gap_var: float, this: Any, values: Any,
                jacobians: list | None) -> Array:
    ka, kb, kp = this.keys()
    Ra, Rb = values.atRot3(ka).matrix(), values.atRot3(kb).matrix()
    b = np.asarray(values.atVector(kp), dtype=float)
    D, J, var = segment(gyr, dt, b, gyro_var, gap_var)
    r, Ja, Jb, Jp = gyro_rows(Ra[None], Rb[None], D[None], J[None], np.array([1.0 / math.sqrt(var)]))
    if jacobians is not None:
        jacobians[0], jacobians[1], jacobians[2] = Ja[0], Jb[0], Jp[0]
    return r[0]


def gyro_custom_factor(ka: int, kb: int, kp: int, gyr: ArrayLike, dt: ArrayLike, gyro_var: float,
                       gap_var: float, noise: Any) -> Any:
    """``gtsam.CustomFactor`` of :func:`gyro_rows` on ``(Rot3 ka, Rot3 kb, Vector3 bias kp)``.

    ``gyr`` (s+1, 3), ``dt`` (s+1,) the samples from keyframe ``ka`` to keyframe ``kb`` (the first
    row is the keyframe's own sample, unused); the preintegration is redone at the current bias.
    ``noise``: a unit (optionally robust) 3-D noise model, the residual is whitened here.
    """
    import gtsam

    err = functools.partial(_gyro_error, np.ascontiguousarray(gyr, dtype=float),
                            np.ascontiguousarray(dt, dtype=float), float(gyro_var), float(gap_var))
    return gtsam.CustomFactor(noise, [ka, kb, kp], err)


def _gravity_error(gyr: Array, dt: Array, f: Array, inv_sigma: float, this: Any, values: Any,
                   jacobians: list | None) -> Array:
    kk, kp = this.keys()
    Rk = values.atRot3(kk).matrix()
    b = np.asarray(values.atVector(kp), dtype=float)
    if gyr.shape[0] > 1:
        D, J, _ = segment(gyr, dt, b, 0.0, 0.0)
    else:
        D, J = np.eye(3), np.zeros((3, 3))
    r, JR = gravity_rows((Rk @ D)[None], f[None], np.array([inv_sigma]))
    if jacobians is not None:
        Jk, Jp = attach(JR, D[None], J[None])
        jacobians[0], jacobians[1] = Jk[0], Jp[0]
    return r[0]


def gravity_custom_factor(kk: int, kp: int, gyr: ArrayLike, dt: ArrayLike, f: ArrayLike, sigma: float,
                          noise: Any) -> Any:
    """``gtsam.CustomFactor`` of :func:`gravity_rows` for one sample, on ``(Rot3 keyframe kk, Vector3 bias kp)``.

    ``gyr``, ``dt`` the samples from the keyframe to this sample (one row: the sample is the
    keyframe), ``f`` (3,) its specific force, ``sigma`` its std (:func:`gravity_sigma`).
    """
    import gtsam

    err = functools.partial(_gravity_error, np.ascontiguousarray(gyr, dtype=float),
                            np.ascontiguousarray(dt, dtype=float), np.asarray(f, dtype=float), 1.0 / float(sigma))
    return gtsam.CustomFactor(noise, [kk, kp], err)
