"""Rotation-group helpers for the raw-IMU factors, compiled with numba (one 3x3 matrix at a time).

Convention: a rotation matrix ``R`` maps sensor coordinates to earth coordinates; a
perturbation is on the right, ``R Exp(d)`` with ``d`` (3,) rad in the sensor frame (as gtsam's
``Rot3.retract``). ``Jr`` is the right Jacobian of ``Exp``: ``Exp(p + d) ~ Exp(p) Exp(Jr(p) d)``,
and ``Jr_inv`` that of ``Log``: ``Log(Exp(p) Exp(d)) ~ p + Jr_inv(p) d``.

References
----------
C. Forster, L. Carlone, F. Dellaert, D. Scaramuzza, "On-Manifold Preintegration for Real-Time
Visual-Inertial Odometry", IEEE T-RO 33(1), 2017, doi:10.1109/TRO.2016.2597321 (eqs. 1-9).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["skew", "exp", "exp_to", "log", "log_to", "jr", "jr_inv", "jr_inv_to", "exp_jr", "exp_rows", "mm", "mm_to",
           "mtm", "mtm_to", "mmt"]

Array = NDArray[np.float64]


@numba.njit(cache=True, inline="always")
def mm_to(A, B, C):  # pragma: no cover - compiled
    """``C = A @ B`` of 3x3 matrices, written into ``C`` (no allocation; ``C`` must not alias ``A`` or ``B``)."""
    for i in range(3):
        for j in range(3):
            C[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@numba.njit(cache=True, inline="always")
def mm(A, B):  # pragma: no cover - compiled
    """``A @ B`` of 3x3 matrices as explicit loops (numba's ``@`` calls BLAS, slow at this size)."""
    C = np.empty((3, 3))
    mm_to(A, B, C)
    return C


@numba.njit(cache=True, inline="always")
def mtm_to(A, B, C):  # pragma: no cover - compiled
    """``C = A^T @ B`` of 3x3 matrices, written into ``C`` (no allocation; ``C`` must not alias ``A`` or ``B``)."""
    for i in range(3):
        for j in range(3):
            C[i, j] = A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]


@numba.njit(cache=True, inline="always")
def mtm(A, B):  # pragma: no cover - compiled
    """``A^T @ B`` of 3x3 matrices."""
    C = np.empty((3, 3))
    mtm_to(A, B, C)
    return C


@numba.njit(cache=True, inline="always")
def mmt(A, B):  # pragma: no cover - compiled
    """``A @ B^T`` of 3x3 matrices."""
    C = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            C[i, j] = A[i, 0] * B[j, 0] + A[i, 1] * B[j, 1] + A[i, 2] * B[j, 2]
    return C


@numba.njit(cache=True)
def skew(v):  # pragma: no cover - compiled
    """``[v]x`` (3, 3) with ``[v]x u = v x u``."""
    s = np.zeros((3, 3))
    s[0, 1], s[0, 2] = -v[2], v[1]
    s[1, 0], s[1, 2] = v[2], -v[0]
    s[2, 0], s[2, 1] = -v[1], v[0]
    return s


@numba.njit(cache=True, inline="always")
def exp_to(p, out):  # pragma: no cover - compiled
    """Rotation matrix of the rotation vector ``p`` (3,) rad written into ``out`` (3, 3), no allocation:
    ``I + a K + b K^2`` with ``K = [p]x``, ``K^2 = p p^T - th^2 I`` (Rodrigues, series below 1e-8)."""
    p0, p1, p2 = p[0], p[1], p[2]
    th2 = p0 * p0 + p1 * p1 + p2 * p2
    th = math.sqrt(th2)
    if th < 1e-8:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    c = 1.0 - b * th2
    out[0, 0], out[1, 1], out[2, 2] = c + b * p0 * p0, c + b * p1 * p1, c + b * p2 * p2
    out[0, 1], out[1, 0] = b * p0 * p1 - a * p2, b * p0 * p1 + a * p2
    out[0, 2], out[2, 0] = b * p0 * p2 + a * p1, b * p0 * p2 - a * p1
    out[1, 2], out[2, 1] = b * p1 * p2 - a * p0, b * p1 * p2 + a * p0


@numba.njit(cache=True)
def exp(p):  # pragma: no cover - compiled
    """Rotation matrix (3, 3) of the rotation vector ``p`` (3,) rad (:func:`exp_to`)."""
    out = np.empty((3, 3))
    exp_to(p, out)
    return out


