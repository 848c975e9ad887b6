"""Solvers of the heading-offset factor graph (hinge + drift + prior), shared by the smoothers.

The graph is a chain: one state ``x_k`` (``[delta]`` or ``[delta, rate]``) per sample,
a unary hinge factor per valid sample (:mod:`factors.hinge`), a binary drift factor
per interval (:mod:`factors.drift`) and a prior on the first state. Three solvers of
the same nonlinear least-squares problem:

``"banded"``
    Gauss-Newton with step halving on the vectorised linearisation; each linear
    system is block tridiagonal and is solved by block elimination in order
    (compiled with numba), which is what gtsam's sequential elimination does for this
    chain with the natural ordering. Marginal variances from the same elimination
    (backward covariance recursion). O(N) time and memory.
``"gtsam"``
    The same Gauss-Newton iteration, each linear system a ``gtsam.GaussianFactorGraph``
    of built-in ``JacobianFactor`` s, eliminated by gtsam (sequential, natural
    ordering); marginals from the resulting ``GaussianBayesNet``.
``"gtsam_lm"``
    A ``gtsam.NonlinearFactorGraph`` with the hinge as ``CustomFactor`` (Python
    callback), built-in drift and prior factors, optimised by gtsam's
    Levenberg-Marquardt; marginals by ``gtsam.Marginals``. The reference; slow.

All three minimise the same cost and agree to the convergence tolerance (tested).

References
----------
F. Dellaert, M. Kaess, "Factor Graphs for Robot Perception", Foundations and Trends
in Robotics 6(1-2), 2017, doi:10.1561/2300000043 (elimination of chains).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import gtsam
import numba
import numpy as np
from numpy.typing import NDArray

from factors.drift import constant_velocity_factor, random_walk_factor, state_prior_factor, whitened_process
from factors.hinge import hinge_custom_factor, hinge_noise_model, hinge_residual, robust_weight

__all__ = ["GraphSpec", "SOLVERS", "solve", "interval_q_delta"]

Array = NDArray[np.float64]

SOLVERS = ("banded", "gtsam", "gtsam_lm")
_ROBUST_CODE = {"none": 0, "huber": 1, "cauchy": 2}


@dataclass(frozen=True, kw_only=True)
class GraphSpec:
    """Coefficients of the graph, derived once from an estimator's parameters.

    ``dim`` 1 (random walk) or 2 (constant velocity); ``sigma`` hinge residual std;
    ``robust``/``k`` M-estimator; ``q_delta`` rad/sqrt(s), ``q_rate`` rad/s/sqrt(s);
    ``q_delta_gap`` rad/sqrt(s): ``q_delta`` of intervals without an odometry increment;
    ``prior_std`` (dim,) std of the prior on the first state; ``max_iter``, ``tol`` (rad)
    of Gauss-Newton.
    """

    dim: int
    sigma: float
    robust: str
    k: float
    q_delta: float
    q_rate: float
    prior_std: tuple[float, ...]
    q_delta_gap: float = math.nan
    max_iter: int
    tol: float

    @property
    def model(self) -> str:
        return "random_walk" if self.dim == 1 else "constant_velocity"

    def packed(self) -> Array:
        """Scalars for the compiled kernels (entry 3, ``q_delta``, is informative only: the kernels take
        per-interval densities, :func:`interval_q_delta`)."""
        k = self.k if math.isfinite(self.k) else 1e300
        return np.array([self.sigma, _ROBUST_CODE[self.robust], k, self.q_delta, self.q_rate,
                         float(self.max_iter), self.tol, float(self.dim)])


# --------------------------------------------------------------------------------------
# compiled chain kernels (shared with the fixed-lag smoother)
# --------------------------------------------------------------------------------------

@numba.njit(cache=True)
def _process(dt, d, qd, qr, F, Qi):  # pragma: no cover - compiled
    """F (2, 2) and Q^-1 (2, 2) of one interval into the given arrays (upper-left d x d used)."""
    if d == 1:
        F[0, 0] = 1.0
        Qi[0, 0] = 1.0 / (qd * qd * dt)
        return
    F[0, 0] = 1.0
    F[0, 1] = dt
    F[1, 0] = 0.0
    F[1, 1] = 1.0
    a = qd * qd * dt + qr * qr * dt * dt * dt / 3.0
    b = qr * qr * dt * dt / 2.0
    c = qr * qr * dt
    det = a * c - b * b
    Qi[0, 0] = c / det
    Qi[0, 1] = -b / det
    Qi[1, 0] = -b / det
    Qi[1, 1] = a / det


@numba.njit(cache=True)
def _hinge_lin(delta, h1x, h1y, h2x, h2y, sigma, rcode, k):  # pragma: no cover - compiled
    """(hess, grad, cost) of one hinge factor at ``delta`` (see factors.hinge.linearize_hinge)."""
    c = math.cos(delta)
    s = math.sin(delta)
    r0 = c * h2x + s * h2y - h1x
    r1 = -s * h2x + c * h2y - h1y
    j0 = -s * h2x + c * h2y
    j1 = -c * h2x - s * h2y
    e = math.sqrt(r0 * r0 + r1 * r1) / sigma
    if rcode == 0:
        w = 1.0
        cost = 0.5 * e * e
    elif rcode == 1:
        if e <= k:
            w = 1.0
            cost = 0.5 * e * e
        else:
            w = k / e
            cost = k * e - 0.5 * k * k
    else:
        w = 1.0 / (1.0 + (e / k) ** 2)
        cost = 0.5 * k * k * math.log1p((e / k) ** 2)
    s2 = sigma * sigma
    return w * (j0 * j0 + j1 * j1) / s2, w * (j0 * r0 + j1 * r1) / s2, cost


@numba.njit(cache=True)
def _cost(t, h, valid, x, n, d, par, pm, pl, qdi):  # pragma: no cover - compiled
    """Total cost of the chain at states ``x[:n]``; ``qdi[i + 1]`` is ``q_delta`` of the interval (t_i, t_i+1]."""
    sigma, rcode, k, qr = par[0], int(par[1]), par[2], par[4]
    F = np.zeros((2, 2))
    Qi = np.zeros((2, 2))
    total = 0.0
    # prior
    for a in range(d):
        for b in range(d):
            total += 0.5 * (x[0, a] - pm[a]) * pl[a, b] * (x[0, b] - pm[b])
    for i in range(n):
        if valid[i]:
            total += _hinge_lin(x[i, 0], h[i, 0], h[i, 1], h[i, 2], h[i, 3], sigma, rcode, k)[2]
        if i + 1 < n:
            _process(t[i + 1] - t[i], d, qdi[i + 1], qr, F, Qi)
            e = np.zeros(2)
            for a in range(d):
                e[a] = x[i + 1, a]
                for b in range(d):
                    e[a] -= F[a, b] * x[i, b]
            for a in range(d):
                for b in range(d):
                    total += 0.5 * e[a] * Qi[a, b] * e[b]
    return total


@numba.njit(cache=True)
def _assemble(t, h, valid, x, n, d, par, pm, pl, D, Off, g, qdi):  # pragma: no cover - compiled
    """Gauss-Newton normal equations (block tridiagonal: D (n,2,2), Off (n-1,2,2), g (n,2)); returns the cost."""
    sigma, rcode, k, qr = par[0], int(par[1]), par[2], par[4]
    F = np.zeros((2, 2))
    Qi = np.zeros((2, 2))
    QiF = np.zeros((2, 2))
    e = np.zeros(2)
    qe = np.zeros(2)
    total = 0.0
    for i in range(n):
        for a in range(2):
            g[i, a] = 0.0
            for b in range(2):
                D[i, a, b] = 0.0
    for a in range(d):
        for b in range(d):
            D[0, a, b] += pl[a, b]
            g[0, a] += pl[a, b] * (x[0, b] - pm[b])
            total += 0.5 * (x[0, a] - pm[a]) * pl[a, b] * (x[0, b] - pm[b])
    for i in range(n):
        if valid[i]:
            hs, gr, c = _hinge_lin(x[i, 0], h[i, 0], h[i, 1], h[i, 2], h[i, 3], sigma, rcode, k)
            D[i, 0, 0] += hs
            g[i, 0] += gr
            total += c
        if i + 1 < n:
            _process(t[i + 1] - t[i], d, qdi[i + 1], qr, F, Qi)
            for a in range(d):
                e[a] = x[i + 1, a]
                for b in range(d):
                    e[a] -= F[a, b] * x[i, b]
            for a in range(d):
                qe[a] = 0.0
                for b in range(d):
                    qe[a] += Qi[a, b] * e[b]
                    QiF[a, b] = 0.0
                    for c2 in range(d):
                        QiF[a, b] += Qi[a, c2] * F[c2, b]
            for a in range(d):
                total += 0.5 * e[a] * qe[a]
                g[i + 1, a] += qe[a]
                for b in range(d):
                    g[i, a] -= F[b, a] * qe[b]
                    D[i + 1, a, b] += Qi[a, b]
                    Off[i, a, b] = -QiF[b, a]  # block (i, i+1) = -F^T Q^-1
                    acc = 0.0
                    for c2 in range(d):
                        acc += F[c2, a] * QiF[c2, b]
                    D[i, a, b] += acc
    return total


@numba.njit(cache=True)
def _inv(S, d, out):  # pragma: no cover - compiled
    if d == 1:
        out[0, 0] = 1.0 / S[0, 0]
        return
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    out[0, 0] = S[1, 1] / det
    out[0, 1] = -S[0, 1] / det
    out[1, 0] = -S[1, 0] / det
    out[1, 1] = S[0, 0] / det


@numba.njit(cache=True)
def _btd_solve(D, Off, g, n, d, dx, want_var, var):  # pragma: no cover - compiled
    """Solve ``H dx = -g`` for block-tridiagonal SPD ``H``; optionally ``var[i] = (H^-1)_{ii}[0, 0]``."""
    Si = np.zeros((n, 2, 2))
    y = np.zeros((n, 2))
    S = np.zeros((2, 2))
    T = np.zeros((2, 2))
    for a in range(d):
        y[0, a] = -g[0, a]
        for b in range(d):
            S[a, b] = D[0, a, b]
    _inv(S, d, Si[0])
    for i in range(n - 1):
        # T = O_i^T Si_i
        for a in range(d):
            for b in range(d):
                acc = 0.0
                for c in range(d):
                    acc += Off[i, c, a] * Si[i, c, b]
                T[a, b] = acc
        for a in range(d):
            acc = -g[i + 1, a]
            for c in range(d):
                acc -= T[a, c] * y[i, c]
            y[i + 1, a] = acc
            for b in range(d):
                acc = D[i + 1, a, b]
                for c in range(d):
                    acc -= T[a, c] * Off[i, c, b]
                S[a, b] = acc
        _inv(S, d, Si[i + 1])
    for a in range(d):
        acc = 0.0
        for b in range(d):
            acc += Si[n - 1, a, b] * y[n - 1, b]
        dx[n - 1, a] = acc
    for i in range(n - 2, -1, -1):
        for a in range(d):
            acc = y[i, a]
            for b in range(d):
                acc -= Off[i, a, b] * dx[i + 1, b]
            T[0, a] = acc
        for a in range(d):
            acc = 0.0
            for b in range(d):
                acc += Si[i, a, b] * T[0, b]
            dx[i, a] = acc
    if want_var:
        P = np.zeros((2, 2))
        G = np.zeros((2, 2))
        GP = np.zeros((2, 2))
        for a in range(d):
            for b in range(d):
                P[a, b] = Si[n - 1, a, b]
        var[n - 1] = P[0, 0]
        for i in range(n - 2, -1, -1):
            for a in range(d):
                for b in range(d):
                    acc = 0.0
                    for c in range(d):
                        acc += Si[i, a, c] * Off[i, c, b]
                    G[a, b] = acc
            for a in range(d):
                for b in range(d):
                    acc = 0.0
                    for c in range(d):
                        acc += G[a, c] * P[c, b]
                    GP[a, b] = acc
            for a in range(d):
                for b in range(d):
                    acc = Si[i, a, b]
                    for c in range(d):
                        acc += GP[a, c] * G[b, c]
                    T[a, b] = acc
            for a in range(d):
                for b in range(d):
                    P[a, b] = T[a, b]
            var[i] = P[0, 0]


@numba.njit(cache=True)
def _gauss_newton(t, h, valid, x, n, d, par, pm, pl, want_var, var, qdi):  # pragma: no cover - compiled
    """Gauss-Newton with step halving on the chain, ``x[:n]`` updated in place (``qdi``: see :func:`_cost`).

    Returns ``(iterations, final cost, converged)``; ``var[:n]`` holds the marginal
    variances of ``delta`` at the solution if ``want_var``.
    """
    max_iter = int(par[5])
    tol = par[6]
    D = np.zeros((n, 2, 2))
    Off = np.zeros((max(n - 1, 1), 2, 2))
    g = np.zeros((n, 2))
    dx = np.zeros((n, 2))
    xt = np.zeros((n, 2))
    dummy = np.zeros(1)
    cost = _assemble(t, h, valid, x, n, d, par, pm, pl, D, Off, g, qdi)
    it = 0
    converged = False
    while it < max_iter:
        it += 1
        _btd_solve(D, Off, g, n, d, dx, False, dummy)
        step = 1.0
        accepted = False
        for _ in range(30):
            for i in range(n):
                for a in range(d):
                    xt[i, a] = x[i, a] + step * dx[i, a]
            c_new = _cost(t, h, valid, xt, n, d, par, pm, pl, qdi)
            if c_new <= cost + 1e-12 * abs(cost) + 1e-300:
                accepted = True
                break
            step *= 0.5
        mx = 0.0
        if accepted:
            for i in range(n):
                for a in range(d):
                    mx = max(mx, abs(xt[i, a] - x[i, a]))
                    x[i, a] = xt[i, a]
        cost = _assemble(t, h, valid, x, n, d, par, pm, pl, D, Off, g, qdi)
        if mx < tol or not accepted:
            converged = mx < tol or not accepted
            break
    if want_var:
        _btd_solve(D, Off, g, n, d, dx, True, var)
    return it, cost, converged


# --------------------------------------------------------------------------------------
# drivers
# --------------------------------------------------------------------------------------

def _pack_h(h1: Array, h2: Array) -> tuple[Array, NDArray[np.bool_]]:
    h = np.ascontiguousarray(np.concatenate([h1, h2], axis=1))
    valid = np.isfinite(h).all(axis=1)
    h = np.where(valid[:, None], h, 0.0)
    return h, valid


def _prior(spec: GraphSpec, mean0: float) -> tuple[Array, Array]:
    pm = np.zeros(2)
    pm[0] = mean0
    pl = np.zeros((2, 2))
    for a in range(spec.dim):
        pl[a, a] = 1.0 / spec.prior_std[a] ** 2
    return pm, pl


def interval_q_delta(spec: GraphSpec, n: int, gaps: NDArray[np.bool_] | None = None) -> Array:
    """``q_delta`` per interval as the kernels take it, (N,) rad/sqrt(s): entry ``i + 1`` for (t_i, t_i+1].

    ``gaps`` (N-1,) marks the intervals without an odometry increment; they get
    ``spec.q_delta_gap`` (the orientation-only density), the others ``spec.q_delta``.
    """
    q = np.full(max(n, 1), spec.q_delta)
    if gaps is not None and n > 1:
        g = np.asarray(gaps, dtype=bool)
        if g.shape != (n - 1,):
            raise ValueError(f"interval_q_delta: expected gaps of shape ({n - 1},), got {g.shape}")
        q[1:][g] = spec.q_delta_gap
    return q


def solve(t: Array, h1: Array, h2: Array, x0: Array, prior_mean: float, spec: GraphSpec, solver: str = "banded",
          want_std: bool = True, gaps: NDArray[np.bool_] | None = None) -> tuple[Array, Array | None, dict]:
    """Minimise the chain cost from the initial states ``x0`` (N, dim).

    Parameters
    ----------
    t : (N,) s
    h1, h2 : (N, 2)
        Horizontal axis projections (NaN rows: no hinge factor).
    x0 : (N, dim)
        Initial states, ``delta`` unwrapped (rad) and rate (rad/s).
    prior_mean : float, rad
        Mean of the prior on the first ``delta`` (the rate prior has mean 0).
    spec : GraphSpec
    solver : {"banded", "gtsam", "gtsam_lm"}
    want_std : bool
        Also compute the marginal standard deviation of ``delta``.
    gaps : (N-1,) bool, optional
        Intervals without an odometry increment (their drift uses ``spec.q_delta_gap``).

    Returns
    -------
    x : (N, dim)
        Solution.
    std : (N,) rad or None
        Marginal standard deviation of ``delta``.
    info : dict
        ``iterations``, ``solve_time`` (s), ``final_error`` (cost as gtsam's error),
        ``converged``, ``solver``.
    """
    if solver not in SOLVERS:
        raise ValueError(f'invalid solver "{solver}" (valid: {", ".join(SOLVERS)})')
    n = t.size
    d = spec.dim
    t0 = time.perf_counter()
    h, valid = _pack_h(h1, h2)
    pm, pl = _prior(spec, prior_mean)
    qdi = interval_q_delta(spec, n, gaps)
    if solver == "banded":
        x = np.zeros((n, 2))
        x[:, :d] = x0
        var = np.zeros(n)
        it, cost, conv = _gauss_newton(np.ascontiguousarray(t, dtype=float), h, valid, x, n, d, spec.packed(), pm,
                                       pl, want_std, var, qdi)
        out, std = x[:, :d].copy(), (np.sqrt(var) if want_std else None)
    elif solver == "gtsam":
        out, std, it, cost, conv = _solve_gtsam_linear(t, h, valid, np.array(x0, float), pm, pl, spec, want_std, qdi)
    else:
        out, std, it, cost, conv = _solve_gtsam_lm(t, h, valid, np.array(x0, float), pm, pl, spec, want_std, qdi)
    info = {"iterations": int(it), "solve_time": time.perf_counter() - t0, "final_error": float(cost),
            "converged": bool(conv), "solver": solver}
    return out, std, info


def _numpy_cost(t: Array, h: Array, valid: NDArray[np.bool_], x: Array, pm: Array, pl: Array,
                spec: GraphSpec, qdi: Array) -> float:
    d = spec.dim
    xx = np.zeros((x.shape[0], 2))
    xx[:, :d] = x
    return float(_cost(np.ascontiguousarray(t, float), h, valid, xx, x.shape[0], d, spec.packed(), pm, pl, qdi))


def _solve_gtsam_linear(t, h, valid, x, pm, pl, spec, want_std, qdi):
    """Gauss-Newton driven from Python; each step a GaussianFactorGraph of built-in JacobianFactors."""
    n, d = x.shape
    unit_d = gtsam.noiseModel.Unit.Create(d)
    unit2 = gtsam.noiseModel.Unit.Create(2)
    ordering = gtsam.Ordering()
    for i in range(n):
        ordering.push_back(i)
    dts = np.diff(t)
    whit = [whitened_process(float(dt), spec.model, float(qdi[i + 1]), spec.q_rate) for i, dt in enumerate(dts)]
    Lp = np.sqrt(np.diag(pl)[:d])
    kk = spec.k if math.isfinite(spec.k) else math.inf

    def build(xc: Array):
        g = gtsam.GaussianFactorGraph()
        g.add(gtsam.JacobianFactor(0, np.diag(Lp), -Lp * (xc[0] - pm[:d]), unit_d))
        r_h1 = np.where(valid[:, None], h[:, :2], np.nan)
        r_h2 = np.where(valid[:, None], h[:, 2:], np.nan)
        # hinge rows, whitened and robust-reweighted as NoiseModelFactor::linearize
        r, jac = hinge_residual(xc[:, 0], r_h1, r_h2)
        e = np.linalg.norm(r, axis=1) / spec.sigma
        sw = np.sqrt(robust_weight(np.nan_to_num(e), spec.robust, kk)) / spec.sigma
        for i in np.flatnonzero(valid):
            A = np.zeros((2, d))
            A[:, 0] = jac[i] * sw[i]
            g.add(gtsam.JacobianFactor(int(i), A, -r[i] * sw[i], unit2))
        for i in range(n - 1):
            A0, A1 = whit[i]
            g.add(gtsam.JacobianFactor(i, A0, i + 1, A1, -(A0 @ xc[i] + A1 @ xc[i + 1]), unit_d))
        return g

    cost = _numpy_cost(t, h, valid, x, pm, pl, spec, qdi)
    it, conv = 0, False
    while it < spec.max_iter:
        it += 1
        gfg = build(x)
        delta = gfg.eliminateSequential(ordering).optimize()
        dx = np.array([delta.at(i) for i in range(n)]).reshape(n, d)
        step, accepted = 1.0, False
        for _ in range(30):
            xt = x + step * dx
            c_new = _numpy_cost(t, h, valid, xt, pm, pl, spec, qdi)
            if c_new <= cost + 1e-12 * abs(cost) + 1e-300:
                accepted = True
                break
            step *= 0.5
        mx = float(np.max(np.abs(xt - x))) if accepted else 0.0
        if accepted:
            x, cost = xt, c_new
        if mx < spec.tol or not accepted:
            conv = True
            break
    std = None
    if want_std:
        bn = build(x).eliminateSequential(ordering)
        std = np.sqrt(_bayes_net_variances(bn, n, d))
    return x, std, it, cost, conv


def _bayes_net_variances(bn, n: int, d: int) -> Array:
    """Marginal variances of ``delta`` from a chain GaussianBayesNet (conditionals on keys 0..n-1 in order)."""
    var = np.empty(n)
    P = None
    for i in range(n - 1, -1, -1):
        c = bn.at(i)
        Ri = np.linalg.inv(c.R())
        own = Ri @ Ri.T
        if P is None:
            P = own
        else:
            G = Ri @ c.S()
            P = own + G @ P @ G.T
        var[i] = P[0, 0]
    return var


def _solve_gtsam_lm(t, h, valid, x, pm, pl, spec, want_std, qdi):
    """gtsam Levenberg-Marquardt on a NonlinearFactorGraph (hinge as CustomFactor)."""
    n, d = x.shape
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    noise = hinge_noise_model(spec.sigma, spec.robust, spec.k if spec.robust != "none" else None)
    graph.add(state_prior_factor(0, pm[:d], np.array(spec.prior_std[:d])))
    for i in range(n):
        values.insert(i, np.array(x[i], float))
        if valid[i]:
            graph.add(hinge_custom_factor(i, h[i, :2], h[i, 2:], noise, dim=d))
        if i + 1 < n:
            dt = float(t[i + 1] - t[i])
            if d == 1:
                graph.add(random_walk_factor(i, i + 1, dt, float(qdi[i + 1])))
            else:
                graph.add(constant_velocity_factor(i, i + 1, dt, float(qdi[i + 1]), spec.q_rate))
    params = gtsam.LevenbergMarquardtParams()
    params.setLinearSolverType("SEQUENTIAL_CHOLESKY")  # a deep chain overflows the stack in multifrontal mode
    params.setMaxIterations(spec.max_iter)
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    ordering = gtsam.Ordering()
    for i in range(n):
        ordering.push_back(i)
    params.setOrdering(ordering)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    res = opt.optimize()
    out = np.array([res.atVector(i) for i in range(n)]).reshape(n, d)
    std = None
    if want_std:
        lin = graph.linearize(res)
        std = np.sqrt(_bayes_net_variances(lin.eliminateSequential(ordering), n, d))
    # converged: LM stopped before its iteration limit (its relative/absolute error tolerances were met)
    return out, std, opt.iterations(), graph.error(res), opt.iterations() < spec.max_iter

