"""JointGraphSmoother: noise-free recovery, observability, gtsam cross-check, dropouts, the bundled rig trial."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from estimators import JointGraphSmoother, RelativeSmoother
from estimators.joint_graph import GraphState
from factors import so3
from imujoint import Recording, Truth
from imujoint import quat as Q
from imujoint.angles import joint_angle

FIXTURES = Path(__file__).resolve().parent / "data"

RATE = 100.0
B1 = np.array([0.01, -0.02, 0.015])
B2 = np.array([-0.012, 0.008, 0.02])


def _rows(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=float)


def synthetic(n: int = 600, tilt_deg: float = 60.0, seed: int = 0) -> Recording:
    """Two sensors across an exact hinge, pure rotation (no linear acceleration), exact gyroscope
    increments plus constant biases, exact accelerometers. Axis ``tilt_deg`` from vertical on average."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    ph = rng.uniform(0, 2 * math.pi, 6)
    # segment 1: heading sweep plus tilting, the hinge axis (sensor y) tilted tilt_deg from vertical
    yaw = 1.5 * np.sin(0.7 * t + ph[0])
    roll = math.radians(90.0 - tilt_deg) + 0.3 * np.sin(1.3 * t + ph[1])
    pitch = 0.3 * np.sin(0.9 * t + ph[2])
    R1 = np.array([so3.exp(np.array([0, 0, a])) @ so3.exp(np.array([r, 0, 0])) @ so3.exp(np.array([0, p, 0]))
                   for a, r, p in zip(yaw, roll, pitch)])
    ang = 0.8 * np.sin(2.1 * t + ph[3]) + 0.4 * np.sin(3.3 * t + ph[4])
    j = np.array([0.0, 1.0, 0.0])
    R2 = np.array([R1[i] @ so3.exp(j * ang[i]) for i in range(n)])
    gyr = []
    for R, b in ((R1, B1), (R2, B2)):
        w = np.zeros((n, 3))
        for i in range(1, n):
            w[i] = so3.log(R[i - 1].T @ R[i]) * RATE
        w[0] = w[1]
        gyr.append(w + b)
    g = np.array([0.0, 0.0, 9.81])
    acc = [np.einsum("nji,j->ni", R, g) for R in (R1, R2)]
    q1, q2 = Q.from_matrix(R1), Q.from_matrix(R2)
    return Recording(t=t, gyr1=gyr[0], gyr2=gyr[1], acc1=acc[0], acc2=acc[1], axis1=j, axis2=j,
                     truth=Truth(quat1=q1, quat2=q2, angle=joint_angle(q1, q2, j, j)))


def _rel_err_deg(qa1: np.ndarray, qa2: np.ndarray, qb1: np.ndarray, qb2: np.ndarray) -> float:
    """Largest angle (deg) between the relative orientations q1^-1 q2 of two solutions."""
    ra, rb = Q.mul(Q.conj(qa1), qa2), Q.mul(Q.conj(qb1), qb2)
    return float(np.degrees(np.max(Q.angle(Q.mul(Q.conj(ra), rb)))))


def _tilt_err_deg(q: np.ndarray, qt: np.ndarray) -> float:
    """Largest angle (deg) between the sensor-frame vertical of an estimate and of the truth."""
    ez = np.array([0.0, 0.0, 1.0])
    a, b = Q.rotate(Q.conj(q), ez), Q.rotate(Q.conj(qt), ez)
    return float(np.degrees(np.max(np.arccos(np.clip(np.sum(a * b, axis=1), -1, 1)))))


@pytest.fixture(scope="module")
def clean() -> Recording:
    return synthetic()


def test_noise_free_recovers_orientations_and_biases(clean: Recording) -> None:
    # the bias prior widened (default 0.1 rad/s pulls the biases by 2.5e-5 rad/s here)
    est = JointGraphSmoother(hinge_density=1e-3, bias_std=10.0).run(clean)
    tr = clean.truth
    assert est.info["converged"]
    # measured: biases to 2.5e-9 rad/s, relative orientation 2.5e-7 deg, tilt 1.5e-6 deg; bounds 40x or more
    np.testing.assert_allclose(est.info["bias1"], B1, atol=1e-7)
    np.testing.assert_allclose(est.info["bias2"], B2, atol=1e-7)
    assert _rel_err_deg(est.quat1, est.quat2, tr.quat1, tr.quat2) < 1e-5
    assert _tilt_err_deg(est.quat1, tr.quat1) < 1e-4 and _tilt_err_deg(est.quat2, tr.quat2) < 1e-4
    e = Q.wrap_to_pi(est.angle - tr.angle)
    assert np.max(np.abs(np.degrees(e))) < 1e-5
    assert est.info["angle_std"].shape == (clean.n,) and np.all(est.delta_std > 0)


