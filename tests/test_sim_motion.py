"""Motion and IMU kinematics of the simulation: exact derivatives, gyro integration, hinge DOF."""

from __future__ import annotations

import math

import numpy as np
import pytest

import sim
from imujoint import quat as Q
from sim.imu import IDEAL
from sim.motion import FINGER, KNEE, make_motion, point_kinematics
from sim.scenario import NOMINAL_AXIS, NOMINAL_MOUNT


@pytest.fixture(scope="module")
def ideal_rec():
    return sim.simulate("finger", None, seed=3, orientation=None, imu=IDEAL)


def test_angular_rate_and_acceleration_match_finite_differences():
    t0 = np.array([-7.3, 1.1, 8.45, 17.9])
    h = 1e-4
    ms = [make_motion(t0 + k * h, KNEE) for k in (-1, 0, 1)]
    for seg, lever in (("seg1", "lever1"), ("seg2", "lever2")):
        s = [getattr(m, seg) for m in ms]
        w_fd = Q.to_rotvec(Q.mul(s[2].quat, Q.conj(s[0].quat))) / (2 * h)
        np.testing.assert_allclose(s[1].omega, w_fd, atol=1e-6)
        np.testing.assert_allclose(s[1].omega_dot, (s[2].omega - s[0].omega) / (2 * h), atol=1e-5)
        p = [point_kinematics(x, m.joint_pos, m.joint_acc, getattr(m, lever)) for x, m in zip(s, ms)]
        acc_fd = (p[2][0] - 2 * p[1][0] + p[0][0]) / h**2
        np.testing.assert_allclose(p[1][1], acc_fd, atol=1e-5)


def test_gyro_integrates_to_true_orientation(ideal_rec):
    rec = ideal_rec
    ts = 1.0 / rec.rate
    for gyr, qt in ((rec.gyr1, rec.truth.quat1), (rec.gyr2, rec.truth.quat2)):
        # strapdown integration as in vqf: q_k = q_{k-1} exp(gyr_k ts)
        dq = Q.from_rotvec(gyr[1:] * ts)
        q = qt[0]
        out = [q]
        for d in dq:
            q = Q.mul(q, d)
            out.append(q)
        err = Q.angle(Q.mul(Q.conj(np.array(out)), qt))
        assert err.max() < 1e-9


def test_gyro_sample_is_interval_mean_of_analytic_rate(ideal_rec):
    # the delta-angle convention: sample k is close to the analytic body rate at mid-interval
    rec = ideal_rec
    m = make_motion(rec.t - 0.5 / rec.rate, FINGER)
    w_mid = Q.rotate(Q.conj(Q.slerp(rec.truth.quat1[:-1], rec.truth.quat1[1:], np.full(rec.n - 1, 0.5))),
                     m.seg1.omega[1:])
    np.testing.assert_allclose(rec.gyr1[1:], w_mid, atol=2e-3)


def test_accelerometer_at_rest_is_gravity_up():
    rng = np.random.default_rng(1)
    q = np.tile(Q.random((), rng), (50, 1))  # at rest: one orientation throughout
    zeros = np.zeros((50, 3))
    s = sim.imu.measure(q, zeros, zeros, zeros, 100.0, IDEAL, rng)
    np.testing.assert_allclose(np.linalg.norm(s.acc, axis=1), 9.81, atol=1e-12)
    np.testing.assert_allclose(Q.rotate(q, s.acc), np.tile([0.0, 0.0, 9.81], (50, 1)), atol=1e-12)
    np.testing.assert_allclose(s.gyr, 0.0, atol=0.0)


def test_accelerometer_is_specific_force_with_lever_arm(ideal_rec):
    rec = ideal_rec
    t = rec.t[::200]
    h = 1e-4
    ms = [make_motion(t + k * h, FINGER) for k in (-1, 0, 1)]
    pos = [point_kinematics(m.seg2, m.joint_pos, m.joint_acc, m.lever2)[0] for m in ms]
    acc_fd = (pos[2] - 2 * pos[1] + pos[0]) / h**2
    f_earth = Q.rotate(rec.truth.quat2[::200], rec.acc2[::200])
    np.testing.assert_allclose(f_earth, acc_fd + [0.0, 0.0, 9.81], atol=1e-5)
    # the lever arm matters: the joint centre's acceleration alone is measurably different
    assert np.abs(f_earth - ms[1].joint_acc - [0.0, 0.0, 9.81]).max() > 0.05


