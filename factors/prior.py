"""Gaussian priors on Rot3 and vector variables, given as a mean and a square-root information matrix.

Rotation prior (right perturbations, as gtsam's ``PriorFactorRot3``): ``r = L^T Log(Rp^T R)`` with
``dr/dR = L^T Jr_inv(Log(Rp^T R))``; ``L L^T`` is the information matrix (the inverse of the
marginal covariance that the prior carries over, e.g. from a marginalised fixed-lag window).
"""

from __future__ import annotations

import numba
import numpy as np

from . import so3

__all__ = ["rotation_prior_rows"]


@numba.njit(cache=True)
def rotation_prior_rows(R, Rp, Lt):  # pragma: no cover - compiled
    """Whitened priors on ``m`` rotations jointly: ``r = Lt @ [Log(Rp_j^T R_j)]_j`` (3m,) and ``dr/dR`` (3m, 3m).

    ``R``, ``Rp`` (m, 3, 3) current and prior rotations, ``Lt`` (3m, 3m) the transposed Cholesky factor
    of the information matrix.
    """
    m = R.shape[0]
    e = np.empty(3 * m)
    Jl = np.zeros((3 * m, 3 * m))
    for j in range(m):
        ej = so3.log(so3.mtm(Rp[j], R[j]))
        e[3 * j:3 * j + 3] = ej
        Jl[3 * j:3 * j + 3, 3 * j:3 * j + 3] = so3.jr_inv(ej)
    return Lt @ e, Lt @ Jl