def _relative_heading_information(rec: Recording, hinge: bool) -> tuple[float, float]:
    """Curvature of the cost along a common heading turn of sensor 2 (all keyframes), and the smallest
    non-zero eigenvalue scale of H, at the true solution (information matrix of the graph)."""
    est = JointGraphSmoother(hinge_density=1e-3, max_iter=1)
    prob, x0, _, _ = est.prepare(rec)
    kf = np.arange(0, rec.n, prob.s)
    R = np.stack([Q.to_matrix(rec.truth.quat1[kf]), Q.to_matrix(rec.truth.quat2[kf])], axis=1)
    prob.R_ref0 = R[0, 0]
    if not hinge:
        prob.inv_hinge = np.zeros_like(prob.inv_hinge)
    ne, _ = prob.linearize(GraphState(R=R, b=np.r_[B1, B2]))
    H, _ = ne.dense()
    v = np.zeros(H.shape[0])
    for k in range(prob.K):  # turn sensor 2 about earth z: right perturbation R2^T e_z
        v[6 * k + 3:6 * k + 6] = R[k, 1].T @ np.array([0.0, 0.0, 1.0])
    v /= np.linalg.norm(v)
    return float(v @ H @ v), float(np.median(np.diag(H)))


def test_relative_heading_observable_only_with_hinge() -> None:
    rec = synthetic(n=300, tilt_deg=60.0)
    without, scale = _relative_heading_information(rec, hinge=False)
    with_, _ = _relative_heading_information(rec, hinge=True)
    # without the hinge the common turn of sensor 2 is a null direction of H: measured 8e-11 against
    # 3.9e4 with the hinge (diagonal scale of H 4.4e6)
    assert without < 1e-9 * scale
    assert with_ > 1e3 * without and with_ > 1e-3 * scale
    # an axis near vertical (swaying 0.3 rad): the hinge says far less about the relative heading
    vert, _ = _relative_heading_information(synthetic(n=300, tilt_deg=0.0), hinge=True)
    assert vert < 0.2 * with_  # measured 2.4e3, 0.06 of the 60-deg case


def test_fast_path_equals_gtsam_optimiser() -> None:
    rec = synthetic(n=80, seed=2)
    rng = np.random.default_rng(5)
    rec = rec.replace(acc1=rec.acc1 + rng.normal(scale=0.3, size=(rec.n, 3)),
                      acc2=rec.acc2 + rng.normal(scale=0.3, size=(rec.n, 3)))
    kw = dict(hinge_density=3e-3, keyframe_stride=4, density_rounds=0, tol=1e-12, cost_rtol=1e-15, max_iter=100)
    a = JointGraphSmoother(**kw).run(rec)
    b = JointGraphSmoother(solver="gtsam", **kw).run(rec)
    for qa, qb in ((a.quat1, b.quat1), (a.quat2, b.quat2)):
        # rad; measured 5.6e-15 (2.0e-9 with the agreement residuals in the earth frame, where the slow
        # common-heading mode left the two optimisers' stopping points apart)
        assert float(np.max(Q.angle(Q.mul(Q.conj(qa), qb)))) < 1e-6
    np.testing.assert_allclose(a.info["bias1"], b.info["bias1"], atol=1e-7)
    assert a.info["cost"] == pytest.approx(b.info["cost"], rel=1e-8)


def test_dropouts_bridged_and_raw_only_input(clean: Recording) -> None:
    n = clean.n
    gap = slice(200, 260)  # 0.6 s without any sample
    kw = {}
    for f in ("gyr1", "gyr2", "acc1", "acc2"):
        a = np.array(getattr(clean, f))
        a[gap] = np.nan
        kw[f] = a
    rec = clean.replace(**kw)
    assert rec.quat1 is None
    est = JointGraphSmoother(hinge_density=1e-3).run(rec)  # vqf6d initial values computed inside
    assert np.all(np.isfinite(est.angle)) and est.angle.shape == (n,)
    e = np.degrees(np.abs(Q.wrap_to_pi(est.angle - clean.truth.angle)))
    out = np.ones(n, dtype=bool)
    out[190:270] = False
    assert e[out].max() < 0.05  # measured 0.01 deg outside the gap; inside up to 7.5 deg (held rate)
    assert est.info["angle_std"][230] > 20 * est.info["angle_std"][100]  # measured 0.52 vs 0.009 rad


