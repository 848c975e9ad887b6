"""The factor-graph core (estimators.graph) against dense linear algebra and scipy's least squares."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from estimators.graph import NormalEquations, optimize


def _random_system(rng: np.random.Generator, n: int, d: int, m: int) -> NormalEquations:
    """Random well-posed factors: priors on every step, random between-step and border factors."""
    ne = NormalEquations(n, d, m)
    ne.add(np.arange(n), rng.normal(size=(n, d)), J0=rng.normal(size=(n, d, d)) + 3 * np.eye(d))
    if n > 1:
        k = np.arange(n - 1)
        ne.add(k, rng.normal(size=(n - 1, 2)), J0=rng.normal(size=(n - 1, 2, d)), J1=rng.normal(size=(n - 1, 2, d)),
               w=rng.uniform(0.2, 2.0, n - 1))
    if m:
        ne.add(np.arange(n), rng.normal(size=(n, 1)), J0=rng.normal(size=(n, 1, d)), Jp=rng.normal(size=(n, 1, m)))
        ne.add(None, rng.normal(size=(m, m)), Jp=rng.normal(size=(m, m, m)) + 2 * np.eye(m))
        if n > 1:
            k = np.arange(n - 1)
            ne.add(k, rng.normal(size=(n - 1, 1)), J0=rng.normal(size=(n - 1, 1, d)),
                   J1=rng.normal(size=(n - 1, 1, d)), Jp=rng.normal(size=(n - 1, 1, m)))
    return ne


@pytest.mark.parametrize("d,m", [(1, 0), (2, 0), (3, 3), (6, 6), (2, 1)])
@pytest.mark.parametrize("n", [1, 2, 9])
def test_solve_and_marginals_equal_dense(n: int, d: int, m: int) -> None:
    rng = np.random.default_rng(100 * n + 10 * d + m)
    ne = _random_system(rng, n, d, m)
    H, g = ne.dense()
    # the accumulated matrix is the dense J^T W J (symmetric positive definite)
    np.testing.assert_allclose(H, H.T, atol=1e-12)
    assert np.linalg.eigvalsh(H).min() > 0
    dx, dp = ne.solve()
    s = np.linalg.solve(H, -g)
    np.testing.assert_allclose(np.concatenate([dx.reshape(-1), dp]), s, rtol=1e-9, atol=1e-10)
    cov = np.linalg.inv(H)
    mg = ne.marginals()
    for k in range(n):
        np.testing.assert_allclose(mg.x[k], cov[k * d:(k + 1) * d, k * d:(k + 1) * d], rtol=1e-8, atol=1e-11)
        np.testing.assert_allclose(mg.xp[k], cov[k * d:(k + 1) * d, n * d:], rtol=1e-8, atol=1e-11)
        if k + 1 < n:
            np.testing.assert_allclose(mg.x_next[k], cov[(k + 1) * d:(k + 2) * d, k * d:(k + 1) * d],
                                       rtol=1e-8, atol=1e-11)
    np.testing.assert_allclose(mg.p, cov[n * d:, n * d:], rtol=1e-8, atol=1e-11)
    assert ne.logdet() == pytest.approx(np.linalg.slogdet(H)[1], rel=1e-10, abs=1e-10)
    # model change of the step equals the dense quadratic
    assert ne.model_change(dx, dp) == pytest.approx(g @ s + 0.5 * s @ H @ s, rel=1e-9)


def test_damped_solve_equals_dense() -> None:
    rng = np.random.default_rng(5)
    ne = _random_system(rng, 7, 3, 2)
    H, g = ne.dense()
    lam = 0.3
    Dm = np.diag(np.maximum(np.diag(H), 1e-6))
    dx, dp = ne.solve(lam)
    np.testing.assert_allclose(np.concatenate([dx.reshape(-1), dp]), np.linalg.solve(H + lam * Dm, -g), rtol=1e-9)


def test_singular_system_names_the_block() -> None:
    ne = NormalEquations(4, 2, 0)
    ne.add(np.array([0, 1, 3]), np.ones((3, 2)), J0=np.tile(np.eye(2), (3, 1, 1)))  # step 2 unconstrained
    with pytest.raises(np.linalg.LinAlgError, match="step 2"):
        ne.solve()
    ne = NormalEquations(2, 1, 1)
    ne.add(np.array([0, 1]), np.ones((2, 1)), J0=np.ones((2, 1, 1)))
    with pytest.raises(np.linalg.LinAlgError, match="global"):
        ne.solve()


def test_bad_shapes_are_named() -> None:
    ne = NormalEquations(3, 2, 0)
    with pytest.raises(ValueError, match="J0 of shape"):
        ne.add(np.arange(3), np.ones((3, 2)), J0=np.ones((3, 2, 3)))
    with pytest.raises(ValueError, match="k must lie"):
        ne.add(np.array([0, 2]), np.ones((2, 1)), J0=np.ones((2, 1, 2)), J1=np.ones((2, 1, 2)))
    with pytest.raises(ValueError, match="m=0"):
        ne.add(np.arange(3), np.ones((3, 1)), J0=np.ones((3, 1, 2)), Jp=np.ones((3, 1, 1)))
    with pytest.raises(ValueError, match="n >= 1"):
        NormalEquations(0, 2)


class _Exponentials:
    """Toy chain: x_k scalar; r_k = y_k - a exp(x_k t_k) (per step), smoothness x_{k+1} - x_k, global p = (a,)."""

    def __init__(self, t, y, s):
        self.t, self.y, self.s = t, y, s

    def residuals(self, x, p):
        fit = (self.y - p[0] * np.exp(x * self.t))
        return np.concatenate([fit, (x[1:] - x[:-1]) / self.s, [x[0] - 0.5]])

    def cost(self, state):
        x, p = state
        return 0.5 * float(np.sum(self.residuals(x, p) ** 2))

    def linearize(self, state):
        x, p = state
        n = x.size
        ne = NormalEquations(n, 1, 1)
        e = np.exp(x * self.t)
        r = (self.y - p[0] * e)[:, None]
        ne.add(np.arange(n), r, J0=(-p[0] * e * self.t)[:, None, None], Jp=(-e)[:, None, None])
        k = np.arange(n - 1)
        ne.add(k, ((x[1:] - x[:-1]) / self.s)[:, None], J0=np.full((n - 1, 1, 1), -1 / self.s),
               J1=np.full((n - 1, 1, 1), 1 / self.s))
        ne.add(np.array([0]), np.array([[x[0] - 0.5]]), J0=np.ones((1, 1, 1)))
        return ne, self.cost(state)

    def retract(self, state, dx, dp):
        return state[0] + dx[:, 0], state[1] + dp


@pytest.mark.parametrize("method", ["lm", "gn"])
def test_optimize_matches_scipy(method: str) -> None:
    rng = np.random.default_rng(3)
    n = 40
    t = np.linspace(0.1, 2.0, n)
    xtrue = 0.5 + 0.2 * np.sin(3 * t)
    y = 2.0 * np.exp(xtrue * t) + 0.01 * rng.normal(size=n)
    prob = _Exponentials(t, y, 0.05)
    state, info = optimize(prob, (np.zeros(n), np.array([1.0])), method=method, max_iter=100, tol=1e-10)
    assert info.converged, info.reason
    ref = least_squares(lambda z: prob.residuals(z[:n], z[n:]), np.concatenate([np.zeros(n), [1.0]]),
                        xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(state[0], ref.x[:n], atol=1e-7)
    np.testing.assert_allclose(state[1], ref.x[n:], atol=1e-7)
    assert info.cost == pytest.approx(ref.cost, rel=1e-9)
    # the marginals at the solution are the inverse Gauss-Newton Hessian J^T J of scipy's Jacobian
    cov = np.linalg.inv(ref.jac.T @ ref.jac)
    mg = info.normal_equations.marginals()
    np.testing.assert_allclose(mg.x[:, 0, 0], np.diag(cov)[:n], rtol=1e-5)
    np.testing.assert_allclose(mg.p[0, 0], cov[n, n], rtol=1e-5)


def test_optimize_reports_iteration_limit_as_not_converged() -> None:
    n = 30
    t = np.linspace(0.1, 2.0, n)
    prob = _Exponentials(t, 2.0 * np.exp(0.5 * t), 0.05)
    _, info = optimize(prob, (np.zeros(n) - 2.0, np.array([0.1])), method="lm", max_iter=1)
    assert not info.converged and info.reason == "iteration limit"
    with pytest.raises(ValueError, match="invalid method"):
        optimize(prob, (np.zeros(n), np.array([1.0])), method="newton")
