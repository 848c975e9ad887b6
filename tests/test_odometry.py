"""Gyroscope odometry of the heading offset and the inclination weighting."""

import numpy as np
import pytest

import sim
from estimators import FixedLagSmoother, HeadingFilter, HeadingSmoother
from eval.metrics import rmse_deg
from factors.odometry import heading_increments, odometry_offset, tilt_scale
from imujoint import InputError
from imujoint import quat as Q


def _integrated(n=200, rate=100.0, seed=0):
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((n, 3))
    q = [Q.random((), rng)]
    for k in range(1, n):
        q.append(Q.mul(q[-1], Q.from_rotvec(w[k] / rate)))
    return np.arange(n) / rate, np.array(q), w


def test_pure_gyro_integration_has_zero_increments():
    t, q, w = _integrated()
    np.testing.assert_allclose(heading_increments(q, w, t), 0.0, atol=1e-14)


def test_earth_heading_correction_is_measured_exactly():
    t, q, w = _integrated()
    c = np.linspace(-0.02, 0.03, q.shape[0])  # a heading correction per step, rad
    qc = Q.mul(Q.rot_z(np.cumsum(c)), q)      # earth-frame heading corrections accumulate
    u = heading_increments(qc, w, t)
    np.testing.assert_allclose(u, c[1:], atol=1e-12)
    # a tilt correction (about a horizontal earth axis) does not count as heading
    qt = Q.mul(Q.from_axis_angle([1.0, 0, 0], np.full(q.shape[0], 0.1)), q)
    assert np.abs(heading_increments(qt, w, t)[1:]).max() < 1e-12


def test_bias_estimates_are_subtracted():
    t, q, w = _integrated(n=60)
    b = np.tile([0.01, -0.02, 0.03], (60, 1))
    # the orientations integrated w - b: with b given, the odometry sees no heading correction
    qb = [q[0]]
    for k in range(1, 60):
        qb.append(Q.mul(qb[-1], Q.from_rotvec((w[k] - b[k]) / 100.0)))
    qb = np.array(qb)
    np.testing.assert_allclose(odometry_offset(qb, w, qb, w, t, b, b), 0.0, atol=1e-13)
    assert np.abs(heading_increments(qb, w, t)).max() > 1e-5  # without it, the bias shows as corrections


def test_offset_path_and_dropouts():
    t, q, w = _integrated(n=50)
    q2 = Q.mul(Q.rot_z(0.01 * np.arange(50)), q)
    U = odometry_offset(q, w, q2, w, t)
    np.testing.assert_allclose(U, 0.01 * np.arange(50), atol=1e-12)
    q2n = np.array(q2)
    q2n[10] = np.nan
    Un = odometry_offset(q, w, q2n, w, t)
    assert np.isfinite(Un).all()
    np.testing.assert_allclose(np.diff(Un)[[9, 10]], 0.0)  # intervals touching the dropout add nothing


def test_tilt_scale_hand_computed():
    np.testing.assert_allclose(tilt_scale([0.0, 1.0, 0.6], [0.0, 0.0, 0.8], 0.1, 0.2),
                               [1.0, 1 / np.sqrt(5.0), 1 / np.sqrt(5.0)], rtol=1e-15)


@pytest.fixture(scope="module")
def disturbed():
    return [sim.simulate(disturbance="recorded", seed=s) for s in range(3)]


def test_odometry_lets_the_smoother_follow_a_fast_disturbance(disturbed):
    off = np.mean([rmse_deg(HeadingSmoother(gyro_odometry="off").run(r).delta, r.truth.delta) for r in disturbed])
    on = np.mean([rmse_deg(HeadingSmoother(gyro_odometry="on").run(r).delta, r.truth.delta) for r in disturbed])
    flt = np.mean([rmse_deg(HeadingFilter().run(r).delta, r.truth.delta) for r in disturbed])
    assert on < 0.6 * off and on < 0.5 * flt


def test_fixed_lag_with_odometry_step_equals_run_and_covers_batch(disturbed):
    rec = disturbed[0].slice(0, 400)
    fl = FixedLagSmoother(lag=0.3, tilt_sigma=0.1)
    est = fl.run(rec)
    assert np.abs(est.info["odometry"]).max() > 0.01
    fl.reset(rec.axis1, rec.axis2)
    assert rec.bias1 is not None  # the orientation stage's bias estimates: odometry integrates gyr - bias
    w1, w2 = rec.gyr1 - rec.bias1, rec.gyr2 - rec.bias2
    steps = [fl.step(t, a, b, g1, g2) for t, a, b, g1, g2 in zip(rec.t, rec.quat1, rec.quat2, w1, w2)]
    d = np.concatenate([s.final_delta for s in steps] + [fl.window()["delta"]])
    np.testing.assert_array_equal(d, est.delta)
    np.testing.assert_array_equal([s.delta for s in steps], est.info["delta_newest"])
    full = FixedLagSmoother(lag=1e6, tilt_sigma=0.1).run(rec)
    batch = HeadingSmoother(tilt_sigma=0.1).run(rec)
    np.testing.assert_allclose(full.delta, batch.delta, atol=1e-9)


def test_odometry_on_without_gyroscopes_is_an_error(disturbed):
    rec = disturbed[0].replace(gyr1=None)
    with pytest.raises(InputError, match=r'HeadingSmoother\(gyro_odometry="on"\) needs Recording fields gyr1'):
        HeadingSmoother(gyro_odometry="on").run(rec)
    with pytest.raises(ValueError, match=r'invalid gyro_odometry="yes" \(valid: auto, on, off\)'):
        HeadingSmoother(gyro_odometry="yes")
    fl = FixedLagSmoother(gyro_odometry="on")
    fl.reset(rec.axis1, rec.axis2)
    with pytest.raises(InputError, match="expected gyr1 and gyr2"):
        fl.step(0.0, rec.quat1[0], rec.quat2[0])
