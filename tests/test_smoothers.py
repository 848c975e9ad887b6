"""HeadingSmoother and FixedLagSmoother: exactness, solver agreement, fixed-lag == batch, step == run."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from estimators import HeadingFilter
from estimators.fixed_lag import FixedLagSmoother
from estimators.heading_smoother import HeadingSmoother, HeadingSmootherParams
from eval.metrics import rmse, split_rmse_deg
from factors.drift import constant_velocity_factor, state_prior_factor
from factors.hinge import hinge_custom_factor, hinge_noise_model, horizontal_projections
from imujoint import Recording, Truth
from imujoint import quat as Q
from imujoint.angles import joint_angle

AXIS = np.array([0.0, 1.0, 0.0])


def hinge_rec(n: int = 600, rate: float = 50.0, seed: int = 0, delta=None, noise: float = 0.0,
              vertical: bool = False) -> Recording:
    """Smooth random motion across a hinge about sensor y; ``delta(t)`` default: a constant-rate drift."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    f = rng.uniform(0.1, 0.5, (3, 3))
    ph = rng.uniform(0, 2 * np.pi, (3, 3))
    rv = sum(np.sin(2 * np.pi * f[:, k] * t[:, None] + ph[:, k]) for k in range(3)) * 0.6
    if vertical:  # tilt the axis through the vertical twice
        rv = rv * 0.3 + np.stack([np.pi / 2 * np.sin(2 * np.pi * t / t[-1] * 2) ** 8, 0 * t, 0 * t], 1)
    q1 = Q.from_rotvec(rv)
    alpha = 0.8 * np.sin(2 * np.pi * 0.7 * t)
    q2t = Q.mul(q1, Q.from_axis_angle(AXIS, alpha))
    d = 0.4 + 0.05 * t if delta is None else delta(t)
    q2 = Q.mul(Q.rot_z(d), q2t)
    if noise:
        q1 = Q.normalize(Q.mul(q1, Q.from_rotvec(noise * rng.standard_normal((n, 3)))))
        q2 = Q.normalize(Q.mul(q2, Q.from_rotvec(noise * rng.standard_normal((n, 3)))))
    incl = np.arccos(np.abs(Q.rotate(q1, AXIS)[:, 2]))
    return Recording(t=t, quat1=q1, quat2=q2, axis1=AXIS, axis2=AXIS,
                     truth=Truth(angle=alpha, delta=Q.wrap_to_pi(d), axis_inclination=incl))


def test_recovers_noise_free_delta() -> None:
    rec = hinge_rec()
    est = HeadingSmoother(rate0_std=1e3).run(rec)
    assert est.info["converged"]
    assert np.max(np.abs(Q.wrap_to_pi(est.delta - rec.truth.delta))) < 1e-6
    assert np.max(np.abs(Q.wrap_to_pi(est.angle - rec.truth.angle))) < 1e-6
    np.testing.assert_allclose(est.info["rate"], 0.05, atol=1e-6)
    np.testing.assert_allclose(est.quat2, Q.mul(Q.rot_z(-est.delta), rec.quat2), atol=1e-15)


def test_wrap_around() -> None:
    rec = hinge_rec(delta=lambda t: 3.0 + 0.1 * t)  # crosses +pi
    est = HeadingSmoother(rate0_std=1e3).run(rec)
    assert np.max(np.abs(Q.wrap_to_pi(est.delta - rec.truth.delta))) < 1e-6
    assert np.all(np.abs(np.diff(est.info["delta_unwrapped"])) < 0.01)
    assert np.all(est.delta <= np.pi) and np.all(est.delta > -np.pi)


@pytest.mark.parametrize("drift", ["random_walk", "constant_velocity"])
def test_solvers_agree(drift: str) -> None:
    rec = hinge_rec(n=150, noise=0.02, vertical=True, delta=lambda t: 0.3 * np.sin(t))
    ests = {s: HeadingSmoother(solver=s, drift=drift, tol=1e-12).run(rec) for s in ("banded", "gtsam", "gtsam_lm")}
    ref = ests["banded"]
    for s in ("gtsam", "gtsam_lm"):
        np.testing.assert_allclose(ests[s].delta, ref.delta, atol=1e-8)
        np.testing.assert_allclose(ests[s].delta_std, ref.delta_std, rtol=1e-6)
        assert ests[s].info["final_error"] == pytest.approx(ref.info["final_error"], rel=1e-9)