@numba.njit(cache=True)
def log_to(R, out):  # pragma: no cover - compiled
    """Rotation vector of the rotation matrix ``R`` (angle in [0, pi]), written into ``out`` (3,)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    c = min(1.0, max(-1.0, 0.5 * (tr - 1.0)))
    v0, v1, v2 = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    s = 0.5 * math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    th = math.atan2(s, c)
    if th < math.pi - 1e-4:
        f = 0.5 * (1.0 + th * th / 6.0) if th < 1e-6 else 0.5 * th / s
        out[0], out[1], out[2] = f * v0, f * v1, f * v2
        return
    # near pi: the axis from the symmetric part, signed by the antisymmetric part
    B = 0.5 * (R + R.T) - c * np.eye(3)
    i = 0
    for j in range(1, 3):
        if B[j, j] > B[i, i]:
            i = j
    ax = B[:, i] / math.sqrt(max(B[i, i], 1e-300))
    if ax[0] * v0 + ax[1] * v1 + ax[2] * v2 < 0.0:
        ax = -ax
    nrm = math.sqrt(ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2])
    for j in range(3):
        out[j] = th * ax[j] / nrm


@numba.njit(cache=True)
def log(R):  # pragma: no cover - compiled
    """Rotation vector (3,) rad of the rotation matrix ``R`` (angle in [0, pi])."""
    out = np.empty(3)
    log_to(R, out)
    return out


@numba.njit(cache=True)
def exp_jr(p):  # pragma: no cover - compiled
    """``Exp(p)`` and ``Jr(p)`` (3, 3) each, sharing the work (the preintegration's inner loop)."""
    th2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
    th = math.sqrt(th2)
    if th < 1e-6:
        a, b, c = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0
    else:
        a, b, c = math.sin(th) / th, (1.0 - math.cos(th)) / th2, (th - math.sin(th)) / (th2 * th)
    K = skew(p)
    K2 = mm(K, K)
    E = np.empty((3, 3))
    J = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            d = 1.0 if i == j else 0.0
            E[i, j] = d + a * K[i, j] + b * K2[i, j]
            J[i, j] = d - b * K[i, j] + c * K2[i, j]
    return E, J


@numba.njit(cache=True)
def jr(p):  # pragma: no cover - compiled
    """Right Jacobian (3, 3) of ``Exp`` at ``p`` (3,)."""
    th2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
    th = math.sqrt(th2)
    K = skew(p)
    if th < 1e-6:
        return np.eye(3) - 0.5 * K + mm(K, K) / 6.0
    return np.eye(3) - ((1.0 - math.cos(th)) / th2) * K + ((th - math.sin(th)) / (th2 * th)) * mm(K, K)


@numba.njit(cache=True)
def jr_inv_to(p, out):  # pragma: no cover - compiled
    """Inverse right Jacobian of ``Exp`` at ``p`` (3,) (the right Jacobian of ``Log``), written into ``out`` (3, 3):
    ``I + K / 2 + (1 / th^2 - (1 + cos th) / (2 th sin th)) K^2`` with ``K = [p]x``, ``K^2 = p p^T - th^2 I``
    (series ``1 / 12`` below 1e-6)."""
    th2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
    th = math.sqrt(th2)
    f = 1.0 / 12.0 if th < 1e-6 else 1.0 / th2 - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
    p0, p1, p2 = 0.5 * p[0], 0.5 * p[1], 0.5 * p[2]
    for a in range(3):
        for c in range(3):
            out[a, c] = f * (p[a] * p[c] - (th2 if a == c else 0.0)) + (1.0 if a == c else 0.0)
    out[0, 1] -= p2
    out[0, 2] += p1
    out[1, 0] += p2
    out[1, 2] -= p0
    out[2, 0] -= p1
    out[2, 1] += p0


@numba.njit(cache=True)
def jr_inv(p):  # pragma: no cover - compiled
    """Inverse right Jacobian (3, 3) of ``Exp`` at ``p`` (3,) (the right Jacobian of ``Log``)."""
    out = np.empty((3, 3))
    jr_inv_to(p, out)
    return out


@numba.njit(cache=True)
def exp_rows(P):  # pragma: no cover - compiled
    """``Exp`` of every row of ``P`` (n, 3): (n, 3, 3)."""
    out = np.empty((P.shape[0], 3, 3))
    for i in range(P.shape[0]):
        out[i] = exp(P[i])
    return out

