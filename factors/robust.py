"""Robust losses (M-estimators) of whitened residuals: one definition for the compiled and the gtsam paths.

For a whitened residual norm ``e`` (unitless) the loss ``rho(e)`` and the IRLS weight
``w(e) = rho'(e) / e`` are those of ``gtsam.noiseModel.mEstimator`` (``Null``,
``Huber``, ``Cauchy``): a factor's error is ``rho(|r|)``, its Gauss-Newton system is
reweighted by ``w``. :func:`loss_weight` is the scalar kernel (callable from compiled
code); :func:`robust_loss` and :func:`robust_weight` apply it to arrays;
:func:`noise_model` builds the matching gtsam noise model.

References
----------
P. J. Huber, "Robust Statistics", Wiley 1981; F. Dellaert and GTSAM contributors,
https://github.com/borglab/gtsam (``gtsam/linear/LossFunctions.h``).
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from imujoint.checks import check_choice

__all__ = ["ROBUST_LOSSES", "ROBUST_CODES", "robust_code", "loss_weight", "robust_loss", "robust_weight",
           "noise_model"]

Array = NDArray[np.float64]

#: Robust losses: name -> default threshold ``k`` (whitened units, the 95 %-efficiency values).
ROBUST_LOSSES: dict[str, float] = {"none": math.inf, "huber": 1.345, "cauchy": 2.3849}
#: The integer code of each loss in the compiled kernels.
ROBUST_CODES: dict[str, int] = {"none": 0, "huber": 1, "cauchy": 2}


def robust_code(robust: str) -> int:
    """The kernels' code of a loss name; ``ValueError`` naming the valid ones otherwise."""
    check_choice("robust", robust, ROBUST_LOSSES)
    return ROBUST_CODES[robust]


@numba.njit(cache=True)
def loss_weight(e, code, k):  # pragma: no cover - compiled
    """``(rho(e), w(e))`` of a whitened residual norm ``e >= 0`` for loss ``code`` with threshold ``k``."""
    if code == 0:
        return 0.5 * e * e, 1.0
    if code == 1:
        if e <= k:
            return 0.5 * e * e, 1.0
        return k * e - 0.5 * k * k, k / e
    u = e / k
    return 0.5 * k * k * math.log1p(u * u), 1.0 / (1.0 + u * u)


@numba.njit(cache=True)
def _apply(e, code, k, rho, w):  # pragma: no cover - compiled
    for i in range(e.size):
        rho[i], w[i] = loss_weight(abs(e[i]), code, k)


def _loss_and_weight(e: ArrayLike, robust: str, k: float) -> tuple[Array, Array]:
    a = np.asarray(e, dtype=float)
    flat = np.ascontiguousarray(a.reshape(-1))
    rho, w = np.empty_like(flat), np.empty_like(flat)
    _apply(flat, robust_code(robust), float(k), rho, w)
    return rho.reshape(a.shape), w.reshape(a.shape)


def robust_loss(e: ArrayLike, robust: str, k: float) -> Array:
    """Loss ``rho(|e|)`` of whitened residual norms ``e`` (any shape); ``e^2 / 2`` without M-estimator (as gtsam)."""
    return _loss_and_weight(e, robust, k)[0]


def robust_weight(e: ArrayLike, robust: str, k: float) -> Array:
    """IRLS weight ``w(|e|)`` of the M-estimator for whitened residual norms ``e`` (any shape), as gtsam."""
    return _loss_and_weight(e, robust, k)[1]


def noise_model(sigma: float, dim: int, robust: str = "none", k: float | None = None) -> Any:
    """Isotropic gtsam noise model of ``dim`` residuals with std ``sigma``, wrapped in the M-estimator ``robust``.

    ``k``: the threshold in whitened units (default: :data:`ROBUST_LOSSES`).
    """
    import gtsam

    robust_code(robust)
    base = gtsam.noiseModel.Isotropic.Sigma(int(dim), float(sigma))
    if robust == "none":
        return base
    kk = ROBUST_LOSSES[robust] if k is None else float(k)
    est = gtsam.noiseModel.mEstimator.Huber.Create(kk) if robust == "huber" else \
        gtsam.noiseModel.mEstimator.Cauchy.Create(kk)
    return gtsam.noiseModel.Robust.Create(est, base)