def test_delta_std_equals_gtsam_marginals() -> None:
    rec = hinge_rec(n=80, noise=0.02)
    sm = HeadingSmoother(robust="cauchy")
    est = sm.run(rec)
    spec = sm._spec
    h1, h2 = horizontal_projections(rec.quat1, rec.quat2, AXIS, AXIS)
    # the inclination weighting, written out: sigma_k^2 = sigma^2 + tilt^2 (j1z^2 + j2z^2)
    jz = Q.rotate(rec.quat1, AXIS)[:, 2] ** 2 + Q.rotate(rec.quat2, AXIS)[:, 2] ** 2
    sc = spec.sigma / np.sqrt(spec.sigma**2 + sm.params.tilt_sigma**2 * jz)
    assert sm.params.tilt_sigma > 0 and sc.min() < 0.9
    h1, h2 = h1 * sc[:, None], h2 * sc[:, None]
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    h1_0, h2_0 = h1[0], h2[0]
    raw0 = np.arctan2(h2_0[1], h2_0[0]) - np.arctan2(h1_0[1], h1_0[0])
    g.add(state_prior_factor(0, [raw0, 0.0], spec.prior_std))
    noise = hinge_noise_model(spec.sigma, spec.robust, spec.k)
    for i in range(rec.n):
        v.insert(i, np.array([est.info["delta_unwrapped"][i], est.info["rate"][i]]))
        g.add(hinge_custom_factor(i, h1[i], h2[i], noise, dim=2))
        if i + 1 < rec.n:
            g.add(constant_velocity_factor(i, i + 1, rec.t[i + 1] - rec.t[i], spec.q_delta, spec.q_rate))
    m = gtsam.Marginals(g, v)
    std = np.sqrt([m.marginalCovariance(i)[0, 0] for i in range(rec.n)])
    np.testing.assert_allclose(est.delta_std, std, rtol=1e-6)


def test_fixed_lag_covering_recording_equals_batch() -> None:
    rec = hinge_rec(n=300, noise=0.02, vertical=True, delta=lambda t: 0.5 * np.sin(0.5 * t))
    b = HeadingSmoother().run(rec)
    f = FixedLagSmoother(lag=1e6).run(rec)
    assert f.info["n_final"] == 0
    np.testing.assert_allclose(f.delta, b.delta, atol=1e-9)
    np.testing.assert_allclose(f.delta_std, b.delta_std, rtol=1e-7)
    np.testing.assert_allclose(f.angle, b.angle, atol=1e-9)


def test_fixed_lag_step_equals_run() -> None:
    rec = hinge_rec(n=300, noise=0.02, vertical=True)
    q1 = np.array(rec.quat1)
    q1[100:110] = np.nan
    rec = rec.replace(quat1=q1)
    fl = FixedLagSmoother(lag=0.5)
    est = fl.run(rec)
    fl.reset(rec.axis1, rec.axis2)
    steps = [fl.step(t, a, c) for t, a, c in zip(rec.t, rec.quat1, rec.quat2)]
    w = fl.window()
    d = np.concatenate([s.final_delta for s in steps] + [w["delta"]])
    np.testing.assert_array_equal(d, est.delta)
    np.testing.assert_array_equal(np.concatenate([s.final_t for s in steps] + [w["t"]]), rec.t)
    np.testing.assert_array_equal([s.delta for s in steps], est.info["delta_newest"])
    fa = np.concatenate([s.final_angle for s in steps])
    np.testing.assert_array_equal(fa, est.angle[: fa.size])
    # finals arrive lag seconds late: the first one at t = 0.5 s
    first = next(i for i, s in enumerate(steps) if s.final_t.size)
    assert rec.t[first] == pytest.approx(0.5) and steps[first].final_t[0] == 0.0
    with pytest.raises(ValueError, match="expected t >"):
        fl.step(rec.t[-1], rec.quat1[-1], rec.quat2[-1])


