"""The compiled gyroscope axis fit against its scipy reference, and the compiled kernels against numpy/FFT."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import sim
from estimators import axes as A
from estimators import axes_kernels as K
from estimators.axes import estimate_hinge_axes
from eval import rig
from eval.axes import random_mounting, remount
from imujoint import io
from imujoint import quat as Q
from sim.imu import IDEAL

DATA = Path(__file__).resolve().parent / "data"


def _remounted(seed, ideal=False, duration=10.0):
    rec = sim.simulate(seed=seed, orientation=None, disturbance=None, duration=duration, warmup=0.0,
                       motion=sim.MotionParams(jitter=0.3), imu=IDEAL if ideal else None)
    return remount(rec, *random_mounting(seed)).replace(axis1=None, axis2=None)


def _assert_same_fit(rec, ideal=False):
    c1, c2, ci = estimate_hinge_axes(rec, "gyro")
    r1, r2, ri = estimate_hinge_axes(rec, "gyro", solver="reference")
    assert ci["params"]["solver"] == "compiled" and ri["params"]["solver"] == "reference"
    # measured at most 4e-10 rad (simulation) and 3e-11 rad (rig) between the two; bound 1e-6 rad
    assert math.radians(A.angle_between_deg(c1, r1)) < 1e-6
    assert math.radians(A.angle_between_deg(c2, r2)) < 1e-6
    assert ci["sign_source"] == ri["sign_source"] and ci["minima"] == ri["minima"]
    assert ci["warnings"] == ri["warnings"]
    if not ideal:  # noise-free data: every threshold fits to rounding, the choice among them is arbitrary
        assert ci["huber_k"] == ri["huber_k"] and ci["correlation_lags"] == ri["correlation_lags"]
        # measured relative difference at most 6e-8 (simulation), 1e-9 (rig); bound 1e-6
        np.testing.assert_allclose(ci["uncertainty_deg"], ri["uncertainty_deg"], rtol=1e-6)
        np.testing.assert_allclose(ci["residual_rms"], ri["residual_rms"], rtol=1e-6)
        np.testing.assert_allclose(ci["excitation"], ri["excitation"], rtol=1e-6)
    return ci, ri


@pytest.mark.parametrize("seed,ideal", [(0, False), (1, False), (2, True)])
def test_compiled_fit_equals_the_scipy_reference_in_simulation(seed, ideal):
    ci, ri = _assert_same_fit(_remounted(seed, ideal=ideal), ideal)
    assert ci["nfev"] < ri["nfev"]  # the screened starts: measured 114-144 against 203-356


def test_compiled_fit_equals_the_reference_with_dropouts_and_on_the_bundled_trial():
    rec = _remounted(3)
    g1 = np.array(rec.gyr1)
    g1[100:160] = np.nan
    _assert_same_fit(rec.replace(gyr1=g1))
    _assert_same_fit(io.load(DATA / "data_1D_01.mat"))


def test_compiled_fit_equals_the_reference_on_the_rig_trials(shared):
    paths = rig.trial_paths(shared)
    if not paths:
        pytest.skip(f"no data_1D_*.mat trials in {rig.rig_dir(shared)}")
    for p in paths:
        _assert_same_fit(io.load(p))


def test_invalid_solver():
    with pytest.raises(ValueError, match='invalid solver="scipy" .valid: compiled, reference'):
        estimate_hinge_axes(_remounted(0, duration=2.0), solver="scipy")


def _rates(n=400, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)), rng.normal(size=(n, 3))


def test_residual_jacobian_against_numerical_derivatives():
    w1, w2 = _rates()
    ch = A._Chart(A._unit([0.3, -0.8, 0.5]), A._unit([-0.1, 0.2, 0.97]))
    x = np.array([0.05, -0.02, 0.03, 0.01])  # away from the chart's base: D1, D2 are not the tangent bases
    J = ch.jac(x, w1, w2)
    eps = 1e-6
    num = np.column_stack([(ch.fun(x + eps * e, w1, w2) - ch.fun(x - eps * e, w1, w2)) / (2 * eps)
                           for e in np.eye(4)])
    # central differences: error O(eps^2) ~ 1e-11 plus rounding 1e-10; bound 1e-7
    np.testing.assert_allclose(J, num, atol=1e-7)
    # the residual itself against the plain cross-product formula
    j1, j2 = ch.axes(x)
    ref = np.linalg.norm(np.cross(j1, w1), axis=1) - np.linalg.norm(np.cross(j2, w2), axis=1)
    np.testing.assert_allclose(ch.fun(x, w1, w2), ref, atol=1e-14)


@pytest.mark.parametrize("b", [[0.0, 0.0, 1.0], [0.6, 0.0, 0.8], [1.0, 1.0, 1.0], [-0.2, 0.9, -0.3]])
def test_tangent_basis_is_orthonormal_and_right_handed(b):
    u = A._unit(b)
    T = A._tangent(u)
    np.testing.assert_allclose(T.T @ T, np.eye(2), atol=1e-15)
    np.testing.assert_allclose(u @ T, 0.0, atol=1e-15)
    np.testing.assert_allclose(np.cross(T[:, 0], T[:, 1]), u, atol=1e-15)
    ref = np.eye(3)[int(np.argmin(np.abs(u)))]  # the first column's construction, in numpy
    e1 = np.cross(u, ref)
    np.testing.assert_allclose(T[:, 0], e1 / np.linalg.norm(e1), atol=1e-15)


def test_lag_sums_equal_the_fft_reference():
    rng = np.random.default_rng(1)
    for n, m in ((10, 3), (1000, 1), (1000, 30), (5000, 200)):
        s = np.cumsum(rng.normal(size=(n, 4)), axis=0) * 0.1 + rng.normal(size=(n, 4))
        ref = A._bartlett_cross(s, m, "reference")
        # measured relative 1e-15-1e-13 (running sums); bound 1e-10
        np.testing.assert_allclose(A._bartlett_cross(s, m, "compiled"), ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    for n, rho in ((3, 0.0), (2000, 0.0), (2000, 0.9), (2000, 0.995), (40000, 0.9995)):
        e = rng.normal(size=n)
        x = np.empty(n)
        x[0] = e[0]
        for k in range(1, n):
            x[k] = rho * x[k - 1] + e[k]
        assert A._bartlett_lags(x, "compiled") == A._bartlett_lags(x, "reference")
    j1, j2, w1, w2 = _hinge_rates(rng, 500)
    for fs in (0.05, math.inf):
        c, ref = A._covariance(j1, j2, w1, w2, fs, "compiled"), A._covariance(j1, j2, w1, w2, fs, "reference")
        for a, b in zip(c[:2] + c[3:], ref[:2] + ref[3:]):  # covariance, information, residuals, J^T J
            # the reference's chart renormalises the axes (an ulp): measured 1e-15 relative, 1e-13 of the largest
            # residual; bounds 1e-12, 1e-12
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())
        assert c[2] == ref[2]
        assert np.array_equal(c[3], A._residual(j1, j2, w1, w2))  # the residuals the fit's Huber scale reuses
    # beyond the directly searched lags the kernel hands over (-1) to the FFT search
    assert K.lag_correlation_length(x, 5) == -1
    assert K.lag_correlation_length(np.ones(50), 5) == 0


def _hinge_rates(rng, n):
    """Near-optimal axes and the rates of a noisy hinge with outliers: ``w2 = R w1 + rate j2`` (``j1 = R^T j2``)."""
    j1, j2 = A._unit([0.2, 0.9, -0.3]), A._unit([0.0, 1.0, 0.1])
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    j1 = R.T @ j2
    w1 = rng.normal(size=(n, 3))
    w2 = w1 @ R.T + rng.normal(size=(n, 1)) * j2 + 0.01 * rng.standard_t(3, size=(n, 3))
    return A._unit(j1 + 1e-3 * rng.normal(size=3)), A._unit(j2 + 1e-3 * rng.normal(size=3)), w1, w2


def test_fit_kernels_against_numpy():
    """The compiled sums of the covariance, the sign tests and the diagnostics against their numpy formulas."""
    rng = np.random.default_rng(5)
    j1, j2, w1, w2 = _hinge_rates(rng, 2000)
    T1, T2 = K.tangent(j1), K.tangent(j2)
    # the Jacobian rows in the tangent charts: residual_rows with D = T gives chart_row's, bitwise
    r, J = K.residual_rows(j1, j2, T1, T2, w1, w2, True)
    for fs in (0.02, math.inf):
        rr, psi, sc, H, S0, G = K.sandwich_rows(j1, j2, w1, w2, fs)
        assert np.array_equal(rr, r) and np.array_equal(psi, np.clip(r, -fs, fs))
        assert np.array_equal(sc, J * psi[:, None])
        inl = np.abs(r) <= fs
        for a, b in ((H, J[inl].T @ J[inl]), (S0, sc.T @ sc), (G, J.T @ J)):
            # the summation order only: measured 3e-15 of the largest entry, bound 1e-13
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13 * np.abs(b).max())
        Hn, g = np.empty((4, 4)), np.empty(4)
        cost = K._normal_equations(j1, j2, T1, T2, w1, w2, fs, Hn, g)
        rho = np.where(inl, 0.5 * r**2, fs * np.abs(r) - 0.5 * fs**2) if math.isfinite(fs) else 0.5 * r**2
        np.testing.assert_allclose(cost, rho.sum(), rtol=1e-13)  # measured 2e-16 (H: equal), bounds 1e-13, 1e-12
        np.testing.assert_allclose(Hn, H, rtol=1e-13, atol=1e-13 * np.abs(H).max())
        np.testing.assert_allclose(g, J.T @ psi, rtol=1e-12, atol=1e-13 * np.abs(J.T @ psi).max())
    # the chord rates against numpy's sinc: measured bitwise equal (libm sin both), bound 1 ulp
    w, dts = np.vstack([w1, np.zeros((1, 3))]) * 10.0, np.full(2001, 0.01)
    ref = w * np.sinc(0.5 * np.linalg.norm(w, axis=1) * dts / np.pi)[:, None]
    np.testing.assert_allclose(K.chord_rates(w, dts), ref, rtol=2.3e-16, atol=0)
    m1, m2, mj, mp = K.rate_statistics(j1, j2, w1, w2)
    np.testing.assert_allclose([m1, m2, mj, mp], [np.mean(np.sum(w1**2, 1)), np.mean(np.sum(w2**2, 1)),
                                                  np.mean((w2 @ j2 - w1 @ j1) ** 2),
                                                  np.mean(np.sum(np.cross(j1, w1) ** 2, 1))], rtol=1e-13)  # 9e-16
    # the rate-phase test: the mismatches of both signs against the complex-number formulas
    dt = np.full(1999, 0.01)
    pair = rng.random(1999) > 0.1

    def z(j, w):
        T = K.tangent(j)
        p = w - np.outer(w @ j, j)
        return (p @ T[:, 0]) + 1j * (p @ T[:, 1])

    z1, z2 = z(j1, w1), z(j2, w2)
    big = (np.abs(z1) > max(0.05, 0.1 * np.sqrt(np.mean(np.abs(z1) ** 2)))) & (
        np.abs(z2) > max(0.05, 0.1 * np.sqrt(np.mean(np.abs(z2) ** 2))))
    use = pair & big[1:] & big[:-1]
    e_plus, e_minus, n = K.phase_mismatches(j1, j2, w1, w2, dt, pair)
    assert n == use.sum() > 1000
    for s, e in ((1.0, e_plus), (-1.0, e_minus)):
        ph = (z2 if s > 0 else np.conj(z2)) * np.conj(z1)
        rate = s * (w2 @ j2) - (w1 @ j1)
        ref = np.abs(Q.wrap_to_pi(np.angle(ph[1:] * np.conj(ph[:-1])) + 0.5 * (rate[1:] + rate[:-1]) * dt))[use]
        # libm atan2 against numpy's angle: measured 9e-16 rad, bound 1e-12
        np.testing.assert_allclose(e, ref, rtol=0, atol=1e-12)
    # the accelerometer sums and the vertical-axis count
    a1, a2 = rng.normal(size=(2000, 3)) + [0, 0, 9.8], rng.normal(size=(2000, 3)) + [0, 9.8, 0]
    ok = rng.random(2000) > 0.2
    x, y = a1[ok] @ j1, a2[ok] @ j2
    # measured 2e-16 relative, bound 1e-13
    np.testing.assert_allclose(K.axis_gravity_statistics(a1, a2, j1, j2, ok), [x @ x, y @ y, x @ y], rtol=1e-13)
    zaxis = A._unit([0.05, 0.1, 1.0])
    for k in (1, 10, 101):
        cs = np.cumsum(np.vstack([np.zeros((1, 3)), a1]), axis=0)
        lo = np.clip(np.arange(2000) - k // 2, 0, 2000)
        hi = np.clip(np.arange(2000) + k // 2 + 1, 0, 2000)
        m = (cs[hi] - cs[lo]) / (hi - lo)[:, None]
        c = np.abs(A._unit(m) @ zaxis)
        for lim in (0.99, 0.999, 0.9999):
            assert K.vertical_count(a1, zaxis, k, lim) == np.count_nonzero(c > lim)


def test_compiled_huber_solve_reaches_the_reference_minimum_with_outliers():
    rng = np.random.default_rng(2)
    j1, j2 = A._unit([0.2, 0.9, -0.3]), A._unit([0.0, 1.0, 0.1])
    # rates of a hinge: w2 = R w1 + rate j2 with a random mounting R (j1 = R^T j2)
    w1 = rng.normal(size=(1500, 3))
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    j1 = R.T @ j2
    w2 = w1 @ R.T + rng.normal(size=(1500, 1)) * j2 + 0.01 * rng.normal(size=(1500, 3))
    w2[::50] += rng.normal(size=(30, 3))  # 2 % gross outliers
    a1, a2 = A._unit(j1 + [0.05, -0.03, 0.02]), A._unit(j2 + [-0.04, 0.0, 0.05])
    for fs in (None, 0.01, 0.03):
        c1, c2, kc = A._solve(a1, a2, w1, w2, fs, "compiled")
        r1, r2, kr = A._solve(a1, a2, w1, w2, fs, "reference")
        # measured at most 2e-10 rad; bound 1e-8 rad
        assert math.radians(A.angle_between_deg(c1, r1)) < 1e-8
        assert math.radians(A.angle_between_deg(c2, r2)) < 1e-8
        assert kc <= kr + 5  # measured 11-18 against 12-19 evaluations
    # Huber near the truth despite the outliers: measured 0.036 / 0.014 deg (plain least squares 0.84 deg); bound 0.2
    assert A.angle_between_deg(c1, j1) < 0.2 and A.angle_between_deg(c2, j2) < 0.2


def test_an_unidentifiable_axis_may_differ_but_the_identifiable_one_agrees():
    """Sensor 1 at rest: its axis lies in a flat valley of the cost (uncertainty inf, a warning), so the two solvers
    may stop at different points of it; sensor 2's axis is determined and agrees."""
    rec = sim.simulate(seed=5, orientation=None, disturbance=None, duration=22.0, warmup=0.0,
                       motion=sim.MotionParams(rotation_scale=0.0, jitter=0.3))
    rec = remount(rec, *random_mounting(5)).replace(axis1=None, axis2=None)
    c1, c2, ci = estimate_hinge_axes(rec)
    r1, r2, ri = estimate_hinge_axes(rec, solver="reference")
    assert ci["uncertainty_deg"][0] == math.inf and ri["uncertainty_deg"][0] == math.inf
    assert any("sensor 1 is at rest" in w for w in ci["warnings"])
    # seeds 0-9: axis2 agrees to at most 8e-5 rad (this seed, axis1 then 2.7 deg apart); bound 1e-3 rad
    assert math.radians(A.angle_between_deg(c2, r2)) < 1e-3


