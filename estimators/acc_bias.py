"""Constant accelerometer biases of both sensors from the joint-centre residual.

Both sensors' specific forces, transported to the joint centre, agree (Weygers & Kok 2020):
``R1_i u1_i = R2_i u2_i`` with ``u = f + w x (w x r) + dw x r``. A constant accelerometer bias
``b`` (sensor frame) enters ``u`` additively, so at given orientations the residual
``e_i = R1_i u1_i - R2_i u2_i`` is linear in the biases:

    e_i(b1, b2) = e_i - s1 R1_i b1 + s2 R2_i b2,

with ``s`` the scale applied to each sensor's specific force (both sensors' gravity magnitudes made
equal). :func:`fit_acc_bias` minimises the weighted (robust, IRLS) sum of the squared residuals plus a
zero-mean prior on each component, in closed form (a 6 x 6 system).

Observability: as the orientations vary, every component is seen except the sum of the two biases'
components along the joint axis (``j1^T b1 + j2^T b2`` changes no residual of a hinge, whose
``R1 j1 = R2 j2``); the prior holds that combination at zero. Consumer MEMS accelerometers have zero-g
offsets of 20-60 mg (0.2-0.6 m/s^2) before calibration, 0.05-0.2 m/s^2 after; a bias of 0.1 m/s^2
tilts a gravity direction by 0.6 deg and shifts the joint-centre residual by as much as the motion's
rotational terms at 1 rad/s and 10 cm.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from factors.robust import loss_weight, robust_code

__all__ = ["ACC_BIAS_PRIOR_STD", "fit_acc_bias"]

Array = NDArray[np.float64]

#: Std of the zero-mean prior on each accelerometer bias component, m/s^2: the zero-g offset of an
#: uncalibrated consumer MEMS accelerometer (up to 60 mg); weak against the data wherever a
#: component is observable, it fixes the unobservable one.
ACC_BIAS_PRIOR_STD = 0.5


def fit_acc_bias(R1: ArrayLike, u1: ArrayLike, R2: ArrayLike, u2: ArrayLike, inv_sigma: ArrayLike,
                 scale: ArrayLike = (1.0, 1.0), *, axes: ArrayLike | None = None, current: ArrayLike | None = None,
                 prior_std: float = ACC_BIAS_PRIOR_STD, robust: str = "huber", k: float = 1.345,
                 rounds: int = 3) -> tuple[Array, Array, Array]:
    """The bias increments ``(db1, db2)`` that best explain the joint-centre residual at given orientations.

    Parameters
    ----------
    R1, R2 : (N, 3, 3)
        Per-sample orientations (sensor -> common frame).
    u1, u2 : (N, 3) m/s^2
        Joint-centre specific forces of each sensor (already corrected by any earlier bias estimate).
    inv_sigma : (N,) 1/(m/s^2)
        Inverse std of each sample's residual (0: no factor).
    scale : (2,)
        Factor each sensor's specific force was multiplied by before the transport.
    axes : (2, 3), optional
        Hinge axes ``j1``, ``j2`` (sensor frames). Given, the combination no hinge residual sees (equal
        biases along both axes, ``s1 j1^T b1 = s2 j2^T b2`` with both equal) is held at zero exactly
        rather than by the prior: an approximate hinge makes it weakly visible, and thousands of samples
        would then outweigh the prior with what is joint play, not bias.
    current : (6,) m/s^2, optional
        The biases already removed from ``u1``, ``u2`` (``[b1, b2]``; default zero): the prior is on
        ``current + [db1, db2]``.
    prior_std : float, m/s^2
        Std of the zero-mean prior on each component of the total biases (see the module).
    robust, k
        M-estimator of the residual norms (whitened), :mod:`factors.robust`; ``rounds`` IRLS rounds.

    Returns
    -------
    db1, db2 : (3,) m/s^2
        Subtract from each sensor's specific force.
    cov : (6, 6) (m/s^2)^2
        Covariance of ``[db1, db2]`` (the inverse of the normal matrix).
    """
    R1, R2 = np.asarray(R1, dtype=float), np.asarray(R2, dtype=float)
    u1, u2 = np.asarray(u1, dtype=float), np.asarray(u2, dtype=float)
    s1, s2 = (float(v) for v in np.asarray(scale, dtype=float))
    if not (np.isfinite(prior_std) and prior_std > 0):
        raise ValueError(f"fit_acc_bias: expected a finite prior_std > 0 (m/s^2), got {prior_std!r}")
    w0 = np.ascontiguousarray(inv_sigma, dtype=float)
    n = R1.shape[0]
    if not (R2.shape == R1.shape == (n, 3, 3) and u1.shape == u2.shape == (n, 3) and w0.shape == (n,)):
        raise ValueError(f"fit_acc_bias: expected R1, R2 (N, 3, 3), u1, u2 (N, 3), inv_sigma (N,), got "
                         f"{R1.shape}, {R2.shape}, {u1.shape}, {u2.shape}, {w0.shape}")
    b0 = np.zeros(6) if current is None else np.asarray(current, dtype=float).reshape(6)
    P = np.eye(6)  # the parametrisation x = P y: the complement of the unobservable combination
    if axes is not None:
        j = np.asarray(axes, dtype=float).reshape(2, 3)
        nvec = np.r_[j[0] / s1, j[1] / s2]
        nvec /= np.linalg.norm(nvec)
        P = np.linalg.svd(np.eye(6) - np.outer(nvec, nvec))[0][:, :5]
    code = robust_code(robust)
    args = (np.ascontiguousarray(R1), np.ascontiguousarray(u1), np.ascontiguousarray(R2), np.ascontiguousarray(u2),
            w0, s1, s2)
    y = np.zeros(P.shape[1])
    prior = np.eye(P.shape[1]) / prior_std**2
    for _ in range(max(1, rounds)):
        H6, g6 = _normal_sums(*args, P @ y, code, float(k))
        H = P.T @ H6 @ P + prior
        y = np.linalg.solve(H, P.T @ (g6 - b0 / prior_std**2))
    x = P @ y
    return x[:3], x[3:], P @ np.linalg.inv(H) @ P.T


@numba.njit(cache=True)
def _normal_sums(R1, u1, R2, u2, w0, s1, s2, x, code, k):  # pragma: no cover - compiled
    """``(sum w A^T A, sum w A^T e)`` (6, 6), (6,) over the samples, ``A_i = [s1 R1_i, -s2 R2_i]``,
    ``e_i = R1_i u1_i - R2_i u2_i``, ``w_i = w0_i^2 w(w0_i |e_i - A_i x|)`` the robust (IRLS) weight at the
    increment ``x`` (6,); samples with ``w0 = 0`` or a non-finite value are left out."""
    H = np.zeros((6, 6))
    g = np.zeros(6)
    M = np.zeros((3, 3))  # sum w R1^T R2
    e = np.empty(3)
    r = np.empty(3)
    sw = 0.0
    for i in range(R1.shape[0]):
        if not w0[i] > 0.0:
            continue
        for a in range(3):
            e[a] = (R1[i, a, 0] * u1[i, 0] + R1[i, a, 1] * u1[i, 1] + R1[i, a, 2] * u1[i, 2]
                    - R2[i, a, 0] * u2[i, 0] - R2[i, a, 1] * u2[i, 1] - R2[i, a, 2] * u2[i, 2])
            r[a] = e[a] - s1 * (R1[i, a, 0] * x[0] + R1[i, a, 1] * x[1] + R1[i, a, 2] * x[2]) \
                + s2 * (R2[i, a, 0] * x[3] + R2[i, a, 1] * x[4] + R2[i, a, 2] * x[5])
        nr = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
        if not (math.isfinite(nr) and math.isfinite(e[0] + e[1] + e[2])):
            continue
        w = w0[i] * w0[i] * loss_weight(w0[i] * nr, code, k)[1]
        sw += w
        for a in range(3):
            ra = R1[i, 0, a] * e[0] + R1[i, 1, a] * e[1] + R1[i, 2, a] * e[2]  # (R1^T e)_a
            rb = R2[i, 0, a] * e[0] + R2[i, 1, a] * e[1] + R2[i, 2, a] * e[2]
            g[a] += w * s1 * ra
            g[3 + a] -= w * s2 * rb
            for b in range(3):
                M[a, b] += w * (R1[i, 0, a] * R2[i, 0, b] + R1[i, 1, a] * R2[i, 1, b] + R1[i, 2, a] * R2[i, 2, b])
    for a in range(3):  # A^T A = [[s1^2 I, -s1 s2 R1^T R2], [-s1 s2 R2^T R1, s2^2 I]] (rotations)
        H[a, a] = s1 * s1 * sw
        H[3 + a, 3 + a] = s2 * s2 * sw
        for b in range(3):
            H[a, 3 + b] = -s1 * s2 * M[a, b]
            H[3 + b, a] = -s1 * s2 * M[a, b]
    return H, g
