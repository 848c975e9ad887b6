"""The relative-tilt chain on the core and on gtsam, from the factors of :mod:`factors.tilt`.

States ``eps_k`` (3,) rad, one per sample (a vector space: retract is ``eps + d``); a tilt hinge
factor per valid sample, a random walk per interval, a prior on ``eps_0``. The problem is linear,
so one Gauss-Newton step from 0 is its solution (:func:`solve_relative`).
"""

from __future__ import annotations

import math
import time

import gtsam
import numba
import numpy as np
from numpy.typing import NDArray

from factors.rows import ChainRows
from factors.tilt import (
    TiltParams,
    alloc_tilt_rows,
    tilt_hinge_custom_factor,
    tilt_hinge_row,
    tilt_prior_factor,
    tilt_rows,
    tilt_walk_factor,
    tilt_walk_row,
)
from imujoint.angles import ANGLE_METHODS, angle_row, axis_to_z, correct_row, relative_row
from imujoint.scalar import exp_quat, qmul, rotate, wrap_mod

from .chain import ChainProblem
from .normal_equations import AlternatingNormalEquations, NormalEquations

__all__ = ["RelativeProblem", "tilt_normal_equations", "solve_relative", "relative_graph", "solve_relative_gtsam",
           "axes_in_e1", "compose", "relative_outputs"]

Array = NDArray[np.float64]


@numba.njit(cache=True)
def tilt_normal_equations(eps, t, jE1, jE2, p, Hd, Ho, gx, accumulate=True):  # pragma: no cover - compiled
    """The factors of :func:`factors.tilt.tilt_rows` at ``eps`` (n, 3) accumulated straight into the normal
    equations ``Hd`` (n, 3, 3), ``Ho`` (n-1, 3, 3), ``gx`` (n, 3) (overwritten), one pass.

    The same row kernels (:func:`factors.tilt.tilt_hinge_row`, :func:`factors.tilt.tilt_walk_row`), and
    every entry's terms added in the order of ``tilt_rows`` followed by
    :func:`~estimators.graph.blocks.accumulate` of its hinge, walk and prior batches (the same arrays
    to the last bit, tests/test_fast_paths.py). Returns ``(cost, quadratic_cost)``: gtsam's error (equal
    to ``tilt_rows``' to rounding) and ``0.5 sum |r|^2`` as accumulate sums it. ``accumulate`` False: the
    cost alone (``Hd``, ``Ho``, ``gx`` untouched, may be empty).
    """
    n = eps.shape[0]
    si = 1.0 / p.sigma
    r = np.zeros(3)
    J = np.zeros((3, 3))
    hr = np.zeros(3)
    hJ = np.zeros((3, 3))
    s = np.zeros(3)
    cost = 0.0
    qh = 0.0
    qw = 0.0
    dt_prev = math.nan
    for k in range(n):
        for a in range(3 if accumulate else 0):  # row k starts from zero here (no separate clearing pass)
            gx[k, a] = 0.0
            for b in range(3):
                Hd[k, a, b] = 0.0
                if k + 1 < n:
                    Ho[k, a, b] = 0.0
        ok = True
        for c in range(3):
            ok = ok and math.isfinite(jE1[k, c]) and math.isfinite(jE2[k, c])
        if ok:
            tilt_hinge_row(eps[k], jE1[k], jE2[k], r, J)
            rr = 0.0
            for a in range(3):
                hr[a] = r[a] * si
                cost += 0.5 * hr[a] ** 2
                rr += hr[a] * hr[a]
                for b in range(3):
                    hJ[a, b] = J[a, b] * si
            qh += 0.5 * rr
            for a in range(3 if accumulate else 0):
                u = 0.0
                for q in range(3):
                    u += hJ[q, a] * hr[q]
                gx[k, a] += u
                for b in range(3):
                    u = 0.0
                    for q in range(3):
                        u += hJ[q, a] * hJ[q, b]
                    Hd[k, a, b] += u
        if k == 0:
            continue
        # the walk factor of (t_{k-1}, t_k] (diagonal Jacobians -1/s, 1/s), after the hinge factor of eps_k
        i = k - 1
        dt = t[k] - t[i]
        if dt != dt_prev:
            tilt_walk_row(dt, p, s)
            dt_prev = dt
        rr = 0.0
        for a in range(3):
            e = (eps[k, a] - eps[i, a]) / s[a]
            cost += 0.5 * e ** 2
            rr += e * e
            if not accumulate:
                continue
            j0 = -1.0 / s[a]
            j1 = 1.0 / s[a]
            gx[i, a] += j0 * e
            gx[k, a] += j1 * e
            Hd[i, a, a] += j0 * j0
            Hd[k, a, a] += j1 * j1
            Ho[i, a, a] += j1 * j0
        qw += 0.5 * rr
    rr = 0.0
    for a in range(3):
        e = eps[0, a] / p.prior_std
        cost += 0.5 * e ** 2
        rr += e * e
        if accumulate:
            j = 1.0 / p.prior_std
            gx[0, a] += j * e
            Hd[0, a, a] += j * j
    quadratic = 0.0
    quadratic += qh
    quadratic += qw
    quadratic += 0.5 * rr
    return cost, quadratic