def _principal_axes_numpy(q1, q2, min_rotation):
    """The orientation-based principal-axis fit written the plain numpy way (the reference of the compiled sums)."""
    import math

    from imujoint import quat as Q

    ok = np.isfinite(q1).all(axis=1) & np.isfinite(q2).all(axis=1)
    qrel = Q.mul(Q.conj(q1[ok]), q2[ok])
    qm = np.linalg.eigh(qrel.T @ qrel)[1][:, -1]
    rv = Q.to_rotvec(Q.mul(qrel, Q.conj(qm)))
    big = np.linalg.norm(rv, axis=1) > min_rotation
    m = int(big.sum())
    _, s, vt = np.linalg.svd(rv[big], full_matrices=False)
    j1 = vt[0]
    lam = s**2 / m
    var1 = sum(lam[0] * lam[k] / (m * (lam[0] - lam[k]) ** 2) for k in (1, 2) if lam[0] > lam[k])
    d2 = Q.rotate(Q.conj(qrel), j1)
    j2 = np.mean(d2, axis=0)
    j2 /= np.linalg.norm(j2)
    spread = float(np.mean(np.sum(np.cross(d2, j2) ** 2, axis=1)))
    return j1, j2, m, (math.sqrt(var1), math.sqrt(var1 + spread / ok.sum()))


