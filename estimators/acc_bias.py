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

import numpy as np
from numpy.typing import ArrayLike, NDArray

from factors.robust import robust_weight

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
    e = np.einsum("nij,nj->ni", R1, u1) - np.einsum("nij,nj->ni", R2, u2)
    A = np.concatenate([s1 * R1, -s2 * R2], axis=2)  # (n, 3, 6): e ~ A x
    w0 = np.asarray(inv_sigma, dtype=float)
    b0 = np.zeros(6) if current is None else np.asarray(current, dtype=float).reshape(6)
    P = np.eye(6)  # the parametrisation x = P y: the complement of the unobservable combination
    if axes is not None:
        j = np.asarray(axes, dtype=float).reshape(2, 3)
        nvec = np.r_[j[0] / s1, j[1] / s2]
        nvec /= np.linalg.norm(nvec)
        P = np.linalg.svd(np.eye(6) - np.outer(nvec, nvec))[0][:, :5]
    ok = (w0 > 0) & np.isfinite(e).all(axis=1) & np.isfinite(A).all(axis=(1, 2))
    e, w0 = e[ok], w0[ok]
    Ak = (A[ok] @ P).reshape(-1, P.shape[1])  # (3 n, 5 or 6): the rows of every sample
    b0 = P.T @ b0
    x = np.zeros(P.shape[1])
    for _ in range(max(1, rounds)):
        r = e - (Ak @ x).reshape(-1, 3)
        w = np.repeat(w0**2 * robust_weight(w0 * np.linalg.norm(r, axis=1), robust, k), 3)
        Aw = Ak * w[:, None]
        H = Aw.T @ Ak + np.eye(P.shape[1]) / prior_std**2
        x = np.linalg.solve(H, Aw.T @ e.reshape(-1) - b0 / prior_std**2)
    x = P @ x
    return x[:3], x[3:], P @ np.linalg.inv(H) @ P.T