def test_bundled_rig_trial_beats_relative_smoother() -> None:
    from eval.metrics import rmse_deg
    from eval.rig import prepare_trial

    _, _, rec, ok = prepare_trial(FIXTURES / "data_1D_01.mat")
    g = rmse_deg(JointGraphSmoother().run(rec).angle, rec.truth.angle, mask=ok, remove_mean=True)
    r = rmse_deg(RelativeSmoother().run(rec).angle, rec.truth.angle, mask=ok, remove_mean=True)
    # measured: graph 0.696 deg, RelativeSmoother 0.719 deg; margin 0.01 deg
    assert g < r - 0.01


@pytest.mark.skipif(importlib.util.find_spec("dfjimu") is None, reason="dfjimu (pip extra bench) not installed")
def test_bundled_rig_trial_beats_dfjimu_map_acc_live() -> None:
    from eval.metrics import rmse_deg
    from eval.rig import dfjimu_angle, prepare_trial

    _, _, rec, ok = prepare_trial(FIXTURES / "data_1D_01.mat")
    g = rmse_deg(JointGraphSmoother().run(rec).angle, rec.truth.angle, mask=ok, remove_mean=True)
    d = rmse_deg(dfjimu_angle(rec, "map"), rec.truth.angle, mask=ok, remove_mean=True)
    # measured: graph 0.696 deg, dfjimu MAP-acc 0.792 deg (scored one sample later); margin 0.05 deg
    assert g < d - 0.05


def test_fixed_lag_step_equals_run_and_tracks_the_truth(clean: Recording) -> None:
    from estimators import JointGraphFixedLag

    rec = clean.slice(0, 300)
    est = JointGraphFixedLag(lag=0.5, graph={"hinge_density": 1e-3}).run(rec)
    f = JointGraphFixedLag(lag=0.5, graph={"hinge_density": 1e-3})
    f.reset(rec.axis1, rec.axis2)
    steps = [f.step(rec.t[k], rec.gyr1[k], rec.acc1[k], rec.gyr2[k], rec.acc2[k]) for k in range(rec.n)]
    np.testing.assert_array_equal(np.array([s.angle for s in steps]), est.angle)  # bitwise
    np.testing.assert_array_equal(np.stack([s.quat2 for s in steps]), est.quat2)
    e = np.degrees(np.abs(Q.wrap_to_pi(est.angle - rec.truth.angle)))
    # noise-free: the relative heading starts from the axes' horizontal agreement at the first sample
    # and is pinned by the hinge; measured max 0.13 deg after the first second (0.32 before), bound 0.3
    assert e[100:].max() < 0.3
    np.testing.assert_allclose(est.info["bias1"], B1, atol=2e-3)  # measured 1e-4 rad/s after 3 s


def test_fixed_lag_dropout_and_bad_input(clean: Recording) -> None:
    from estimators import JointGraphFixedLag
    from imujoint import InputError

    rec = clean.slice(0, 250)
    kw = {}
    for name in ("gyr1", "gyr2", "acc1", "acc2"):
        a = np.array(getattr(rec, name))
        a[:3] = np.nan  # starts in a dropout
        a[120:140] = np.nan
        kw[name] = a
    est = JointGraphFixedLag(lag=0.5, graph={"hinge_density": 1e-3}).run(rec.replace(**kw))
    assert np.isnan(est.angle[:3]).all() and np.isfinite(est.angle[3:]).all()
    f = JointGraphFixedLag()
    with pytest.raises(InputError, match="reset"):
        f.step(0.0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    f.reset([0, 1, 0], [0, 1, 0])
    with pytest.raises(InputError, match="gyr1"):
        f.step(0.0, [np.nan, 0.0, 0.0], np.ones(3), np.zeros(3), np.ones(3))


def test_horizontal_axis_scenario_graph_below_half_the_heading_oracle() -> None:
    from eval.metrics import rmse_deg
    from sim.scenario import simulate

    rec = simulate("horizontal", disturbance=None, orientation="vqf6d", seed=0, duration=12.0)
    tr = rec.truth
    oracle = rmse_deg(joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2, delta=tr.delta), tr.angle,
                      remove_mean=True)
    graph = rmse_deg(JointGraphSmoother().run(rec).angle, tr.angle, remove_mean=True)
    # the target: at most half the heading oracle; measured (22 s runs, seeds 0-2) 0.02 against 0.28 deg
    assert graph < 0.5 * oracle


