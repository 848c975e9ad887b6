"""Joint-centre identification (estimators.joint_centre): exact synthetic hinge, the peer dfjimu live, the rig fixture,
and its use in the joint graph."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import imujoint
from estimators import JointGraphSmoother
from estimators.joint_centre import (
    JointCentreParams,
    centre_shift_error,
    estimate_joint_centre,
    joint_centre_residual,
)
from estimators.joint_graph import JointGraphParams, _levers
from eval.alignment import align_reference
from eval.metrics import rmse_deg
from imujoint import Recording
from imujoint import quat as Q
from imujoint.recording import InputError

FIXTURE = Path(__file__).resolve().parent / "data" / "data_1D_01.mat"
HAVE_DFJIMU = importlib.util.find_spec("dfjimu") is not None
LEVER1 = np.array([0.12, -0.03, -0.02])  # m, sensor 1 -> joint centre, sensor frame
LEVER2 = np.array([-0.15, 0.04, -0.025])
AXIS = np.array([0.0, 1.0, 0.0])


def _rot(axis: np.ndarray, ang: np.ndarray) -> np.ndarray:
    return Q.to_matrix(Q.from_rotvec(np.asarray(axis)[None] * ang[:, None]))


def _hinge(n: int = 3000, rate: float = 100.0, seed: int = 0) -> Recording:
    """Two rigid bodies joined by an exact hinge (axis sensor y in both), the joint centre travelling; the signals
    from the kinematics by central differences on a fine grid (instantaneous rates, no noise)."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.2, 0.9, 6)
    ph = rng.uniform(0, 2 * np.pi, 6)
    M = Q.to_matrix(Q.from_rotvec([0.0, 0.4, 0.0]))  # sensor 2 turned about the axis on its segment

    def pose(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        R1 = _rot([0, 0, 1.0], 1.5 * np.sin(2 * np.pi * f[0] * t + ph[0])) @ \
            _rot([1.0, 0, 0], 0.8 * np.sin(2 * np.pi * f[1] * t + ph[1])) @ \
            _rot([0, 1.0, 0], 0.6 * np.sin(2 * np.pi * f[2] * t + ph[2]))
        R2 = R1 @ _rot(AXIS, 1.2 * np.sin(2 * np.pi * f[3] * t + ph[3]) + 0.3) @ M
        P = np.stack([0.1 * np.sin(2 * np.pi * f[4] * t + ph[4]), 0.1 * np.sin(2 * np.pi * f[5] * t + ph[5]),
                      0.1 * np.sin(2 * np.pi * f[0] * t)], axis=1)
        return R1, R2, P

    t = np.arange(n) / rate
    h = 1e-4
    out = {}
    for i, lever in ((1, LEVER1), (2, LEVER2)):
        def pos(tt: np.ndarray, i: int = i, lev: np.ndarray = lever) -> tuple[np.ndarray, np.ndarray]:
            R1, R2, P = pose(tt)
            R = R1 if i == 1 else R2
            return P - np.einsum("nij,j->ni", R, lev), R

        (pm, _), (p0, R), (pp, Rp) = pos(t - h), pos(t), pos(t + h)
        _, Rm = pos(t - h)
        acc_earth = (pp - 2 * p0 + pm) / h**2
        out[f"acc{i}"] = np.einsum("nji,nj->ni", R, acc_earth + np.array([0.0, 0.0, 9.81]))
        W = np.einsum("nji,njk->nik", R, (Rp - Rm) / (2 * h))  # R^T dR/dt = [w]x
        out[f"gyr{i}"] = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
        out[f"q{i}"] = Q.from_matrix(R)
    return Recording(t=t, gyr1=out["gyr1"], gyr2=out["gyr2"], acc1=out["acc1"], acc2=out["acc2"],
                     axis1=AXIS, axis2=M.T @ AXIS, quat1=out["q1"], quat2=out["q2"])


@pytest.fixture(scope="module")
def hinge():
    return _hinge()


EXACT = JointCentreParams(equal_gravity=False)  # exact accelerometers: no gain to equalise


def test_exact_hinge_recovers_the_lever_arms(hinge):
    r1, r2, info = estimate_joint_centre(hinge, params=EXACT)
    # measured 9e-5 m (the central-difference angular acceleration at 100 Hz); bound with a margin of 5x
    assert centre_shift_error((r1, r2), (LEVER1, LEVER2), (hinge.axis1, hinge.axis2)) < 5e-4
    assert info["converged"] and info["residual_rms"] < 3e-3  # measured 1.6e-3 m/s^2
    # Seel's convention: shifted along the axes to the point closest to both sensors
    assert abs(r1 @ hinge.axis1 + r2 @ hinge.axis2) < 1e-9
    # without axes (a point joint) the full 6-vector is estimated: for a hinge some point of the axis (measured
    # 9e-5 m from the axis line, 55 mm along it from the sensors' closest point)
    p1, p2, _ = estimate_joint_centre(hinge, axes=None, params=EXACT)
    assert centre_shift_error((p1, p2), (LEVER1, LEVER2), (hinge.axis1, hinge.axis2)) < 5e-4
    # the default equalises the two gravity magnitudes (their medians of |f| differ here by the motion alone, the
    # accelerometers are exact): measured 7.9 mm without the bias estimate, bound 12 mm; with it the biases take up
    # part of that gain error (measured 0.17 m/s^2, 15.5 mm), bound 20 mm
    q1, q2, _ = estimate_joint_centre(hinge, params=JointCentreParams(estimate_bias=False))
    assert centre_shift_error((q1, q2), (LEVER1, LEVER2), (hinge.axis1, hinge.axis2)) < 0.012
    q1, q2, _ = estimate_joint_centre(hinge)
    assert centre_shift_error((q1, q2), (LEVER1, LEVER2), (hinge.axis1, hinge.axis2)) < 0.020


def test_residual_jacobian_against_central_differences(hinge):
    from estimators.joint_centre import _transport

    fK = [_transport(hinge.gyr1, hinge.acc1, hinge.t), _transport(hinge.gyr2, hinge.acc2, hinge.t)]
    f, K = (fK[0][0], fK[1][0]), (fK[0][1], fK[1][1])
    r = np.r_[LEVER1, LEVER2] + 0.01
    _, J = joint_centre_residual(r, f, K)
    num = np.empty_like(J)
    for k in range(6):
        d = np.zeros(6)
        d[k] = 1e-6
        num[:, k] = (joint_centre_residual(r + d, f, K)[0] - joint_centre_residual(r - d, f, K)[0]) / 2e-6
    np.testing.assert_allclose(J, num, atol=1e-6)


@pytest.mark.skipif(not HAVE_DFJIMU, reason="dfjimu is not installed")
def test_agrees_with_dfjimu_live(hinge):
    """The peer's Gauss-Newton on the same residual (its lever arms point from the joint to the sensor)."""
    import dfjimu

    r1, r2, _ = estimate_joint_centre(hinge, params=EXACT)
    d1, d2 = dfjimu.estimate_lever_arms(hinge.gyr1, hinge.gyr2, hinge.acc1, hinge.acc2, 100.0)
    # measured: dfjimu 4.9e-4 m from the truth (its 5-point derivative), ours 9e-5; bound 2e-3
    ax = (hinge.axis1, hinge.axis2)
    assert centre_shift_error((-d1, -d2), (LEVER1, LEVER2), ax) < 2e-3
    assert centre_shift_error((r1, r2), (-d1, -d2), ax) < 2e-3


@pytest.fixture(scope="module")
def rig():
    rec = imujoint.io.load(FIXTURE)
    return rec, estimate_joint_centre(rec)


def test_rig_fixture_against_the_rig_lever_arms(rig):
    rec, (r1, r2, info) = rig
    ref = (np.asarray(rec.meta["r_12"]), np.asarray(rec.meta["r_21"]))
    ax = (rec.axis1, rec.axis2)
    # with the accelerometer biases (default): measured 9.5 mm from the rig's lever arms (uncertainty 1.6 mm), bound
    # 12 mm; the graph scores better with them than with those of the bias-free model (docs/joint_graph_rig.md)
    assert centre_shift_error((r1, r2), ref, ax) < 0.012
    assert np.all(info["uncertainty"] < 0.004)  # measured 1.6 mm
    # biases measured within 0.13 m/s^2 of zero, every component's std below the prior's (0.5)
    assert np.all(np.abs(np.r_[info["acc_bias1"], info["acc_bias2"]]) < 0.3)
    assert np.all(info["acc_bias_uncertainty"] <= 0.5 + 1e-9)
    # without: measured 6.4 mm (uncertainty 1.8 mm); bound 10 mm
    n1, n2, ninfo = estimate_joint_centre(rec, params=JointCentreParams(estimate_bias=False))
    assert centre_shift_error((n1, n2), ref, ax) < 0.010
    assert np.all(ninfo["uncertainty"] < 0.004) and "acc_bias1" not in ninfo
    if HAVE_DFJIMU:
        import dfjimu

        d1, d2 = dfjimu.estimate_lever_arms(rec.gyr1, rec.gyr2, rec.acc1, rec.acc2, 50.0)
        # the peer, live (the same model, no biases): measured 4.0 mm from the rig's, 2.7 mm from ours; bound 6 mm
        assert centre_shift_error((n1, n2), (-d1, -d2), ax) < 0.006


def test_graph_with_identified_lever_arms_on_the_rig_fixture(rig):
    """Lever arms withheld: the graph identifies them and scores as with the rig's (measured 0.494 / 0.499 deg,
    no joint-centre factor 0.561)."""
    rec, (r1, r2, _) = rig
    aligned, al = align_reference(rec)
    o = imujoint.orient(aligned, "vqf6d")
    bare = o.replace(meta={k: v for k, v in o.meta.items() if k not in ("r_12", "r_21")})
    est = JointGraphSmoother().run(bare)  # "auto": no lever arms in the recording -> identified
    assert est.info["levers_source"].startswith("identified")
    np.testing.assert_allclose(est.info["levers_estimate"][0], r1)
    ok = al.mask & np.isfinite(o.truth.angle)
    got = rmse_deg(est.angle, o.truth.angle, mask=ok, remove_mean=True)
    given = rmse_deg(JointGraphSmoother().run(o).angle, o.truth.angle, mask=ok, remove_mean=True)
    assert got < 0.494 + 0.02
    assert got < given + 0.02
    # a too strict uncertainty limit turns the factor off, and says so
    levers, how = _levers(bare, JointGraphParams(centre_max_uncertainty=1e-4))
    assert levers is None and how["levers_source"].startswith("off: identified lever arms too uncertain")
    # "estimate" ignores given lever arms, "on" needs them
    assert _levers(o, JointGraphParams(joint_centre="estimate"))[1]["levers_source"].startswith("identified")
    with pytest.raises(InputError, match="needs lever arms"):
        _levers(bare, JointGraphParams(joint_centre="on"))
    # too short to identify: "auto" leaves the factor off and says why, "estimate" is an error
    short = bare.slice(0, 12)
    levers, how = _levers(short, JointGraphParams())
    assert levers is None and how["levers_source"].startswith("off: lever arms not identifiable")
    with pytest.raises(InputError, match="at least 20 samples"):
        _levers(short, JointGraphParams(joint_centre="estimate"))


def test_input_errors(hinge):
    with pytest.raises(InputError, match="expected two finite non-zero axes"):
        estimate_joint_centre(hinge, axes=np.zeros((2, 3)))
    with pytest.raises(InputError, match='expected axes "recording"'):
        estimate_joint_centre(hinge, axes="sensor")
    with pytest.raises(InputError, match="at least 20 samples"):
        estimate_joint_centre(hinge.slice(0, 10))
    with pytest.raises(ValueError, match="huber_k"):
        JointCentreParams(huber_k=-1.0)
    # dropouts are left out, not a crash
    gyr = hinge.gyr1.copy()
    gyr[100:200] = np.nan
    r1, r2, info = estimate_joint_centre(hinge.replace(gyr1=gyr), params=EXACT)
    assert info["n_used"] < hinge.n - 100
    assert centre_shift_error((r1, r2), (LEVER1, LEVER2), (hinge.axis1, hinge.axis2)) < 5e-4
