"""Relative-tilt hinge factor: the hinge constraint on the small relative rotation ``eps`` of the two sensors.

After the heading correction, the joint axis seen from sensor 1, ``jE1 = q1 j1``, and the
corrected axis of sensor 2, ``jE2 = Rz(-delta) q2 j2``, still differ by the relative rotation
error of the two orientation estimates. With ``eps`` (3,) its rotation vector in E1 (small,
about 1 deg) the constraint ``exp(eps) jE2 = jE1`` linearises to the residual

    r(eps) = jE2 + eps x jE2 - jE1               (3-vector, unitless, std sigma)
    dr/deps = -[jE2]x                            (the skew matrix of jE2)

(exact for the linearised rotation; the rotation about ``jE2`` itself is not observed by one
sample, the chain's random walk carries it). The process factor is a random walk of ``eps``
per component, ``eps_{k+1} - eps_k ~ N(0, diag(tilt_q, tilt_q, heading_q)^2 dt)``, and a
zero-mean prior ``N(0, prior_std^2)`` on ``eps_0`` keeps the problem well posed.

One definition: :func:`tilt_hinge_row` and :func:`tilt_walk_row` (compiled); :func:`tilt_rows`
applies them to a whole recording for the core (:mod:`estimators.graph.relative`). The gtsam
versions derive from them: :func:`tilt_hinge_custom_factor` (a ``CustomFactor`` calling
:func:`tilt_hinge_row`) and :func:`tilt_walk_factor`, the built-in ``BetweenFactorVector``
with the sigmas of :func:`tilt_walk_row` (the same residual ``eps_{k+1} - eps_k``, tested).

References
----------
F. Dellaert and GTSAM contributors, https://github.com/borglab/gtsam (``CustomFactor``,
``BetweenFactor``; ``RotateDirectionsFactor`` is the nonlinear form of the same constraint).
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import gtsam
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .registry import FactorSpec, register
from .rows import ChainRows, alloc_rows

__all__ = ["TiltParams", "tilt_hinge_row", "tilt_walk_row", "alloc_tilt_rows", "tilt_rows",
           "tilt_hinge_error", "tilt_hinge_custom_factor", "tilt_walk_factor", "tilt_prior_factor"]

Array = NDArray[np.float64]


class TiltParams(NamedTuple):
    """Parameters of the relative-tilt factors: hinge residual std ``sigma`` (unitless), random-walk densities
    ``tilt_q`` (x, y of ``eps``) and ``heading_q`` (z), rad/sqrt(s), prior std ``prior_std`` (rad) of ``eps_0``."""

    sigma: float
    tilt_q: float
    heading_q: float
    prior_std: float


@numba.njit(cache=True)
def tilt_hinge_row(eps, a, b, r, J):  # pragma: no cover - compiled
    """Residual ``r = b + eps x b - a`` (3,) and ``J = dr/deps = -[b]x`` (3, 3) of one sample, unwhitened.

    ``eps`` (3,) rad; ``a = jE1``, ``b = jE2`` (3,) the joint axis from sensor 1 and sensor 2, in E1.
    """
    r[0] = b[0] + eps[1] * b[2] - eps[2] * b[1] - a[0]
    r[1] = b[1] + eps[2] * b[0] - eps[0] * b[2] - a[1]
    r[2] = b[2] + eps[0] * b[1] - eps[1] * b[0] - a[2]
    J[0, 0], J[0, 1], J[0, 2] = 0.0, b[2], -b[1]
    J[1, 0], J[1, 1], J[1, 2] = -b[2], 0.0, b[0]
    J[2, 0], J[2, 1], J[2, 2] = b[1], -b[0], 0.0


@numba.njit(cache=True)
def tilt_walk_row(dt, p, s):  # pragma: no cover - compiled
    """Std ``s`` (3,) rad of ``eps_{k+1} - eps_k`` over ``dt`` s: ``(tilt_q, tilt_q, heading_q) sqrt(dt)``."""
    h = math.sqrt(dt)
    s[0] = p.tilt_q * h
    s[1] = p.tilt_q * h
    s[2] = p.heading_q * h


def alloc_tilt_rows(n: int) -> ChainRows:
    """A :class:`~factors.rows.ChainRows` workspace for ``n`` states of the tilt chain (d = 3, 3 hinge residuals)."""
    return alloc_rows(n, 3, 3)


@numba.njit(cache=True)
def tilt_rows(eps, t, jE1, jE2, p, rows):  # pragma: no cover - compiled
    """Fill ``rows`` (:class:`~factors.rows.ChainRows`) with every factor at ``eps`` (n, 3); returns the cost
    ``0.5 sum |whitened r|^2`` (gtsam's error).

    ``t`` (n,) s; ``jE1``, ``jE2`` (n, 3) (a non-finite row: no hinge factor); ``p``: :class:`TiltParams`.
    """
    n = eps.shape[0]
    cost = 0.0
    si = 1.0 / p.sigma
    r = np.zeros(3)
    J = np.zeros((3, 3))
    for k in range(n):
        ok = True
        for c in range(3):
            ok = ok and math.isfinite(jE1[k, c]) and math.isfinite(jE2[k, c])
        if ok:
            tilt_hinge_row(eps[k], jE1[k], jE2[k], r, J)
            rows.hw[k] = 1.0
            for a in range(3):
                rows.hr[k, a] = r[a] * si
                cost += 0.5 * rows.hr[k, a] ** 2
                for b in range(3):
                    rows.hJ[k, a, b] = J[a, b] * si
        else:
            rows.hw[k] = 0.0
            for a in range(3):
                rows.hr[k, a] = 0.0
                for b in range(3):
                    rows.hJ[k, a, b] = 0.0
    s = np.zeros(3)
    for k in range(n - 1):
        tilt_walk_row(t[k + 1] - t[k], p, s)
        for a in range(3):
            rows.dr[k, a] = (eps[k + 1, a] - eps[k, a]) / s[a]
            cost += 0.5 * rows.dr[k, a] ** 2
            for b in range(3):
                rows.dJ0[k, a, b] = -1.0 / s[a] if a == b else 0.0
                rows.dJ1[k, a, b] = 1.0 / s[a] if a == b else 0.0
    for a in range(3):
        rows.pr[0, a] = eps[0, a] / p.prior_std
        cost += 0.5 * rows.pr[0, a] ** 2
        for b in range(3):
            rows.pJ[0, a, b] = 1.0 / p.prior_std if a == b else 0.0
    return cost


def tilt_hinge_error(a: Array, b: Array, this: Any, values: Any, jacobians: list | None) -> Array:
    """Error function of :func:`tilt_hinge_custom_factor` (bind ``a = jE1``, ``b = jE2`` with ``functools.partial``)."""
    eps = np.ascontiguousarray(values.atVector(this.keys()[0]), dtype=float)
    r, J = np.zeros(3), np.zeros((3, 3))
    tilt_hinge_row(eps, a, b, r, J)
    if jacobians is not None:
        jacobians[0] = J
    return r


def tilt_hinge_custom_factor(key: int, jE1: ArrayLike, jE2: ArrayLike, sigma: float) -> Any:
    """The relative-tilt hinge factor on a Vector3 ``eps``: a ``gtsam.CustomFactor`` calling :func:`tilt_hinge_row`."""
    a = np.ascontiguousarray(jE1, dtype=float).reshape(3)
    b = np.ascontiguousarray(jE2, dtype=float).reshape(3)
    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, float(sigma)), [int(key)],
                              functools.partial(tilt_hinge_error, a, b))


def tilt_walk_factor(k0: int, k1: int, dt: float, p: TiltParams) -> Any:
    """The random walk of ``eps`` as the built-in ``BetweenFactorVector`` with the sigmas of :func:`tilt_walk_row`."""
    s = np.zeros(3)
    tilt_walk_row(float(dt), p, s)
    return gtsam.BetweenFactorVector(int(k0), int(k1), np.zeros(3), gtsam.noiseModel.Diagonal.Sigmas(s))


def tilt_prior_factor(key: int, p: TiltParams) -> Any:
    """The zero-mean prior on ``eps_0`` as a built-in ``PriorFactorVector`` (std ``p.prior_std``)."""
    return gtsam.PriorFactorVector(int(key), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, float(p.prior_std)))


# --- registration (tests/test_factor_registry.py checks it against gtsam) --------------------------------------
def _hinge_residual(data: tuple, eps: Array) -> tuple[Array, list[Array]]:
    a, b, sigma = data
    r, J = np.zeros(3), np.zeros((3, 3))
    tilt_hinge_row(np.ascontiguousarray(eps, dtype=float), a, b, r, J)
    return r / sigma, [J / sigma]


def _walk_residual(data: tuple, x0: Array, x1: Array) -> tuple[Array, list[Array]]:
    dt, p = data
    s = np.zeros(3)
    tilt_walk_row(dt, p, s)
    return (x1 - x0) / s, [-np.diag(1.0 / s), np.diag(1.0 / s)]


_P = TiltParams(sigma=0.1, tilt_q=0.01, heading_q=0.0003, prior_std=0.1)
register(FactorSpec(
    name="tilt_hinge", dims=(3,), residual=_hinge_residual,
    gtsam_factor=lambda data, keys: tilt_hinge_custom_factor(keys[0], data[0], data[1], data[2]),
    example=lambda rng: ((rng.normal(size=3), rng.normal(size=3), 0.1), [0.02 * rng.normal(size=3)])))
register(FactorSpec(
    name="tilt_walk", dims=(3, 3), residual=_walk_residual,
    gtsam_factor=lambda data, keys: tilt_walk_factor(keys[0], keys[1], data[0], data[1]),
    example=lambda rng: ((float(rng.uniform(0.005, 0.1)), _P), [0.01 * rng.normal(size=3), 0.01 * rng.normal(size=3)])))
