"""One definition per factor: the compiled kernels against gtsam's built-in/CustomFactor versions; the heading
and relative-tilt graphs' costs evaluated by gtsam (``graph.error``); the converged flag; the fixed-lag
random-walk and non-Huber branches."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from estimators.fixed_lag import FixedLagSmoother
from estimators.graph.heading import HeadingGraphParams, HeadingProblem, graph_inputs, raw_delta_first
from estimators.graph.heading_gtsam import heading_graph
from estimators.graph.relative import RelativeProblem, relative_graph
from estimators.heading_smoother import HeadingSmoother
from estimators.relative_smoother import smooth_relative_rotation
from factors import drift as D
from factors import tilt as T
from factors.robust import loss_weight, robust_code
from tests.test_smoothers import hinge_rec


def _values(x: np.ndarray) -> gtsam.Values:
    v = gtsam.Values()
    for i, row in enumerate(np.atleast_2d(x)):
        v.insert(i, np.array(row, dtype=float))
    return v


@pytest.mark.parametrize("robust", ["none", "huber", "cauchy"])
def test_robust_kernel_equals_gtsam_mestimator(robust: str) -> None:
    k = {"none": 1.0, "huber": 1.345, "cauchy": 2.3849}[robust]
    gt = {"none": gtsam.noiseModel.mEstimator.Null.Create(), "huber": gtsam.noiseModel.mEstimator.Huber.Create(k),
          "cauchy": gtsam.noiseModel.mEstimator.Cauchy.Create(k)}[robust]
    for e in (0.0, 0.3, 1.0, 1.344, 1.346, 2.0, 7.5):
        rho, w = loss_weight(e, robust_code(robust), k)
        assert rho == pytest.approx(gt.loss(e), rel=1e-12, abs=1e-15)
        assert w == pytest.approx(gt.weight(e), rel=1e-12)


@pytest.mark.parametrize("model", ["random_walk", "constant_velocity"])
def test_drift_builtin_factor_equals_whitened_kernel(model: str) -> None:
    """The built-in gtsam factor of each drift model has the kernel's residual: error == |A0 x0 + A1 x1|^2 / 2."""
    rng = np.random.default_rng(1)
    d = D.state_dim(model)
    for dt, q in ((0.01, 0.05), (0.3, 0.001), (2.0, 0.2)):
        x0, x1 = rng.normal(size=d), rng.normal(size=d)
        A0, A1 = D.whitened_process(dt, model, q, 0.002)
        e = A0 @ x0 + A1 @ x1
        f = D.random_walk_factor(0, 1, dt, q) if d == 1 else D.constant_velocity_factor(0, 1, dt, q, 0.002)
        assert f.error(_values(np.stack([x0, x1]))) == pytest.approx(0.5 * e @ e, rel=1e-10)
        # and the kernel whitens the covariance of process_row: A1^-1 A1^-T = Q, A1^-1 A0 = -F
        F, Qm = D.process_model([dt], model, q, 0.002)
        L = np.linalg.inv(A1)
        np.testing.assert_allclose(L @ L.T, Qm[0], rtol=1e-10, atol=1e-18)
        np.testing.assert_allclose(-L @ A0, F[0], atol=1e-12)


def test_tilt_factors_equal_gtsam_versions_and_numerical_jacobian() -> None:
    rng = np.random.default_rng(4)
    p = T.TiltParams(sigma=0.1, tilt_q=0.01, heading_q=0.0003, prior_std=0.1)
    for _ in range(5):
        a, b = rng.normal(size=3), rng.normal(size=3)
        eps = 0.02 * rng.normal(size=3)
        r, J = np.zeros(3), np.zeros((3, 3))
        T.tilt_hinge_row(eps, a, b, r, J)
        np.testing.assert_allclose(r, b + np.cross(eps, b) - a, atol=1e-15)
        num = np.stack([(np.cross(eps + h, b) - np.cross(eps - h, b)) / 2e-6 for h in np.eye(3) * 1e-6], axis=1)
        np.testing.assert_allclose(J, num, atol=1e-9)
        f = T.tilt_hinge_custom_factor(0, a, b, p.sigma)
        assert f.error(_values(eps)) == pytest.approx(0.5 * r @ r / p.sigma**2, rel=1e-12)
        np.testing.assert_allclose(f.linearize(_values(eps)).jacobian()[0], J / p.sigma, atol=1e-12)
    w = T.tilt_walk_factor(0, 1, 0.04, p)
    x = 0.01 * rng.normal(size=(2, 3))
    s = np.array([p.tilt_q, p.tilt_q, p.heading_q]) * math.sqrt(0.04)
    assert w.error(_values(x)) == pytest.approx(0.5 * np.sum(((x[1] - x[0]) / s) ** 2), rel=1e-12)