def test_principal_axes_compiled_sums_equal_the_numpy_fit() -> None:
    """The compiled one-pass sums of the orientation-based fit give the plain numpy fit's axes, sample count and
    uncertainties (rounding: the sums' order and eigh of the 3 x 3 scatter in place of an SVD of the rows)."""
    from estimators.axes import _principal_axes
    from sim.scenario import simulate

    rec = simulate("knee", disturbance=None, orientation="vqf6d", seed=2, duration=12.0)
    q1, q2 = np.array(rec.quat1), np.array(rec.quat2)
    q2[100:140] = np.nan  # a dropout
    ref = _principal_axes_numpy(q1, q2, 0.3)
    got = _principal_axes(q1, q2, 0.3)
    s = 1.0 if got[0] @ ref[0] >= 0 else -1.0  # the principal direction's sign is arbitrary
    np.testing.assert_allclose(s * got[0], ref[0], atol=1e-12)
    np.testing.assert_allclose(s * got[1], ref[1], atol=1e-12)
    assert got[2] == ref[2]
    np.testing.assert_allclose(got[3], ref[3], rtol=1e-8)


def test_the_reported_quality_is_that_of_the_returned_signed_axes():
    """The covariance of the chosen fit, carried into the charts of the returned (signed) axes, against the
    covariance computed afresh there."""
    rec = io.load(DATA / "data_1D_01.mat")
    for flip in (False, True):  # flipping sensor 2's frame turns axis2 over relative to the fit
        g2 = -rec.gyr2 if flip else rec.gyr2
        j1, j2, info = A.gyro_hinge_axes(rec.t, rec.gyr1, g2)
        ok = np.isfinite(rec.gyr1).all(axis=1) & np.isfinite(g2).all(axis=1)
        dt = np.diff(rec.t, prepend=rec.t[0] - np.median(np.diff(rec.t)))
        w1, w2 = A._chord(rec.gyr1[ok], dt[ok]), A._chord(g2[ok], dt[ok])
        cov, H, lags, r, G = A._covariance(j1, j2, w1, w2, info["huber_scale"])
        # measured 1e-14 of the largest entry (the pseudo-inverse of the turned matrix rounds apart); bound 1e-10
        np.testing.assert_allclose(info["covariance"], cov, rtol=0, atol=1e-10 * np.abs(cov).max())
        assert info["correlation_lags"] == lags
        np.testing.assert_allclose(info["residual_rms"], np.sqrt(np.mean(r**2)), rtol=1e-14)
        np.testing.assert_allclose(info["excitation"], np.sqrt(np.linalg.eigvalsh(G / r.size)[0]), rtol=1e-10)
