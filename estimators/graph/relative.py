"""The relative-tilt chain on the core and on gtsam, from the factors of :mod:`factors.tilt`.

States ``eps_k`` (3,) rad, one per sample (a vector space: retract is ``eps + d``); a tilt hinge
factor per valid sample, a random walk per interval, a prior on ``eps_0``. The problem is linear,
so Gauss-Newton converges in one step (the second confirms it).
"""

from __future__ import annotations

import time

import gtsam
import numpy as np
from numpy.typing import NDArray

from factors.tilt import (
    TiltParams,
    alloc_tilt_rows,
    tilt_hinge_custom_factor,
    tilt_prior_factor,
    tilt_rows,
    tilt_walk_factor,
)

from .chain import ChainProblem
from .optimize import optimize

__all__ = ["RelativeProblem", "solve_relative", "relative_graph", "solve_relative_gtsam"]

Array = NDArray[np.float64]


class RelativeProblem(ChainProblem):
    """The relative-tilt chain as a :class:`~estimators.graph.optimize.GraphProblem` (``t`` (n,) s; ``jE1``,
    ``jE2`` (n, 3); ``p`` :class:`~factors.tilt.TiltParams`)."""

    def __init__(self, t: Array, jE1: Array, jE2: Array, p: TiltParams) -> None:
        self.t = np.ascontiguousarray(t, dtype=float)
        self.jE1 = np.ascontiguousarray(jE1, dtype=float)
        self.jE2 = np.ascontiguousarray(jE2, dtype=float)
        self.p = p
        self.n, self.d = self.t.size, 3
        self.rows = alloc_tilt_rows(self.n)

    def _rows(self, eps: Array) -> float:
        return tilt_rows(eps, self.t, self.jE1, self.jE2, self.p, self.rows)


def solve_relative(t: Array, jE1: Array, jE2: Array, p: TiltParams) -> tuple[Array, dict]:
    """``eps`` (n, 3) minimising the chain (Gauss-Newton on the core from 0), and ``info`` (``iterations``,
    ``converged``, ``final_error``, ``solve_time``)."""
    t0 = time.perf_counter()
    prob = RelativeProblem(t, jE1, jE2, p)
    eps, oi = optimize(prob, np.zeros((prob.n, 3)), max_iter=10, tol=1e-12, method="gn")
    return eps, {"iterations": oi.iterations, "converged": oi.converged, "final_error": oi.cost,
                 "solve_time": time.perf_counter() - t0}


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