@pytest.mark.parametrize("kw", [{}, {"drift": "random_walk", "robust": "cauchy"}, {"robust": "none"}])
def test_heading_cost_is_gtsams_graph_error(kw: dict) -> None:
    """The fast path's cost (the rows of factors/) equals gtsam's graph.error of the same graph, at the solution and
    elsewhere, and the "gtsam" solver reports graph.error."""
    rec = hinge_rec(n=200, noise=0.02, vertical=True, delta=lambda t: 0.3 * np.sin(t))
    sm = HeadingSmoother(**kw)
    est = sm.run(rec)
    p = HeadingGraphParams(**kw)
    spec = p.graph_spec(False)
    h1, h2, _, _, gaps = graph_inputs(rec, p, "test", False)
    raw0 = raw_delta_first(h1, h2)
    x = np.stack([est.info["delta_unwrapped"]] + ([est.info["rate"]] if spec.dim == 2 else []), axis=1)
    graph = heading_graph(rec.t, h1, h2, raw0, spec, gaps)
    prob = HeadingProblem(rec.t, h1, h2, raw0, spec, gaps)
    for xx in (x, x + 0.05 * np.sin(np.arange(rec.n))[:, None]):
        assert prob.cost(xx) == pytest.approx(graph.error(_values(xx)), rel=1e-10)
    assert est.info["final_error"] == pytest.approx(graph.error(_values(x)), rel=1e-10)
    g = HeadingSmoother(solver="gtsam", **kw).run(rec)
    assert g.info["final_error"] == pytest.approx(est.info["final_error"], rel=1e-8)
    np.testing.assert_allclose(g.delta, est.delta, atol=1e-7)


def test_relative_cost_is_gtsams_graph_error() -> None:
    rng = np.random.default_rng(2)
    n = 80
    t = np.cumsum(rng.uniform(0.008, 0.012, n))
    a = rng.normal(size=(n, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = a + 0.02 * rng.normal(size=(n, 3))
    a[10:14] = np.nan
    p = T.TiltParams(sigma=0.1, tilt_q=0.01, heading_q=0.0003, prior_std=0.1)
    eps = smooth_relative_rotation(t, a, b)
    g = relative_graph(t, a, b, p)
    prob = RelativeProblem(t, a, b, p)
    for e in (eps, eps + 0.01):
        assert prob.cost(e) == pytest.approx(g.error(_values(e)), rel=1e-10)
    # the banded solution is gtsam's optimum: no direction lowers graph.error
    np.testing.assert_allclose(smooth_relative_rotation(t, a, b, solver="gtsam"), eps, atol=1e-10)


def test_converged_flag_is_honest() -> None:
    rec = hinge_rec(n=300, noise=0.02, vertical=True)
    ok = HeadingSmoother().run(rec).info
    assert ok["converged"] and ok["reason"] in ("step below tol", "cost stopped decreasing")
    cut = HeadingSmoother(max_iter=1).run(rec).info
    assert cut["iterations"] == 1 and not cut["converged"] and cut["reason"] == "iteration limit"


@pytest.mark.parametrize("kw", [{"drift": "random_walk"}, {"robust": "none"}, {"robust": "cauchy"},
                                {"drift": "random_walk", "robust": "cauchy", "angle_method": "eq11"}])
def test_fixed_lag_branches_step_equals_run_and_cover_batch(kw: dict) -> None:
    """The random-walk and non-Huber branches of the window: step == run bitwise; a lag covering the recording
    gives the batch solution (measured agreement up to 2.5e-8 rad with the Cauchy loss, where both stop on the
    relative cost change; bound 1e-7)."""
    rec = hinge_rec(n=250, noise=0.02, vertical=True, delta=lambda t: 0.4 * np.sin(0.7 * t))
    q1 = np.array(rec.quat1)
    q1[60:66] = np.nan
    rec = rec.replace(quat1=q1)
    fl = FixedLagSmoother(lag=0.4, **kw)
    est = fl.run(rec)
    fl.reset(rec.axis1, rec.axis2)
    steps = [fl.step(t, a, c) for t, a, c in zip(rec.t, rec.quat1, rec.quat2)]
    d = np.concatenate([s.final_delta for s in steps] + [fl.window()["delta"]])
    np.testing.assert_array_equal(d, est.delta)
    np.testing.assert_array_equal([s.angle for s in steps], est.info["angle_newest"])
    b = HeadingSmoother(**kw).run(rec)
    f = FixedLagSmoother(lag=1e6, **kw).run(rec)
    np.testing.assert_allclose(f.delta, b.delta, atol=1e-7)
    np.testing.assert_allclose(f.delta_std, b.delta_std, rtol=1e-5)
    np.testing.assert_allclose(f.angle, b.angle, atol=1e-7, equal_nan=True)
    # accuracy against the true offset (vertical passages, noise 0.02 rad): measured delta RMSE 1.67-1.88 deg
    # for the lag of 0.4 s over these branches (batch 1.41-1.50); bound 2.2 deg
    err = np.angle(np.exp(1j * (est.delta - rec.truth.delta)))
    assert np.degrees(np.sqrt(np.mean(err**2))) < 2.2