def test_hinge_has_one_dof_without_ej(ideal_rec):
    rec = ideal_rec
    q_rel = Q.mul(Q.conj(rec.truth.quat1), rec.truth.quat2)
    # the joint axis is fixed under the relative rotation ...
    np.testing.assert_allclose(Q.rotate(q_rel, rec.axis2), np.broadcast_to(rec.axis1, (rec.n, 3)), atol=1e-9)
    # ... and the rotation angle about it is the true hinge angle
    expect = Q.from_axis_angle(NOMINAL_AXIS, rec.truth.angle)
    assert np.abs(np.abs(np.sum(q_rel * expect, axis=1)) - 1.0).max() < 1e-9
    np.testing.assert_allclose(rec.truth.angle, rec.meta["hinge_euler"][:, 0], atol=1e-9)
    assert 0.0 < np.degrees(rec.truth.angle).min() and np.degrees(np.ptp(rec.truth.angle)) > 50.0


def test_ej_gives_specified_amplitudes():
    ej = math.radians(5.0)
    rec = sim.simulate("finger", None, ej_deg=5.0, seed=4, orientation=None, imu=IDEAL)
    e = rec.meta["hinge_euler"]
    amp = 0.5 * np.ptp(e[:, 1:], axis=0)
    assert amp.sum() == pytest.approx(ej, rel=2e-3)
    assert np.all(amp > 0)
    # truth orientations realise exactly Rz(alpha) Rx(beta) Ry(gamma) between the segments
    seg = [Q.mul(q, Q.conj(NOMINAL_MOUNT)) for q in (rec.truth.quat1, rec.truth.quat2)]
    rel = Q.mul(Q.conj(seg[0]), seg[1])
    rx, ry = Q.from_axis_angle([1.0, 0, 0], e[:, 1]), Q.from_axis_angle([0, 1.0, 0], e[:, 2])
    want = Q.mul(Q.mul(Q.rot_z(e[:, 0]), rx), ry)
    assert np.abs(np.abs(np.sum(rel * want, axis=1)) - 1.0).max() < 1e-9
    # the joint axis is no longer fixed: off-axis rotation up to about EJ
    off = np.arccos(np.clip(np.sum(Q.rotate(rel, [0, 0, 1.0]) * [0, 0, 1.0], axis=1), -1, 1))
    assert math.radians(2.0) < off.max() <= ej + 1e-9


def test_es_rotates_sensors_by_the_specified_total_angle():
    a = sim.simulate("finger", None, seed=5, orientation=None)
    b = sim.simulate("finger", None, es_deg=6.0, seed=5, orientation=None)
    ang = [Q.angle(Q.mul(Q.conj(x), y)) for x, y in ((a.truth.quat1, b.truth.quat1), (a.truth.quat2, b.truth.quat2))]
    for x in ang:
        assert np.ptp(x) < 1e-9  # a constant mounting rotation
    assert ang[0][0] + ang[1][0] == pytest.approx(math.radians(6.0), abs=1e-9)
    np.testing.assert_array_equal(a.truth.angle, b.truth.angle)  # the segments move identically
    np.testing.assert_array_equal(a.axis1, b.axis1)  # the estimator gets the nominal axes


def test_finger_motion_has_near_vertical_periods():
    for seed, motion in ((0, None), (1, sim.MotionParams(jitter=0.3)), (2, sim.MotionParams(jitter=0.5))):
        rec = sim.simulate("finger", None, seed=seed, orientation=None, motion=motion)
        inc = np.degrees(rec.truth.axis_inclination)
        near = inc < 10.0
        periods = int(near[0]) + int(np.sum(np.diff(near.astype(int)) == 1))
        assert periods >= 5
        assert inc.min() < 1.0
        assert inc.max() > 60.0
        assert 0.05 < near.mean() < 0.3


def test_finger_and_knee_dimensions():
    t = np.arange(0.0, 22.0, 0.01)
    out = {}
    for name, p in (("finger", FINGER), ("knee", KNEE)):
        m = make_motion(t, p)
        d = np.diff(m.joint_pos[:, :2], axis=0)
        acc = point_kinematics(m.seg2, m.joint_pos, m.joint_acc, m.lever2)[1]
        out[name] = (np.sum(np.linalg.norm(d, axis=1)), np.sqrt(np.mean(np.sum(acc**2, axis=1))))
        # no rest: every segment always rotates
        assert np.linalg.norm(m.seg1.omega, axis=1).min() > 0.2
    assert out["finger"][0] == pytest.approx(1.0, rel=0.1)
    assert out["knee"][0] == pytest.approx(10.0, rel=0.1)
    assert out["knee"][1] == pytest.approx(10 * out["finger"][1], rel=1e-9)
    assert FINGER.segment_length == pytest.approx(0.04) and KNEE.segment_length == pytest.approx(0.4)