class RelativeProblem(ChainProblem):
    """The relative-tilt chain as a :class:`~estimators.graph.optimize.GraphProblem` (``t`` (n,) s; ``jE1``,
    ``jE2`` (n, 3); ``p`` :class:`~factors.tilt.TiltParams`); ``cost`` accumulates the normal equations
    in the same pass (:func:`tilt_normal_equations`), ``linearize`` of the state costed last reuses them."""

    def __init__(self, t: Array, jE1: Array, jE2: Array, p: TiltParams) -> None:
        self.t = np.ascontiguousarray(t, dtype=float)
        self.jE1 = np.ascontiguousarray(jE1, dtype=float)
        self.jE2 = np.ascontiguousarray(jE2, dtype=float)
        self.p = p
        self.n, self.d = self.t.size, 3
        self._lin = AlternatingNormalEquations(self.n, 3)

    @property
    def rows(self) -> ChainRows:  # type: ignore[override]
        """The factors' rows (:func:`~factors.tilt.tilt_rows`), allocated on first use (the solver needs none)."""
        if getattr(self, "_rows_ws", None) is None:
            self._rows_ws = alloc_tilt_rows(self.n)
        return self._rows_ws

    def _rows(self, eps: Array) -> float:
        return tilt_rows(eps, self.t, self.jE1, self.jE2, self.p, self.rows)

    def cost(self, eps: Array) -> float:
        """Cost at ``eps`` (n, 3), gtsam's ``graph.error`` of the same factors."""
        ne = self._lin.fill(clear=False)  # the kernel overwrites H and g
        c, qc = tilt_normal_equations(np.ascontiguousarray(eps, dtype=float), self.t, self.jE1, self.jE2, self.p,
                                      ne.H_diag, ne.H_off, ne.g_x)
        ne.quadratic_cost = qc
        self._lin.filled(eps, ne, c)
        return float(c)

    def linearize(self, eps: Array) -> tuple[NormalEquations, float]:
        """Normal equations and cost at ``eps`` (from :meth:`cost`'s pass when ``eps`` was the state just costed)."""
        return self._lin.linearize(eps, self.cost)


def axes_in_e1(q1: Array, q2: Array, axis1: Array, axis2: Array) -> tuple[Array, Array]:
    """``q1 axis1`` and ``q2 axis2`` (N, 3) for orientations (N, 4) in E1: the tilt chain's inputs, in one
    compiled pass of :func:`imujoint.scalar.rotate` (the numbers of :func:`imujoint.quat.rotate`, tested)."""
    a, b = np.ascontiguousarray(q1, dtype=float), np.ascontiguousarray(q2, dtype=float)
    out1, out2 = np.empty((a.shape[0], 3)), np.empty((a.shape[0], 3))
    _rotate_rows(a, b, np.asarray(axis1, dtype=float), np.asarray(axis2, dtype=float), out1, out2)
    return out1, out2


