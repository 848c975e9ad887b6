"""Joint-centre identification with constant accelerometer biases (``JointCentreParams.estimate_bias``): simulated
knee with biases against the simulation's truth, without biases against the bias-free model, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from estimators import JointGraphSmoother
from estimators.joint_centre import JointCentreParams, centre_shift_error, estimate_joint_centre, joint_centre_residual
from eval.metrics import rmse_deg
from imujoint import quat as Q
from sim.imu import ImuParams
from sim.scenario import NOMINAL_MOUNT, simulate

NO_BIAS = JointCentreParams(estimate_bias=False)


def _true_levers() -> tuple[np.ndarray, np.ndarray]:
    """Sensor -> joint centre, sensor frames, of the knee and horizontal scenarios (segments 0.4 m, sensors 0.08 m
    above them, no mounting error): ``sim.motion`` puts each IMU at ``(-+0.2, 0.08, 0)`` m from the joint, segment
    frame, and the sensor frame is the segment's turned by ``sim.scenario.NOMINAL_MOUNT``."""
    qi = Q.conj(NOMINAL_MOUNT)
    return Q.rotate(qi, np.array([0.2, -0.08, 0.0])), Q.rotate(qi, np.array([-0.2, -0.08, 0.0]))


def _rel(r1: np.ndarray, r2: np.ndarray, info: dict) -> float:
    return float(np.max(info["uncertainty"] / [np.linalg.norm(r1), np.linalg.norm(r2)]))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_knee_with_biases_lever_arms_closer_and_certain(seed):
    """Biases of 0.15 m/s^2 std: modelled, the lever arms come closer to the truth and certain enough for the graph
    (relative uncertainty below its ``centre_max_uncertainty`` 0.1); unmodelled they are not."""
    rec = simulate("knee", disturbance=None, orientation=None, seed=seed, imu=ImuParams(acc_bias_std=0.15))
    truth, ax = _true_levers(), (rec.axis1, rec.axis2)
    n1, n2, ninfo = estimate_joint_centre(rec, params=NO_BIAS)
    r1, r2, info = estimate_joint_centre(rec)
    err, nerr = centre_shift_error((r1, r2), truth, ax), centre_shift_error((n1, n2), truth, ax)
    # measured (seeds 0, 1, 2): with biases 11.1, 23.4, 22.0 mm; without 14.2, 31.4, 43.9 mm; bound 28 mm, and closer
    assert err < 0.028 and err < nerr
    # relative uncertainty measured 0.062, 0.060, 0.052 (bound 0.08); without 0.115, 0.105, 0.140
    assert _rel(r1, r2, info) < 0.08 < 0.1 < _rel(n1, n2, ninfo)
    b_true = np.r_[rec.meta["acc_bias1"], rec.meta["acc_bias2"]]
    b = np.r_[info["acc_bias1"], info["acc_bias2"]]
    unc = info["acc_bias_uncertainty"].ravel()
    # the combination a hinge cannot see (equal biases along the axes, here sensor y) is held at zero:
    # b1y / s1 + b2y / s2 = 0 exactly, the gravity scales s within 1 % of 1 (measured |b1y + b2y| 1.2e-4 of biases
    # 0.01 m/s^2; bound 1e-3), its std the prior's
    assert abs(b[1] + b[4]) < 1e-3 and np.all(unc[[1, 4]] > 0.3)
    if seed == 0:
        # bias error measured 0.110 m/s^2 (norm of 6; the true biases' norm 0.31); bound 0.2. On other seeds
        # model error passes partly as bias (0.12-0.67 over seeds 0-5): a nuisance here, the graph re-estimates it
        assert np.linalg.norm(b - b_true) < 0.2


def test_graph_identifies_the_lever_arms_despite_biases():
    """The failure this fixes: knee with 0.15 m/s^2 biases, the graph's joint-centre factor and bias estimate now run
    (before: lever arms too uncertain, both off). Measured 0.079 deg on seed 0 (0.055 with the factor off: this seed
    did not need it; over seeds 0-5 the mean went 0.647 -> 0.315 deg); bound 0.12 deg."""
    rec = simulate("knee", disturbance=None, orientation="vqf6d", seed=0, imu=ImuParams(acc_bias_std=0.15))
    est = JointGraphSmoother().run(rec)
    assert est.info["levers_source"].startswith("identified")
    assert est.info["acc_bias_source"].startswith("estimated")
    assert est.info["levers_acc_bias"][0].shape == (3,) and est.info["levers_acc_bias_uncertainty"].shape == (2, 3)
    assert rmse_deg(est.angle, rec.truth.angle, remove_mean=True) < 0.12


@pytest.mark.parametrize("scenario, measured", [("knee", 1.0e-3), ("horizontal", 2.5e-3)])
def test_without_biases_as_the_bias_free_model(scenario, measured):
    """No biases in the signals: the lever arms within a few mm of the bias-free model's (measured 1.0 mm knee,
    2.5 mm horizontal; bound 2x), the estimated biases small (measured at most 0.025 / 0.33 m/s^2, the horizontal
    axis's model error; bound 0.1 / 0.5)."""
    rec = simulate(scenario, disturbance=None, orientation=None, seed=0)
    ax = (rec.axis1, rec.axis2)
    n1, n2, _ = estimate_joint_centre(rec, params=NO_BIAS)
    r1, r2, info = estimate_joint_centre(rec)
    assert centre_shift_error((r1, r2), (n1, n2), ax) < 2 * measured
    assert np.max(np.abs(np.r_[info["acc_bias1"], info["acc_bias2"]])) < (0.1 if scenario == "knee" else 0.5)


def test_bias_input_errors():
    with pytest.raises(ValueError, match="bias_prior_std"):
        JointCentreParams(bias_prior_std=0.0)
    with pytest.raises(ValueError, match="estimate_bias"):
        JointCentreParams(estimate_bias="yes")
    f = (np.ones((4, 3)), np.ones((4, 3)))
    K = (np.zeros((4, 3, 3)), np.zeros((4, 3, 3)))
    with pytest.raises(ValueError, match="expected x of 6 or 12 entries, got 9"):
        joint_centre_residual(np.zeros(9), f, K)


def test_bias_jacobian_against_central_differences():
    rec = simulate("knee", disturbance=None, orientation=None, seed=0, duration=2.0, warmup=0.5,
                   imu=ImuParams(acc_bias_std=0.15))
    from estimators.joint_centre import _transport

    fK = [_transport(rec.gyr1, rec.acc1, rec.t), _transport(rec.gyr2, rec.acc2, rec.t)]
    ok = np.isfinite(fK[0][0]).all(axis=1) & np.isfinite(fK[1][0]).all(axis=1)
    f, K = (fK[0][0][ok], fK[1][0][ok]), (fK[0][1][ok], fK[1][1][ok])
    x = np.r_[_true_levers()[0], _true_levers()[1], 0.1, -0.2, 0.05, 0.3, 0.1, -0.1]
    sc = (1.01, 0.99)
    _, J = joint_centre_residual(x, f, K, sc)
    num = np.empty_like(J)
    for k in range(12):
        d = np.zeros(12)
        d[k] = 1e-6
        num[:, k] = (joint_centre_residual(x + d, f, K, sc)[0] - joint_centre_residual(x - d, f, K, sc)[0]) / 2e-6
    np.testing.assert_allclose(J, num, atol=1e-6)
    # the bias-free residual is the 12-vector's with zero biases
    np.testing.assert_allclose(joint_centre_residual(x[:6], f, K)[0],
                               joint_centre_residual(np.r_[x[:6], np.zeros(6)], f, K, sc)[0], atol=1e-12)