def _reference_normal_equations(prob, x: GraphState):
    """The graph's normal equations built the plain way: every factor type's batch rows (factors/ batch kernels),
    the chain rule by factors.imu.attach, robust weights by factors.robust, accumulated by the graph core's
    NormalEquations.add (the independent reference of the fused kernels)."""
    from estimators.graph import NormalEquations
    from factors import imu as FI
    from factors import joint as FJ
    from factors.robust import robust_loss, robust_weight

    ne = NormalEquations(prob.K, 6, 6)
    pre = prob.preintegrate(x.b)
    Rs = prob.sample_rotations(x, pre)
    K, total, down = prob.K, 0.0, 0

    def add(k, r, robust, J0=None, J1=None, Jp=None):
        nonlocal total, down
        e = np.sqrt(np.sum(r**2, axis=1))
        mode = prob.p.robust if robust else "none"
        total += float(robust_loss(e, mode, prob.kk).sum())
        w = robust_weight(e, mode, prob.kk)
        down += int(np.sum(w < 1.0))
        ne.add(k, r, J0=J0, J1=J1, Jp=Jp, w=w)

    for i in range(2):
        _, _, D, J, var = pre[i]
        r, Ja, Jb, Jq = FI.gyro_rows(_rows(x.R[:-1, i]), _rows(x.R[1:, i]), D, J, 1.0 / np.sqrt(var))
        J0, J1, P = (np.zeros((K - 1, 3, 6)) for _ in range(3))
        J0[:, :, 3 * i:3 * i + 3], J1[:, :, 3 * i:3 * i + 3], P[:, :, 3 * i:3 * i + 3] = Ja, Jb, Jq
        add(np.arange(K - 1), r, False, J0, J1, P)
        r, JR = FI.gravity_rows(Rs[i], prob.acc[i], prob.inv_acc[i])
        Jk, Jq = FI.attach(JR, pre[i][0], pre[i][1])
        J0, P = np.zeros((prob.n, 3, 6)), np.zeros((prob.n, 3, 6))
        J0[:, :, 3 * i:3 * i + 3], P[:, :, 3 * i:3 * i + 3] = Jk, Jq
        add(prob.kf, r, True, J0, Jp=P)
    for u, v, inv in ((prob.u, prob.v, prob.inv_hinge), (prob.centre[0], prob.centre[1], prob.inv_centre)):
        r, J1, J2 = FJ.agreement_rows(Rs[0], u, Rs[1], v, inv)
        a1, p1 = FI.attach(J1, pre[0][0], pre[0][1])
        a2, p2 = FI.attach(J2, pre[1][0], pre[1][1])
        add(prob.kf, r, True, np.concatenate([a1, a2], axis=2), Jp=np.concatenate([p1, p2], axis=2))
    for bt in prob._priors(x, True):
        add(bt["k"], bt["r"], False, bt.get("J0"), Jp=bt.get("Jp"))
    return ne, total, down


def test_fused_kernels_equal_the_graph_core_accumulation() -> None:
    rec = synthetic(n=203, seed=4)
    rng = np.random.default_rng(7)
    # accelerometer noise and a lever arm, so that Huber weights below 1 occur in every robust batch
    rec = rec.replace(acc1=rec.acc1 + rng.normal(scale=1.5, size=(rec.n, 3)),
                      acc2=rec.acc2 + rng.normal(scale=1.5, size=(rec.n, 3)))
    prob, x0, _, _ = JointGraphSmoother(hinge_density=1e-3, lever1=(0.1, 0.0, 0.02), lever2=(-0.1, 0.01, 0.0),
                                        keyframe_stride=4).prepare(rec)
    x = prob.retract(x0, 0.02 * rng.normal(size=(prob.K, 6)), 0.01 * rng.normal(size=6))
    ne, cost = prob.evaluate(x)
    ref, ref_cost, down = _reference_normal_equations(prob, x)
    assert down > 10  # rows beyond the Huber threshold (weights below 1) are part of the check
    H, g = ne.dense()
    Hr, gr = ref.dense()
    # measured: H and g agree to 5e-16 of their largest entry (479 down-weighted rows), the cost exactly
    np.testing.assert_allclose(H, Hr, rtol=1e-12, atol=1e-9 * np.abs(Hr).max())
    np.testing.assert_allclose(g, gr, rtol=1e-12, atol=1e-9 * np.abs(gr).max())
    assert cost == pytest.approx(ref_cost, rel=1e-13)
    assert prob.evaluate(x, linearize=False)[1] == pytest.approx(cost, rel=1e-13)