@numba.njit(cache=True)
def _rotate_rows(q1, q2, j1, j2, out1, out2):  # pragma: no cover - compiled
    for i in range(q1.shape[0]):
        out1[i, 0], out1[i, 1], out1[i, 2] = rotate(q1[i, 0], q1[i, 1], q1[i, 2], q1[i, 3], j1[0], j1[1], j1[2])
        out2[i, 0], out2[i, 1], out2[i, 2] = rotate(q2[i, 0], q2[i, 1], q2[i, 2], q2[i, 3], j2[0], j2[1], j2[2])


def compose(c: Array, q: Array) -> Array:
    """The products ``c q`` (N, 4) of two quaternion arrays (N, 4), one compiled pass of
    :func:`imujoint.scalar.qmul` (the numbers of :func:`imujoint.quat.mul`, tested)."""
    a, b = np.ascontiguousarray(c, dtype=float), np.ascontiguousarray(q, dtype=float)
    out = np.empty((a.shape[0], 4))
    _mul_rows(a, b, out)
    return out


@numba.njit(cache=True)
def _mul_rows(a, b, out):  # pragma: no cover - compiled
    for i in range(a.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = qmul(a[i, 0], a[i, 1], a[i, 2], a[i, 3],
                                                          b[i, 0], b[i, 1], b[i, 2], b[i, 3])


def relative_outputs(eps: Array, q1: Array, q2c: Array, delta: Array, axis1: Array, axis2: Array,
                     angle_method: str) -> tuple[Array, Array, Array, float]:
    """The outputs of the relative smoother in one compiled pass over its correction ``eps`` (N, 3) rad.

    ``C = exp(eps)`` (:func:`imujoint.scalar.exp_quat`, the numbers of :func:`imujoint.quat.from_rotvec`),
    sensor 2 fully corrected ``C q2c`` (N, 4) (``q2c``: after the heading stage), the heading part of the
    total correction ``wrap(delta - twist_z(C))`` (N,) rad (``delta``: the heading stage's; the twist
    by :func:`imujoint.angles.angle_row`, eq. 13, as :func:`~imujoint.angles.hinge_angle_eq13`), the hinge
    angle (N,) rad of ``q1`` and ``C q2c`` (:func:`imujoint.angles.joint_angle`'s row functions), and the
    RMS of the tilt part ``eps[:, :2]`` (deg; NaN for N = 0). The same row functions, the same numbers
    (tests/test_relative_smoother.py)."""
    n = np.shape(eps)[0]
    q2f, dout, angle = np.empty((n, 4)), np.empty(n), np.empty(n)
    ss = _relative_rows(np.ascontiguousarray(eps, dtype=float), np.ascontiguousarray(q1, dtype=float),
                        np.ascontiguousarray(q2c, dtype=float), np.ascontiguousarray(delta, dtype=float),
                        axis_to_z(axis1), axis_to_z(axis2), ANGLE_METHODS.index(angle_method), q2f, dout, angle)
    tilt = math.degrees(math.sqrt(ss / n)) if n else math.nan
    return q2f, dout, angle, tilt


@numba.njit(cache=True)
def _relative_rows(eps, q1, q2c, delta, r1, r2, method, q2f, dout, angle):  # pragma: no cover - compiled
    ss = 0.0
    for i in range(eps.shape[0]):
        e0, e1, e2 = eps[i, 0], eps[i, 1], eps[i, 2]
        ss += e0 * e0 + e1 * e1
        c0, c1, c2, c3 = exp_quat(e0, e1, e2)
        q2f[i, 0], q2f[i, 1], q2f[i, 2], q2f[i, 3] = qmul(c0, c1, c2, c3, q2c[i, 0], q2c[i, 1], q2c[i, 2], q2c[i, 3])
        dout[i] = wrap_mod(delta[i] - angle_row(c0, c1, c2, c3, 0))
        b = correct_row(q2f[i], 0.0)  # joint_angle_row with delta 0, as joint_angle(q1, q2f, ...)
        w, x, y, z = relative_row(q1[i, 0], q1[i, 1], q1[i, 2], q1[i, 3], b[0], b[1], b[2], b[3], r1, r2)
        angle[i] = angle_row(w, x, y, z, method)
    return ss


def solve_relative(t: Array, jE1: Array, jE2: Array, p: TiltParams) -> tuple[Array, dict]:
    """``eps`` (n, 3) minimising the chain, and ``info`` (``iterations``, ``converged``, ``reason``,
    ``final_error``, ``solve_time``).

    Every factor is linear in ``eps`` (:mod:`factors.tilt`), so the cost is exactly quadratic and the
    Gauss-Newton step from 0 is its minimum: one linearisation, one block-tridiagonal solve, and the
    cost at the result. (A second Gauss-Newton step changes ``eps`` by rounding only, 1e-16 rad:
    tests/test_fast_paths.py compares with :func:`~estimators.graph.optimize` to convergence.)
    """
    t0 = time.perf_counter()
    prob = RelativeProblem(t, jE1, jE2, p)
    ne, _ = prob.linearize(np.zeros((prob.n, 3)))
    dx = ne.solve_in_place()  # one solve: the factorisation and the step in the equations' own arrays
    empty = np.zeros((0, 3, 3))
    cost, _ = tilt_normal_equations(dx, prob.t, prob.jE1, prob.jE2, p, empty, empty, np.zeros((0, 3)), False)
    return dx, {"iterations": 1, "converged": True, "reason": "linear least squares: one exact step",
                "final_error": cost, "solve_time": time.perf_counter() - t0}


def relative_graph(t: Array, jE1: Array, jE2: Array, p: TiltParams) -> gtsam.NonlinearFactorGraph:
    """The chain as a ``gtsam.NonlinearFactorGraph`` on Vector3 keys ``0 .. n-1`` (factors of :mod:`factors.tilt`)."""
    n = int(np.size(t))
    g = gtsam.NonlinearFactorGraph()
    g.add(tilt_prior_factor(0, p))
    ok = np.isfinite(jE1).all(axis=1) & np.isfinite(jE2).all(axis=1)
    for k in range(n):
        if ok[k]:
            g.add(tilt_hinge_custom_factor(k, jE1[k], jE2[k], p.sigma))
        if k + 1 < n:
            g.add(tilt_walk_factor(k, k + 1, float(t[k + 1] - t[k]), p))
    return g


def solve_relative_gtsam(t: Array, jE1: Array, jE2: Array, p: TiltParams) -> tuple[Array, dict]:
    """The same chain optimised by gtsam's Gauss-Newton (sequential Cholesky, natural order) from 0;
    ``info["final_error"]`` is ``graph.error`` at the result."""
    t0 = time.perf_counter()
    n = int(np.size(t))
    g = relative_graph(t, jE1, jE2, p)
    v = gtsam.Values()
    ordering = gtsam.Ordering()
    for k in range(n):
        v.insert(k, np.zeros(3))
        ordering.push_back(k)
    params = gtsam.GaussNewtonParams()
    params.setLinearSolverType("SEQUENTIAL_CHOLESKY")
    params.setOrdering(ordering)
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    opt = gtsam.GaussNewtonOptimizer(g, v, params)
    res = opt.optimize()
    eps = np.array([res.atVector(k) for k in range(n)]).reshape(n, 3)
    return eps, {"iterations": int(opt.iterations()), "final_error": float(g.error(res)),
                 "solve_time": time.perf_counter() - t0}
