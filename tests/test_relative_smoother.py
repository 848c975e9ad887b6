"""RelativeSmoother: axis identification, the relative-rotation problem against gtsam, recovery, real data."""

from __future__ import annotations

import importlib.util
import math

import gtsam
import numpy as np
import pytest

import sim
from estimators import HeadingSmoother
from estimators.registry import make
from estimators.relative_smoother import RelativeSmoother, hinge_axes, smooth_relative_rotation
from eval import rig
from eval.metrics import rmse_deg
from imujoint import Recording, Truth
from imujoint import quat as Q
from imujoint.angles import joint_angle


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _hinge(n=1500, rate=50.0, seed=0, j1=(0.01, 1.0, -0.015), j2=(-0.012, 1.0, 0.02), mount_twist=0.4):
    """Random motion of sensor 1, sensor 2 across a hinge with axes j1, j2 and a non-trivial mounting."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    j1, j2 = _unit(j1), _unit(j2)
    f = rng.uniform(0.1, 0.5, (3, 3))
    ph = rng.uniform(0, 2 * np.pi, (3, 3))
    q1 = Q.from_rotvec(sum(np.sin(2 * np.pi * f[:, k] * t[:, None] + ph[:, k]) for k in range(3)) * 0.8)
    R0 = Q.mul(Q.from_axis_angle(j1, mount_twist), Q.from_two_vectors(j2, j1))  # R0 j2 = j1
    theta = 0.9 * np.sin(2 * np.pi * 0.6 * t) + 0.3
    q2 = Q.mul(q1, Q.mul(Q.from_axis_angle(j1, theta), R0))
    return t, q1, q2, j1, j2, theta


def test_hinge_axes_recovers_axes_with_any_mounting():
    t, q1, q2, j1, j2, _ = _hinge(j1=(0.3, 1.0, -0.2), j2=(-0.4, 1.0, 0.5), mount_twist=1.1)
    e1, e2, used = hinge_axes(q1, q2, [0, 1, 0], [0, 1, 0])
    assert used > 200
    np.testing.assert_allclose(e1, j1, atol=1e-9)
    np.testing.assert_allclose(e2, j2, atol=1e-9)
    # signs follow the given axes; too little motion returns them unchanged
    f1, f2, _ = hinge_axes(q1, q2, [0, -1, 0], [0, -1, 0])
    np.testing.assert_allclose(f1, -j1, atol=1e-9)
    g1, g2, n = hinge_axes(q1[:10], q2[:10], [0, 1, 0], [1, 0, 0])
    assert n == 0 and g1.tolist() == [0, 1, 0] and g2.tolist() == [1, 0, 0]


def test_relative_rotation_banded_equals_gtsam_elimination():
    rng = np.random.default_rng(2)
    n = 120
    t = np.cumsum(rng.uniform(0.008, 0.012, n))
    a = np.array([_unit(v) for v in rng.standard_normal((n, 3))])
    b = np.array([_unit(v) for v in a + 0.02 * rng.standard_normal((n, 3))])
    a[40:45] = np.nan  # dropouts
    x = smooth_relative_rotation(t, a, b)
    y = smooth_relative_rotation(t, a, b, solver="gtsam")
    np.testing.assert_allclose(x, y, atol=1e-10)
    with pytest.raises(ValueError, match='invalid solver="lu"'):
        smooth_relative_rotation(t, a, b, solver="lu")


def test_relative_rotation_matches_gtsam_rotate_directions_factors():
    """The same problem with gtsam's built-in nonlinear factors (RotateDirectionsFactor on a Rot3 per sample,
    BetweenFactorRot3 random walk), solved by Levenberg-Marquardt: equal to the linearised solution to
    second order in the (1 deg) rotation."""
    t, q1, q2, j1, j2, _ = _hinge(n=150)
    C = Q.from_rotvec(np.radians([0.8, -0.6, 0.3]))
    jE1, jE2 = Q.rotate(q1, j1), Q.rotate(Q.mul(Q.conj(C), q2), j2)  # exp(eps) jE2 = jE1 with eps of C
    sig, tq, hq, p0 = 0.1, 0.01, 0.0003, 0.1
    x = smooth_relative_rotation(t, jE1, jE2, sigma=sig, tilt_q=tq, heading_q=hq, prior_std=p0)
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    g.add(gtsam.PriorFactorRot3(0, gtsam.Rot3(), gtsam.noiseModel.Isotropic.Sigma(3, p0)))
    for k in range(t.size):
        v.insert(k, gtsam.Rot3())
        # RotateDirectionsFactor(i_p, c_z) is zero when i_p = R c_z: here jE1 = R jE2
        g.add(gtsam.RotateDirectionsFactor(k, gtsam.Unit3(jE1[k]), gtsam.Unit3(jE2[k]),
                                           gtsam.noiseModel.Isotropic.Sigma(2, sig)))
        if k:
            dt = t[k] - t[k - 1]
            g.add(gtsam.BetweenFactorRot3(k - 1, k, gtsam.Rot3(),
                                          gtsam.noiseModel.Diagonal.Sigmas(np.array([tq, tq, hq]) * np.sqrt(dt))))
    res = gtsam.LevenbergMarquardtOptimizer(g, v).optimize()
    z = np.array([gtsam.Rot3.Logmap(res.atRot3(k)) for k in range(t.size)])
    rot = np.array([res.atRot3(k).rotate(jE2[k]) for k in range(t.size)])
    assert np.max(np.linalg.norm(rot - jE1, axis=1)) < 1e-3  # the factor's convention: jE1 = R jE2
    assert np.max(np.abs(z - x)) < 3e-4
    assert np.max(np.abs(x[-50:] - np.radians([0.8, -0.6, 0.3]))) < np.radians(0.1)


def test_recovers_heading_tilt_and_axes_noise_free():
    """Sensor axes about 1 deg off the given y axes (as on the rig), a relative tilt of 1.1 deg and a heading
    offset of 0.5 rad, no noise. Measured: axes within 0.38 / 0.20 deg, angle 0.22 deg (heading smoother 0.96)."""
    t, q1, q2, j1, j2, theta = _hinge(n=2500)
    C = Q.from_rotvec(np.radians([0.9, -0.7, 0.0]))  # a relative tilt error of sensor 2's earth frame
    q2m = Q.mul(Q.rot_z(0.5), Q.mul(Q.conj(C), q2))  # and a heading offset of 0.5 rad
    rec = Recording(t=t, quat1=q1, quat2=q2m, axis1=[0, 1, 0], axis2=[0, 1, 0],
                    truth=Truth(angle=joint_angle(q1, q2, [0, 1, 0], [0, 1, 0]), delta=np.full(t.size, 0.5)))
    e = RelativeSmoother().run(rec)
    a1, a2 = e.info["axes"]
    assert np.degrees(math.acos(min(1.0, a1 @ j1))) < 0.5 and np.degrees(math.acos(min(1.0, a2 @ j2))) < 0.5
    assert rmse_deg(e.angle, rec.truth.angle, remove_mean=True) < 0.3
    assert rmse_deg(e.delta, 0.5) < 0.5
    # the heading smoother alone cannot remove the tilt error
    h = HeadingSmoother().run(rec).angle
    assert rmse_deg(h, rec.truth.angle, remove_mean=True) > 3 * rmse_deg(e.angle, rec.truth.angle, remove_mean=True)


def test_simulation_beats_the_heading_smoother():
    """Simulated finger, recorded disturbance, seed 0: measured 0.223 (heading) vs 0.15 (relative) deg."""
    r = sim.simulate(disturbance="recorded", seed=0)
    a = rmse_deg(HeadingSmoother().run(r).angle, r.truth.angle)
    b = rmse_deg(make("smoother_rel").run(r).angle, r.truth.angle)
    assert b < 0.85 * a


def test_dropouts_and_validation():
    r = sim.simulate(disturbance="recorded", seed=1).slice(0, 800)
    q1 = np.array(r.quat1)
    q1[300:350] = np.nan
    e = RelativeSmoother().run(r.replace(quat1=q1))
    assert np.isnan(e.angle[300:350]).all() and np.isfinite(e.angle[:300]).all()
    assert np.isfinite(e.info["eps"]).all()
    allnan = r.replace(quat1=np.full((r.n, 4), np.nan))
    assert np.isnan(RelativeSmoother().run(allnan).angle).all()
    for kw, msg in (({"tilt_q": 0.0}, "invalid tilt_q=0.0"), ({"axis_iterations": 0}, "invalid axis_iterations=0"),
                    ({"solver": "lu"}, 'invalid solver="lu"'), ({"heading": {"sigma": -1.0}}, "invalid sigma=-1.0"),
                    ({"identify_axes": 1}, "invalid identify_axes=1")):
        with pytest.raises(ValueError, match=msg):
            RelativeSmoother(**kw)


# Measured with `python -m eval.rig` (offset-removed RMSE, deg, docs/realdata.md): RelativeSmoother per trial.
# Upper bounds: the measured value + RIG_MARGIN; qmt, the peer, runs live (not written here).
RIG = {"data_1D_01": 0.719, "data_1D_02": 0.564, "data_1D_03": 0.502, "data_1D_04": 0.927, "data_1D_05": 1.129}
RIG_MARGIN = 0.01  # deg: platform-dependent last bits of the axis identification and the solves
HAVE_QMT = importlib.util.find_spec("qmt") is not None


def test_bundled_trial():
    row = rig.evaluate_trial(rig.REPO / "tests" / "data" / "data_1D_01.mat", {"rel": rig.angle_of("smoother_rel"),
                                                                            "smoother": rig.angle_of("smoother")})
    rel = row["rmse"]["rel"]["offset_removed"]
    assert rel < RIG["data_1D_01"] + RIG_MARGIN
    # the tilt stage pays off against the heading smoother alone (measured 0.719 vs 0.79 deg)
    assert rel < row["rmse"]["smoother"]["offset_removed"] - 0.05


def test_five_shared_trials(shared):
    paths = rig.trial_paths(shared)
    if len(paths) != 5:
        pytest.skip(f"expected the five data_1D_*.mat trials in {rig.rig_dir(shared)}, found {len(paths)}")
    methods = {"rel": rig.angle_of("smoother_rel")}
    if HAVE_QMT:
        methods["qmt"] = rig.angle_qmt
    rows = rig.rig_table(paths, methods)
    for r in rows[:-1]:
        got = r["rmse"]["rel"]["offset_removed"]
        assert got < RIG[r["trial"]] + RIG_MARGIN, r["trial"]
        if HAVE_QMT:  # better than the live peer on every trial (measured by 0.03-0.11 deg)
            assert got < r["rmse"]["qmt"]["offset_removed"], r["trial"]
    assert rows[-1]["rmse"]["rel"]["offset_removed"] <= 0.78  # measured mean 0.768
