"""Factors: analytic Jacobians vs numerical derivatives; built-in vs CustomFactor versions."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from factors import drift as D
from factors import hinge as H
from imujoint import quat as Q
from imujoint.angles import heading_offset


def _values(*xs: np.ndarray) -> gtsam.Values:
    v = gtsam.Values()
    for i, x in enumerate(xs):
        v.insert(i, np.atleast_1d(np.asarray(x, float)))
    return v


def _num_jac(factor, values: gtsam.Values, key: int, dim: int, eps: float = 1e-6) -> np.ndarray:
    base = values.atVector(key)
    cols = []
    for a in range(dim):
        vp, vm = gtsam.Values(values), gtsam.Values(values)
        dp = base.copy()
        dp[a] += eps
        dm = base.copy()
        dm[a] -= eps
        vp.update(key, dp)
        vm.update(key, dm)
        cols.append((factor.unwhitenedError(vp) - factor.unwhitenedError(vm)) / (2 * eps))
    return np.stack(cols, axis=1)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


def test_hinge_residual_zero_at_true_offset(rng: np.random.Generator) -> None:
    q1 = Q.random(50, rng)
    rel = Q.from_axis_angle([0.0, 1.0, 0.0], rng.uniform(-2, 2, 50))
    delta = rng.uniform(-3, 3, 50)
    q2 = Q.mul(Q.rot_z(delta), Q.mul(q1, rel))  # sensor 2 in E2 = Rz(delta) E1
    h1, h2 = H.horizontal_projections(q1, q2, [0, 1, 0], [0, 1, 0])
    r, _ = H.hinge_residual(delta, h1, h2)
    np.testing.assert_allclose(r, 0.0, atol=1e-12)
    # the residual's zero is the paper's eq. (8) offset
    np.testing.assert_allclose(Q.wrap_to_pi(heading_offset(Q.rotate(q1, [0, 1, 0]), Q.rotate(q2, [0, 1, 0])) - delta),
                               0.0, atol=1e-9)


def test_hinge_squared_residual_identity(rng: np.random.Generator) -> None:
    h1, h2 = rng.normal(size=(20, 2)), rng.normal(size=(20, 2))
    d = rng.uniform(-4, 4, 20)
    r, _ = H.hinge_residual(d, h1, h2)
    n1, n2 = np.linalg.norm(h1, axis=1), np.linalg.norm(h2, axis=1)
    raw = np.arctan2(h2[:, 1], h2[:, 0]) - np.arctan2(h1[:, 1], h1[:, 0])
    np.testing.assert_allclose(np.sum(r * r, 1), (n1 - n2) ** 2 + 4 * n1 * n2 * np.sin((d - raw) / 2) ** 2,
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("dim", [1, 2])
@pytest.mark.parametrize("robust", ["none", "huber", "cauchy"])
def test_hinge_custom_jacobian_and_builtin_linearisation(rng: np.random.Generator, dim: int, robust: str) -> None:
    sigma = 0.05
    for _ in range(5):
        h1, h2 = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
        x = np.r_[rng.uniform(-4, 4), rng.normal()][:dim]
        f = H.hinge_custom_factor(0, h1, h2, H.hinge_noise_model(sigma, robust), dim=dim)
        v = _values(x)
        _, jac = H.hinge_residual(x[0], h1, h2)
        Hn = _num_jac(f, v, 0, dim)
        np.testing.assert_allclose(Hn[:, 0], jac, atol=1e-8)
        if dim == 2:
            np.testing.assert_allclose(Hn[:, 1], 0.0, atol=1e-12)
        # built-in JacobianFactor from the linearisation == gtsam's own linearisation of the CustomFactor
        lin_c = f.linearize(v)
        lin_b = H.hinge_jacobian_factor(0, x[0], h1, h2, sigma, robust, dim=dim)
        np.testing.assert_allclose(lin_b.augmentedJacobian(), lin_c.augmentedJacobian(), rtol=1e-10, atol=1e-12)
        # vectorised linearisation: Hessian, gradient and error as gtsam reports them
        hs, gr, cost = H.linearize_hinge(np.array([x[0]]), h1[None], h2[None], sigma, robust)
        A = lin_c.augmentedJacobian()
        np.testing.assert_allclose(hs[0], A[:, 0] @ A[:, 0], rtol=1e-10)
        np.testing.assert_allclose(gr[0], -(A[:, 0] @ A[:, -1]), rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(cost[0], f.error(v), rtol=1e-10)


def test_hinge_information_vanishes_when_axis_vertical() -> None:
    h1 = np.array([[1e-3, 0.0], [0.0, 0.0]])
    h2 = np.array([[0.0, 1e-3], [0.0, 0.0]])
    hs, gr, _ = H.linearize_hinge(np.zeros(2), h1, h2, 0.05)
    assert hs[0] == pytest.approx(1e-6 / 0.05**2)
    assert hs[1] == 0.0 and gr[1] == 0.0


def test_hinge_nan_rows_contribute_nothing() -> None:
    h = np.array([[np.nan, np.nan], [0.5, 0.5]])
    hs, gr, cost = H.linearize_hinge(np.zeros(2), h, h, 0.05)
    assert hs[0] == 0.0 and gr[0] == 0.0 and cost[0] == 0.0
    assert np.all(np.isfinite([hs[1], gr[1], cost[1]]))


def test_hinge_prior_rot2_equals_chord_to_second_order(rng: np.random.Generator) -> None:
    sigma = 0.05
    h1 = np.array([0.6, 0.2])
    ang = 0.7
    h2 = 0.95 * np.array([np.cos(ang) * h1[0] - np.sin(ang) * h1[1], np.sin(ang) * h1[0] + np.cos(ang) * h1[1]])
    fr = H.hinge_prior_rot2(0, h1, h2, sigma)
    fc = H.hinge_custom_factor(0, h1, h2, H.hinge_noise_model(sigma))
    const = (np.linalg.norm(h1) - np.linalg.norm(h2)) ** 2 / (2 * sigma**2)
    for e in (1e-3, -2e-3, 1e-2):
        vr = gtsam.Values()
        vr.insert(0, gtsam.Rot2(ang + e))
        ec = fc.error(_values([ang + e])) - const
        assert fr.error(vr) == pytest.approx(ec, rel=1e-4 + e**2)
    with pytest.raises(ValueError, match="vertical"):
        H.hinge_prior_rot2(0, [0.0, 0.0], [0.1, 0.0], sigma)


def test_noise_model_validation() -> None:
    with pytest.raises(ValueError, match='invalid robust="tukey"'):
        H.hinge_noise_model(0.1, "tukey")
    with pytest.raises(ValueError, match="invalid drift model="):
        D.state_dim("jerk")


def test_random_walk_builtin_vs_custom() -> None:
    dt, q = 0.01, 0.05
    fb = D.random_walk_factor(0, 1, dt, q)
    fc = D.drift_custom_factor(0, 1, dt, "random_walk", q)
    fr = D.random_walk_factor_rot2(0, 1, dt, q)
    v = _values([0.3], [0.31])
    vr = gtsam.Values()
    vr.insert(0, gtsam.Rot2(0.3))
    vr.insert(1, gtsam.Rot2(0.31))
    assert fb.error(v) == pytest.approx(0.5 * 0.01**2 / (q**2 * dt), rel=1e-12)
    assert fc.error(v) == pytest.approx(fb.error(v), rel=1e-12)
    assert fr.error(vr) == pytest.approx(fb.error(v), rel=1e-9)
    np.testing.assert_allclose(fb.linearize(v).augmentedJacobian(), fc.linearize(v).augmentedJacobian(), atol=1e-12)
    for key in (0, 1):
        np.testing.assert_allclose(_num_jac(fc, v, key, 1), fb.linearize(v).jacobian()[0][:, key:key + 1] * q *
                                   math.sqrt(dt), atol=1e-8)


def test_constant_velocity_builtin_vs_custom(rng: np.random.Generator) -> None:
    dt, qd, qr = 0.02, 0.05, 0.003
    fb = D.constant_velocity_factor(0, 1, dt, qd, qr)
    fc = D.drift_custom_factor(0, 1, dt, "constant_velocity", qd, qr)
    F, Qm = D.process_model(np.array([dt]), "constant_velocity", qd, qr)
    for _ in range(5):
        x0, x1 = rng.normal(size=2), rng.normal(size=2)
        v = _values(x0, x1)
        e = x1 - F[0] @ x0
        assert fc.error(v) == pytest.approx(0.5 * e @ np.linalg.solve(Qm[0], e), rel=1e-10)
        assert fb.error(v) == pytest.approx(fc.error(v), rel=1e-10)
        Ab = fb.linearize(v).augmentedJacobian()
        Ac = fc.linearize(v).augmentedJacobian()
        # equal up to an orthogonal transformation of the rows (different whitening): compare normal equations
        np.testing.assert_allclose(Ab.T @ Ab, Ac.T @ Ac, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(_num_jac(fc, v, 0, 2), -F[0], atol=1e-8)
        np.testing.assert_allclose(_num_jac(fc, v, 1, 2), np.eye(2), atol=1e-8)
    # the increment-form JacobianFactor at a point reproduces the linearisation
    jf = D.constant_velocity_jacobian_factor(0, 1, dt, qd, qr, x0, x1)
    np.testing.assert_allclose(jf.augmentedJacobian(), fb.linearize(v).augmentedJacobian(), atol=1e-9)


def test_process_model_random_walk_and_cv() -> None:
    F, Qm = D.process_model(np.array([0.5]), "random_walk", 0.2)
    assert F[0, 0, 0] == 1.0 and Qm[0, 0, 0] == pytest.approx(0.04 * 0.5)
    F, Qm = D.process_model(np.array([2.0]), "constant_velocity", 0.0, 0.1)
    np.testing.assert_allclose(Qm[0], 0.01 * np.array([[8 / 3, 2.0], [2.0, 2.0]]))
    np.testing.assert_allclose(F[0], [[1, 2], [0, 1]])


def test_state_prior() -> None:
    f = D.state_prior_factor(0, [0.1, 0.0], [0.5, 0.02])
    assert f.error(_values([0.6, 0.02])) == pytest.approx(0.5 * (1.0 + 1.0))