def test_dropout_rows() -> None:
    rec = hinge_rec(n=500, noise=0.005)
    q2 = np.array(rec.quat2)
    q2[200:260] = np.nan
    q2[0:5] = np.nan
    rec_d = rec.replace(quat2=q2)
    for cls in (HeadingSmoother, FixedLagSmoother):
        est, full = cls().run(rec_d), cls().run(rec)
        assert np.all(np.isnan(est.angle[200:260])) and np.all(np.isnan(est.angle[:5]))
        assert np.all(np.isfinite(est.delta)) and np.all(np.isfinite(est.delta_std))
        assert rmse(est.delta, rec.truth.delta) < np.radians(0.5)
        # uncertainty grows inside the gap, against the same sample without the gap
        assert est.delta_std[230] > 1.3 * full.delta_std[230]


def test_all_dropout() -> None:
    rec = hinge_rec(n=20)
    nan = np.full((20, 4), np.nan)
    est = HeadingSmoother().run(rec.replace(quat1=nan))
    assert np.all(est.delta == 0.0) and np.all(np.isnan(est.angle))


def _near_vertical_case() -> Recording:
    try:
        import sim

        return sim.simulate(scenario="finger", disturbance="recorded", seed=1)
    except (ImportError, AttributeError):  # pragma: no cover - the simulation backend is optional here
        return hinge_rec(n=1500, rate=100.0, noise=0.003, vertical=True,
                         delta=lambda t: 0.6 * np.sin(0.4 * t) + 0.05 * t)


def test_near_vertical_smoother_beats_filter() -> None:
    rec = _near_vertical_case()
    tr = rec.truth
    f = split_rmse_deg(HeadingFilter().run(rec).angle, tr.angle, tr.axis_inclination)
    b = split_rmse_deg(HeadingSmoother().run(rec).angle, tr.angle, tr.axis_inclination)
    fl = split_rmse_deg(FixedLagSmoother().run(rec).angle, tr.angle, tr.axis_inclination)
    assert f["near_fraction"] > 0.02
    assert b["near_vertical"] < 0.5 * f["near_vertical"]
    assert fl["near_vertical"] < f["near_vertical"]
    assert b["all"] < f["all"]


@pytest.mark.parametrize(("kw", "msg"), [
    ({"sigma": 0.0}, r"invalid sigma=0.0 \(valid: \(0.0, inf\)\)"),
    ({"q_delta": -1.0}, "invalid q_delta=-1.0"),
    ({"q_rate": 0.0}, "invalid q_rate=0.0"),
    ({"robust": "tukey"}, 'invalid robust="tukey" \\(valid: none, huber, cauchy\\)'),
    ({"drift": "jerk"}, 'invalid drift="jerk"'),
    ({"solver": "cg"}, 'invalid solver="cg"'),
    ({"max_iter": 0}, "invalid max_iter=0"),
    ({"robust_k": -1.0}, "invalid robust_k=-1.0"),
    ({"angle_method": "eq12"}, 'invalid angle_method="eq12"'),
])
def test_params_validation(kw: dict, msg: str) -> None:
    with pytest.raises(ValueError, match=msg):
        HeadingSmoother(**kw)


def test_params_frozen_and_lag_validation() -> None:
    p = HeadingSmootherParams()
    with pytest.raises(AttributeError):
        p.sigma = 1.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        HeadingSmootherParams(0.1)  # type: ignore[misc]
    with pytest.raises(ValueError, match="invalid lag=-1"):
        FixedLagSmoother(lag=-1.0)
    HeadingSmoother(drift="random_walk", q_rate=0.0)  # q_rate unused by the random walk


def test_fixed_lag_angle_matches_core() -> None:
    rec = hinge_rec(n=200, noise=0.01)
    est = FixedLagSmoother().run(rec)
    np.testing.assert_allclose(est.angle, joint_angle(rec.quat1, rec.quat2, AXIS, AXIS, est.delta), atol=1e-12)
