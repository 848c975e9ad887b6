"""Raw-IMU and joint factors: every Jacobian against central differences; gtsam's AHRSFactor residual."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from factors import imu as F
from factors import joint as JF
from factors import so3

EPS = 1e-6


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(3)


def _rot(rng: np.random.Generator, n: int) -> np.ndarray:
    return so3.exp_rows(rng.normal(size=(n, 3)))


def _num(fun, R: np.ndarray) -> np.ndarray:
    """d fun(R Exp(d)) / d d at 0, central differences, (m, 3)."""
    cols = []
    for a in range(3):
        e = np.zeros(3)
        e[a] = EPS
        cols.append((fun(R @ so3.exp(e)) - fun(R @ so3.exp(-e))) / (2 * EPS))
    return np.stack(cols, axis=1)


def test_so3_exp_log_jacobians(rng: np.random.Generator) -> None:
    for p in [0.8 * rng.normal(size=3), 1e-9 * rng.normal(size=3), np.array([0.0, 0.0, 3.1])]:
        np.testing.assert_allclose(so3.log(so3.exp(p)), p, atol=1e-9)
        d = 1e-6 * rng.normal(size=3)
        np.testing.assert_allclose(so3.exp(p + d), so3.exp(p) @ so3.exp(so3.jr(p) @ d), atol=1e-11)
        np.testing.assert_allclose(so3.log(so3.exp(p) @ so3.exp(d)), p + so3.jr_inv(p) @ d, atol=1e-11)
        np.testing.assert_allclose(so3.jr_inv(p) @ so3.jr(p), np.eye(3), atol=1e-9)
        E, J = so3.exp_jr(p)
        np.testing.assert_allclose(E, so3.exp(p), atol=1e-14)
        np.testing.assert_allclose(J, so3.jr(p), atol=1e-14)
    R = np.asarray(gtsam.Rot3.Expmap(np.array([0.0, 3.14159, 0.0])).matrix())
    np.testing.assert_allclose(so3.exp(so3.log(R)), R, atol=1e-9)


def test_gyro_rows_jacobians(rng: np.random.Generator) -> None:
    n = 4
    gyr = rng.normal(size=(n * 6, 3))
    dt = np.full(gyr.shape[0], 0.02)
    b = 0.05 * rng.normal(size=3)
    Ra, Rb = _rot(rng, 1), _rot(rng, 1)
    D, J, var = F.segment(gyr[:6], dt[:6], b, 1e-4, 0.0)
    np.testing.assert_allclose(var, 1e-4 * 0.1)
    s = np.array([7.0])
    r, Ja, Jb, Jp = F.gyro_rows(Ra, Rb, D[None], J[None], s)
    np.testing.assert_allclose(Ja[0], _num(lambda X: F.gyro_rows(X[None], Rb, D[None], J[None], s)[0][0], Ra[0]),
                               atol=1e-6)
    np.testing.assert_allclose(Jb[0], _num(lambda X: F.gyro_rows(Ra, X[None], D[None], J[None], s)[0][0], Rb[0]),
                               atol=1e-6)
    # bias: the preintegration redone at b + d (exact), against the analytic chain
    cols = []
    for a in range(3):
        e = np.zeros(3)
        e[a] = EPS
        rp = F.gyro_rows(Ra, Rb, *[x[None] for x in F.segment(gyr[:6], dt[:6], b + e, 1e-4, 0.0)[:2]], s)[0][0]
        rm = F.gyro_rows(Ra, Rb, *[x[None] for x in F.segment(gyr[:6], dt[:6], b - e, 1e-4, 0.0)[:2]], s)[0][0]
        cols.append((rp - rm) / (2 * EPS))
    np.testing.assert_allclose(Jp[0], np.stack(cols, 1), atol=1e-6)


def test_gyro_residual_is_gtsam_ahrs_factor(rng: np.random.Generator) -> None:
    gyr = rng.normal(size=(11, 3))
    dt = np.full(11, 0.01)
    b = 0.02 * rng.normal(size=3)
    params = gtsam.PreintegratedRotationParams()
    params.setGyroscopeCovariance(np.eye(3) * 1e-4)
    pim = gtsam.PreintegratedAhrsMeasurements(params, b)
    for i in range(1, 11):
        pim.integrateMeasurement(gyr[i], dt[i])
    Ra, Rb = gtsam.Rot3.Expmap(rng.normal(size=3)), gtsam.Rot3.Expmap(rng.normal(size=3))
    fac = gtsam.AHRSFactor(0, 1, 2, pim)
    v = gtsam.Values()
    v.insert(0, Ra)
    v.insert(1, Rb)
    v.insert(2, b)
    D, J, _ = F.segment(gyr, dt, b, 0.0, 0.0)
    r = F.gyro_rows(Ra.matrix()[None], Rb.matrix()[None], D[None], J[None], np.ones(1))[0][0]
    np.testing.assert_allclose(fac.unwhitenedError(v), -r, atol=1e-10)  # gtsam: Log(Rb^T Ra D) = -Log(D^T Ra^T Rb)
    np.testing.assert_allclose(np.asarray(pim.deltaRij().matrix()), D, atol=1e-12)


def test_gravity_and_attach_jacobians(rng: np.random.Generator) -> None:
    gyr = rng.normal(size=(5, 3))
    dt = np.full(5, 0.02)
    b = 0.05 * rng.normal(size=3)
    Rk = _rot(rng, 1)[0]
    f = rng.normal(size=3) * 9.0
    s = np.array([3.0])

    def res(Rk_: np.ndarray, b_: np.ndarray) -> np.ndarray:
        D, _, _ = F.segment(gyr, dt, b_, 0.0, 0.0)
        return F.gravity_rows((Rk_ @ D)[None], f[None], s)[0][0]

    D, J, _ = F.segment(gyr, dt, b, 0.0, 0.0)
    r, JR = F.gravity_rows((Rk @ D)[None], f[None], s)
    np.testing.assert_allclose(JR[0], _num(lambda X: F.gravity_rows(X[None], f[None], s)[0][0], Rk @ D), atol=1e-7)
    Jk, Jp = F.attach(JR, D[None], J[None])
    np.testing.assert_allclose(Jk[0], _num(lambda X: res(X, b), Rk), atol=1e-7)
    cols = [(res(Rk, b + e) - res(Rk, b - e)) / (2 * EPS) for e in EPS * np.eye(3)]
    np.testing.assert_allclose(Jp[0], np.stack(cols, 1), atol=1e-6)
    # a gravity residual is zero for the sensor at rest in its true orientation
    np.testing.assert_allclose(F.gravity_rows(Rk[None], (Rk.T @ [0, 0, 9.81])[None], s)[0], 0.0, atol=1e-12)


def test_agreement_jacobians_and_custom_factor(rng: np.random.Generator) -> None:
    R1, R2 = _rot(rng, 1), _rot(rng, 1)
    u, v = rng.normal(size=(1, 3)), rng.normal(size=(1, 3))
    s = np.array([2.0])
    r, J1, J2 = JF.agreement_rows(R1, u, R2, v, s)
    np.testing.assert_allclose(J1[0], _num(lambda X: JF.agreement_rows(X[None], u, R2, v, s)[0][0], R1[0]), atol=1e-7)
    np.testing.assert_allclose(J2[0], _num(lambda X: JF.agreement_rows(R1, u, X[None], v, s)[0][0], R2[0]), atol=1e-7)
    # the gtsam wrapper: same residual, Jacobians against gtsam's numerical derivative of it
    seg1 = (rng.normal(size=(4, 3)), np.full(4, 0.01))
    seg2 = (rng.normal(size=(4, 3)), np.full(4, 0.01))
    fac = JF.agreement_custom_factor(0, 1, 2, 3, seg1, seg2, u[0], v[0], 0.5, gtsam.noiseModel.Unit.Create(3))
    vals = gtsam.Values()
    vals.insert(0, gtsam.Rot3(R1[0]))
    vals.insert(1, gtsam.Rot3(R2[0]))
    vals.insert(2, 0.1 * rng.normal(size=3))
    vals.insert(3, 0.1 * rng.normal(size=3))
    lin = fac.linearize(vals)
    A = lin.jacobian()[0]
    num = []
    for key, dim in ((0, 3), (1, 3), (2, 3), (3, 3)):
        for a in range(dim):
            e = np.zeros(dim)
            e[a] = EPS
            vp, vm = gtsam.Values(vals), gtsam.Values(vals)
            if key < 2:
                vp.update(key, vals.atRot3(key).retract(e))
                vm.update(key, vals.atRot3(key).retract(-e))
            else:
                vp.update(key, vals.atVector(key) + e)
                vm.update(key, vals.atVector(key) - e)
            num.append((fac.unwhitenedError(vp) - fac.unwhitenedError(vm)) / (2 * EPS))
    np.testing.assert_allclose(A, np.stack(num, 1), atol=1e-6)


def test_residual_density_white_and_correlated(rng: np.random.Generator) -> None:
    dt = 0.01
    white = np.c_[rng.normal(size=(20000, 2)) * 0.1, np.zeros(20000)]
    dens, s, tau = JF.residual_density(white, dt)
    assert abs(s - 0.1) < 0.005  # measured 0.1003
    assert tau == pytest.approx(0.5 * dt, rel=0.2)  # white: half a sample (trapezoid), density = s sqrt(dt)
    # AR(1) with correlation time 0.5 s: tau within 20 %
    a = np.exp(-dt / 0.5)
    x = np.zeros((20000, 3))
    e = rng.normal(size=(20000, 3)) * np.sqrt(1 - a * a) * 0.1
    for i in range(1, 20000):
        x[i] = a * x[i - 1] + e[i]
    x[:, 2] = 0.0
    _, _, tau = JF.residual_density(x, dt)
    assert 0.35 < tau < 0.65  # measured 0.47
