"""Hinge heading factor: the hinge constraint as a residual on the heading offset ``delta``.

For a hinge joint, the joint axis expressed in E1 (``jE1 = q1 * j1 * q1^-1``) and the
joint axis expressed in E2 (``jE2 = q2 * j2 * q2^-1``) are the same physical vector,
seen from two earth frames that differ by a rotation ``delta`` about the vertical.
Rotating ``jE2`` by ``-delta`` about the vertical expresses it in E1, where it must
coincide with ``jE1``. Vertical components are unaffected by ``delta``, so only the
horizontal parts ``h1 = jE1[:2]``, ``h2 = jE2[:2]`` carry information:

    r(delta) = Rz(-delta) h2 - h1                         (2-vector, unitless)
    dr/ddelta = -Rz(-delta) [[0, -1], [1, 0]] h2          (|dr/ddelta| = |h2|)

The Jacobian scales with ``|h2|``: the information ``|h2|^2 / sigma^2`` vanishes by
itself as the joint axis becomes vertical, without a hand-made trust weight. The
squared residual is exactly

    |r|^2 = (|h1| - |h2|)^2 + 4 |h1| |h2| sin^2((delta - delta_raw) / 2),

with ``delta_raw`` the per-sample offset of eq. (8) of the paper. Up to a constant,
this is a heading measurement ``delta_raw`` with standard deviation
``sigma / sqrt(|h1| |h2|)`` (chord instead of arc): the information about ``delta``
is ``|h1| |h2| / sigma^2``, proportional to the square of the paper's rating
``min(|h1|, |h2|)`` for a true hinge (``|h1| = |h2|``). The chord form is bounded
(at most ``4 |h1| |h2| / sigma^2`` for an error of pi), so a wrong branch cannot
dominate the cost.

The variable is a scalar ``delta`` (rad, ``gtsam`` Vector of dimension 1, or the first
component of a ``[delta, rate]`` Vector2). The residual is 2 pi periodic, so the
scalar may be unwrapped; the drift factors (:mod:`factors.drift`) are then linear,
which keeps the whole problem a banded least-squares problem.

Implementations of the same residual:

- :func:`hinge_custom_factor`: ``gtsam.CustomFactor`` with the analytic Jacobian (the
  reference; a Python callback per evaluation).
- :func:`hinge_jacobian_factor`: its linearisation as a built-in ``gtsam.JacobianFactor``
  (whitened and robust-reweighted like ``NoiseModelFactor::linearize``), for a
  Gauss-Newton loop driven from Python with gtsam's sparse elimination.
- :func:`hinge_prior_rot2`: the built-in ``gtsam.PriorFactorRot2`` with
  ``delta_raw`` and ``sigma / sqrt(|h1| |h2|)``: the arc form, equal to the chord form
  to second order around ``delta_raw`` (not used by the estimators).
- :func:`linearize_hinge`: vectorised numpy linearisation of all samples at once
  (Hessian, gradient and cost of each sample), used by the banded solver.

References
----------
D. Laidig, P. Schauer, T. Seel, "Exploiting Kinematic Constraints to Compensate
Magnetic Disturbances when Calculating Joint Angles of Approximate Hinge Joints
from Orientation Estimates of Inertial Sensors", IEEE ICORR 2017, 971-976,
doi:10.1109/ICORR.2017.8009375 (eqs. 6-8 and 14).

F. Dellaert and GTSAM contributors, "borglab/gtsam", Georgia Tech,
https://github.com/borglab/gtsam (CustomFactor, JacobianFactor, noiseModel.Robust).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from imujoint import quat as Q

__all__ = [
    "ROBUST_LOSSES",
    "horizontal_projections",
    "hinge_residual",
    "hinge_noise_model",
    "robust_weight",
    "robust_loss",
    "hinge_error",
    "hinge_custom_factor",
    "hinge_jacobian_factor",
    "hinge_prior_rot2",
    "linearize_hinge",
]

Array = NDArray[np.float64]

#: Robust losses of the hinge factor: name -> default threshold ``k`` (whitened units).
ROBUST_LOSSES: dict[str, float] = {"none": math.inf, "huber": 1.345, "cauchy": 2.3849}


def horizontal_projections(quat1: ArrayLike, quat2: ArrayLike, axis1: ArrayLike,
                           axis2: ArrayLike) -> tuple[Array, Array]:
    """Horizontal parts ``h1``, ``h2`` (N, 2) of the joint axis in E1 and E2 (eqs. 6-7).

    Parameters
    ----------
    quat1, quat2 : (N, 4)
        Orientations (w, x, y, z), sensor -> own earth frame. NaN rows (dropouts)
        give NaN rows.
    axis1, axis2 : (3,)
        Joint axis in sensor coordinates (unit).

    Returns
    -------
    h1, h2 : (N, 2)
        ``(jE[0], jE[1])`` of each sensor; unitless, norm in [0, 1].
    """
    j1 = Q.rotate(quat1, axis1)
    j2 = Q.rotate(quat2, axis2)
    return np.ascontiguousarray(j1[..., :2]), np.ascontiguousarray(j2[..., :2])


def hinge_residual(delta: ArrayLike, h1: ArrayLike, h2: ArrayLike) -> tuple[Array, Array]:
    """Hinge residual ``r = Rz(-delta) h2 - h1`` and its derivative ``dr/ddelta``.

    Parameters
    ----------
    delta : (...,) rad
        Heading offset of E2 relative to E1.
    h1, h2 : (..., 2)
        Horizontal projections of the joint axis in E1 and E2.

    Returns
    -------
    r, J : (..., 2)
        Residual (unitless) and its derivative with respect to ``delta`` (1/rad).
    """
    d = np.asarray(delta, dtype=float)
    a, b = np.asarray(h1, dtype=float), np.asarray(h2, dtype=float)
    c, s = np.cos(d), np.sin(d)
    x, y = b[..., 0], b[..., 1]
    r = np.stack([c * x + s * y - a[..., 0], -s * x + c * y - a[..., 1]], axis=-1)
    jac = np.stack([-s * x + c * y, -c * x - s * y], axis=-1)
    return r, jac


def hinge_noise_model(sigma: float, robust: str = "none", k: float | None = None) -> Any:
    """Noise model of the 2-D hinge residual: isotropic ``sigma``, optionally robust.

    Parameters
    ----------
    sigma : float, unitless
        Standard deviation of each residual component (about the angle, rad, by which
        the joint axis may deviate from the measured one: sensor-to-segment error,
        joint play, inclination error).
    robust : {"none", "huber", "cauchy"}
        M-estimator wrapped around the Gaussian (``gtsam.noiseModel.Robust``).
    k : float, optional
        Threshold of the M-estimator in whitened units (default: the 95 %-efficiency
        values of :data:`ROBUST_LOSSES`).
    """
    base = gtsam.noiseModel.Isotropic.Sigma(2, float(sigma))
    if robust not in ROBUST_LOSSES:
        raise ValueError(f'invalid robust "{robust}" (valid: {", ".join(ROBUST_LOSSES)})')
    if robust == "none":
        return base
    kk = ROBUST_LOSSES[robust] if k is None else float(k)
    est = gtsam.noiseModel.mEstimator.Huber.Create(kk) if robust == "huber" else \
        gtsam.noiseModel.mEstimator.Cauchy.Create(kk)
    return gtsam.noiseModel.Robust.Create(est, base)


def robust_weight(e: ArrayLike, robust: str, k: float) -> Array:
    """IRLS weight ``w(|e|)`` of the M-estimator for whitened residual norms ``e`` (as gtsam)."""
    a = np.abs(np.asarray(e, dtype=float))
    if robust == "none":
        return np.ones_like(a)
    if robust == "huber":
        return np.where(a <= k, 1.0, k / np.maximum(a, 1e-300))
    if robust == "cauchy":
        return 1.0 / (1.0 + (a / k) ** 2)
    raise ValueError(f'invalid robust "{robust}" (valid: {", ".join(ROBUST_LOSSES)})')


def robust_loss(e: ArrayLike, robust: str, k: float) -> Array:
    """Loss ``rho(|e|)`` of whitened residual norms ``e``; ``e^2 / 2`` without M-estimator (as gtsam)."""
    a = np.abs(np.asarray(e, dtype=float))
    if robust == "none":
        return 0.5 * a * a
    if robust == "huber":
        return np.where(a <= k, 0.5 * a * a, k * a - 0.5 * k * k)
    if robust == "cauchy":
        return 0.5 * k * k * np.log1p((a / k) ** 2)
    raise ValueError(f'invalid robust "{robust}" (valid: {", ".join(ROBUST_LOSSES)})')


def hinge_error(h1: Array, h2: Array, dim: int, this: Any, values: Any, jacobians: list | None) -> Array:
    """Error function of :func:`hinge_custom_factor` (bind ``h1``, ``h2``, ``dim`` with ``functools.partial``).

    The variable is a Vector of dimension ``dim`` (1: ``[delta]``, 2: ``[delta, rate]``).
    """
    x = values.atVector(this.keys()[0])
    r, jac = hinge_residual(x[0], h1, h2)
    if jacobians is not None:
        H = np.zeros((2, dim))
        H[:, 0] = jac
        jacobians[0] = H
    return r


def hinge_custom_factor(key: int, h1: ArrayLike, h2: ArrayLike, noise: Any, dim: int = 1) -> Any:
    """The hinge factor as a ``gtsam.CustomFactor`` with the analytic Jacobian (reference).

    Parameters
    ----------
    key : int
        Key of the Vector variable ``[delta]`` (``dim=1``) or ``[delta, rate]`` (``dim=2``).
    h1, h2 : (2,)
        Horizontal projections of the joint axis in E1, E2 at this sample.
    noise : gtsam noise model of dimension 2, e.g. :func:`hinge_noise_model`.
    """
    a = np.array(h1, dtype=float).reshape(2)
    b = np.array(h2, dtype=float).reshape(2)
    return gtsam.CustomFactor(noise, [int(key)], functools.partial(hinge_error, a, b, int(dim)))


def hinge_jacobian_factor(key: int, delta0: float, h1: ArrayLike, h2: ArrayLike, sigma: float,
                          robust: str = "none", k: float | None = None, dim: int = 1) -> Any:
    """Linearisation of the hinge factor at ``delta0`` as a built-in ``gtsam.JacobianFactor``.

    The same system ``NoiseModelFactor::linearize`` produces: ``A dx = b`` with
    ``A = dr/ddelta / sigma``, ``b = -r / sigma``, both scaled by ``sqrt(w)`` for an
    M-estimator (``w`` from the whitened residual norm), unit noise.
    """
    kk = ROBUST_LOSSES[robust] if k is None else float(k)
    r, jac = hinge_residual(float(delta0), np.asarray(h1, float).reshape(2), np.asarray(h2, float).reshape(2))
    e = float(np.linalg.norm(r)) / sigma
    sw = math.sqrt(float(robust_weight(e, robust, kk)))
    A = np.zeros((2, dim))
    A[:, 0] = jac * (sw / sigma)
    return gtsam.JacobianFactor(int(key), A, -r * (sw / sigma), gtsam.noiseModel.Unit.Create(2))


def hinge_prior_rot2(key: int, h1: ArrayLike, h2: ArrayLike, sigma: float) -> Any:
    """Arc form of the hinge factor on a ``gtsam.Rot2``: ``PriorFactorRot2(delta_raw, sigma / sqrt(|h1||h2|))``.

    Equal to the chord form of :func:`hinge_custom_factor` to second order around
    ``delta_raw`` (same information ``|h1||h2| / sigma^2``) and up to the constant
    ``(|h1| - |h2|)^2 / (2 sigma^2)``. Needs ``|h1||h2| > 0``.
    """
    a = np.asarray(h1, float).reshape(2)
    b = np.asarray(h2, float).reshape(2)
    g = math.sqrt(float(np.hypot(*a) * np.hypot(*b)))
    if not g > 0.0:
        raise ValueError("hinge_prior_rot2: the joint axis is vertical (|h1| |h2| = 0); no heading information")
    raw = math.atan2(b[1], b[0]) - math.atan2(a[1], a[0])
    return gtsam.PriorFactorRot2(int(key), gtsam.Rot2(raw), gtsam.noiseModel.Isotropic.Sigma(1, sigma / g))


def linearize_hinge(delta: ArrayLike, h1: ArrayLike, h2: ArrayLike, sigma: float, robust: str = "none",
                    k: float | None = None) -> tuple[Array, Array, Array]:
    """Vectorised Gauss-Newton linearisation of the hinge factors of all samples.

    Parameters
    ----------
    delta : (N,) rad
        Linearisation point.
    h1, h2 : (N, 2)
        Horizontal projections; NaN rows (dropouts) contribute nothing.
    sigma : float
        Residual standard deviation (unitless).
    robust, k
        M-estimator and threshold as in :func:`hinge_noise_model`.

    Returns
    -------
    hess : (N,) 1/rad^2
        ``w |J|^2 / sigma^2``, the Gauss-Newton information about ``delta``.
    grad : (N,) 1/rad
        ``w J.r / sigma^2``, the gradient of the cost.
    cost : (N,)
        ``rho(|r| / sigma)``, the factor's error as ``gtsam`` reports it.
    """
    kk = ROBUST_LOSSES[robust] if k is None else float(k)
    r, jac = hinge_residual(delta, h1, h2)
    ok = np.isfinite(r).all(axis=-1)
    r = np.where(ok[..., None], r, 0.0)
    jac = np.where(ok[..., None], jac, 0.0)
    e = np.linalg.norm(r, axis=-1) / sigma
    w = robust_weight(e, robust, kk)
    hess = w * np.sum(jac * jac, axis=-1) / sigma**2
    grad = w * np.sum(jac * r, axis=-1) / sigma**2
    cost = np.where(ok, robust_loss(e, robust, kk), 0.0)
    return hess, grad, cost
