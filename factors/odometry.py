"""Gyroscope odometry of the heading offset, and inclination weighting of the hinge factor.

Odometry
--------
An orientation estimate integrates its own gyroscope and corrects the result:
``q_{k+1} = C_k q_k exp(w_{k+1} dt)`` with a small earth-frame correction ``C_k``
(accelerometer tilt corrections, magnetometer heading corrections, bias
estimates). The heading part of ``C_k`` (its twist about the vertical),

    u_k = twist_z( q_{k+1} (q_k exp(w_{k+1} dt))^-1 ),

is how much the estimate turned its heading beyond what the gyroscope measured.
The heading error ``e`` of the orientation against the true one changes by
``u_k`` plus the earth-vertical component of the gyroscope's own bias; with the
bias the estimate subtracted (``w - b_est`` in place of ``w``), of its bias
*error* only. So the heading offset ``delta = e2 - e1`` follows the known path

    U_k = sum_{i<k} (u2_i - u1_i)

up to the integrated bias difference, which changes slowly. Smoothing
``eps = delta - U`` instead of ``delta`` lets a disturbance-driven heading offset
change as fast as it likes: the drift model only has to carry the slow
bias-difference term. For the hinge factor ``Rz(-delta) h2 - h1`` this is a
change of variables: ``h2`` is turned by ``Rz(-U)`` beforehand.

Requires the gyroscope samples the orientations were computed from, with the
delta-angle convention of strapdown integration (sample ``k+1`` is the mean rate
over ``(t_k, t_{k+1}]``), as vqf uses them.

Inclination weighting
---------------------
An inclination (tilt) error ``e_tilt`` of an orientation moves the horizontal
projection of the joint axis by about ``e_tilt |j_z|``: nothing for a horizontal
axis, fully for a vertical one. The hinge residual's standard deviation per
sample is then ``sigma_k = sqrt(sigma^2 + tilt_sigma^2 (j1z^2 + j2z^2))``; scaling
``h1``, ``h2`` by ``sigma / sigma_k`` applies it with one noise model.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from imujoint.scalar import atan2, half_angle

__all__ = ["increment", "heading_increments", "odometry_path", "odometry_offset", "tilt_factor", "tilt_scale"]

Array = NDArray[np.float64]


@numba.njit(cache=True, inline="always")
def increment(qa, qb, w, dt):  # pragma: no cover - compiled
    """Twist about earth z (rad) of ``qb (qa exp(w dt))^-1`` for one interval; NaN if an input is NaN.

    ``qa``, ``qb`` (4,) wxyz, ``w`` (3,) rad/s, ``dt`` s. Scalar code shared by the batch
    and the online paths, so both give the same numbers to the last bit.
    """
    rx, ry, rz = w[0] * dt, w[1] * dt, w[2] * dt
    ang = math.sqrt(rx * rx + ry * ry + rz * rz)
    if ang <= math.pi:  # cos, sin of ang / 2 without a libm call (imujoint.scalar, within 4e-16)
        c, sh = half_angle(ang)
    else:
        c, sh = math.cos(0.5 * ang), math.sin(0.5 * ang)
    if ang > 1e-8:
        k = sh / ang
    else:
        k = 0.5 - ang * ang / 48.0
    e0, e1, e2, e3 = c, k * rx, k * ry, k * rz
    a0, a1, a2, a3 = qa[0], qa[1], qa[2], qa[3]
    # p = qa * e
    p0 = a0 * e0 - a1 * e1 - a2 * e2 - a3 * e3
    p1 = a0 * e1 + a1 * e0 + a2 * e3 - a3 * e2
    p2 = a0 * e2 - a1 * e3 + a2 * e0 + a3 * e1
    p3 = a0 * e3 + a1 * e2 - a2 * e1 + a3 * e0
    # d = qb * conj(p): only w and z are needed
    b0, b1, b2, b3 = qb[0], qb[1], qb[2], qb[3]
    d0 = b0 * p0 + b1 * p1 + b2 * p2 + b3 * p3
    d3 = -b0 * p3 - b1 * p2 + b2 * p1 + b3 * p0
    u = 2.0 * atan2(d3, d0)  # imujoint.scalar's (within 2 ulp of libm; NaN in, NaN out)
    if u > math.pi:
        u -= 2.0 * math.pi
    elif u <= -math.pi:
        u += 2.0 * math.pi
    return u


@numba.njit(cache=True)
def _increments(q, w, t, out):  # pragma: no cover - compiled
    for k in range(q.shape[0] - 1):
        out[k] = increment(q[k], q[k + 1], w[k + 1], t[k + 1] - t[k])


def heading_increments(quat: ArrayLike, gyr: ArrayLike, t: ArrayLike) -> Array:
    """Heading turned by the orientation estimate beyond its gyroscope, per interval, (N-1,) rad.

    ``quat`` (N, 4) sensor -> earth, ``gyr`` (N, 3) rad/s (sample ``k+1`` covers the
    interval ``(t_k, t_{k+1}]``), ``t`` (N,) s. NaN where a sample involved is NaN.
    """
    q = np.ascontiguousarray(quat, dtype=float)
    w = np.ascontiguousarray(gyr, dtype=float)
    tt = np.ascontiguousarray(t, dtype=float)
    out = np.empty(max(q.shape[0] - 1, 0))
    _increments(q, w, tt, out)
    return out


def odometry_path(quat1: ArrayLike, gyr1: ArrayLike, quat2: ArrayLike, gyr2: ArrayLike, t: ArrayLike,
                  bias1: ArrayLike | None = None, bias2: ArrayLike | None = None) -> tuple[Array, NDArray[np.bool_]]:
    """The heading-offset path ``U`` (N,) rad, ``U_0 = 0``, and its gaps (N-1,) bool.

    ``bias1``, ``bias2`` (N, 3) rad/s, optional: the gyroscope bias each orientation
    estimate subtracted; the odometry then integrates the rate the estimate
    integrated, and what is left for the drift model is the bias *error*. Intervals
    touching a dropout (NaN) contribute 0 and are marked in ``gaps``: the drift
    model bridges them with the orientation-only noise density.
    """
    w1 = np.asarray(gyr1, dtype=float) if bias1 is None else np.asarray(gyr1, dtype=float) - np.asarray(bias1)
    w2 = np.asarray(gyr2, dtype=float) if bias2 is None else np.asarray(gyr2, dtype=float) - np.asarray(bias2)
    q1, q2 = np.ascontiguousarray(quat1, dtype=float), np.ascontiguousarray(quat2, dtype=float)
    n = q1.shape[0]
    U, gaps = np.empty(n), np.empty(max(n - 1, 0), dtype=np.bool_)
    _path(q1, np.ascontiguousarray(w1), q2, np.ascontiguousarray(w2), np.ascontiguousarray(t, dtype=float), U, gaps)
    return U, gaps


@numba.njit(cache=True)
def _path(q1, w1, q2, w2, t, U, gaps):  # pragma: no cover - compiled
    """``U``, ``gaps`` of :func:`odometry_path` in one pass: per interval ``u = increment_2 - increment_1``,
    0 and a gap where that is not finite, summed in order from ``U_0 = 0`` (as ``np.cumsum`` sums)."""
    acc = 0.0
    if U.shape[0]:
        U[0] = 0.0
    for k in range(q1.shape[0] - 1):
        dt = t[k + 1] - t[k]
        u = increment(q2[k], q2[k + 1], w2[k + 1], dt) - increment(q1[k], q1[k + 1], w1[k + 1], dt)
        gaps[k] = not math.isfinite(u)
        if not gaps[k]:
            acc += u
        U[k + 1] = acc


def odometry_offset(quat1: ArrayLike, gyr1: ArrayLike, quat2: ArrayLike, gyr2: ArrayLike, t: ArrayLike,
                    bias1: ArrayLike | None = None, bias2: ArrayLike | None = None) -> Array:
    """The path ``U`` (N,) rad of :func:`odometry_path` alone."""
    return odometry_path(quat1, gyr1, quat2, gyr2, t, bias1, bias2)[0]


@numba.njit(cache=True)
def tilt_factor(j1z, j2z, ratio):  # pragma: no cover - compiled
    """``sigma / sigma_k = 1 / sqrt(1 + ratio^2 (j1z^2 + j2z^2))`` of one sample, ``ratio = tilt_sigma / sigma``."""
    return 1.0 / math.sqrt(1.0 + ratio * ratio * (j1z * j1z + j2z * j2z))


@numba.njit(cache=True)
def _tilt_factors(a, b, ratio, out):  # pragma: no cover - compiled
    for i in range(a.shape[0]):
        out[i] = tilt_factor(a[i], b[i], ratio)


def tilt_scale(j1z: ArrayLike, j2z: ArrayLike, sigma: float, tilt_sigma: float) -> Array:
    """Per-sample factor ``sigma / sigma_k`` (N,) for the hinge projections (module docstring; :func:`tilt_factor`).

    ``j1z``, ``j2z`` (N,): vertical components of the joint axis in E1, E2.
    """
    a, b = np.asarray(j1z, dtype=float), np.asarray(j2z, dtype=float)
    shape = np.broadcast_shapes(a.shape, b.shape)
    out = np.empty(int(np.prod(shape)))
    _tilt_factors(np.ascontiguousarray(np.broadcast_to(a, shape).reshape(-1)),
                  np.ascontiguousarray(np.broadcast_to(b, shape).reshape(-1)), float(tilt_sigma) / float(sigma), out)
    return out.reshape(shape)
