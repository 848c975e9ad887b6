"""Dropouts with gyroscope odometry: the drift model bridges intervals without an odometry increment
with the orientation-only noise density (``q_delta_gap``), in every solver and in step() as in run()."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from estimators.fixed_lag import FixedLagSmoother
from estimators.graph.heading import interval_q_delta
from estimators.heading_smoother import HeadingSmoother, HeadingSmootherParams
from eval.metrics import rmse_deg
from factors.drift import Q_DELTA_DEFAULT, Q_DELTA_ODOMETRY
from factors.odometry import odometry_path

GAP = slice(900, 1300)  # 4 s at 100 Hz


def _dropout(rec, fields=("gyr1", "gyr2", "quat1", "quat2", "bias1", "bias2"), gap=GAP):
    kw = {}
    for f in fields:
        a = np.array(getattr(rec, f))
        a[gap] = np.nan
        kw[f] = a
    return rec.replace(**kw)


@pytest.fixture(scope="module")
def rec():
    return sim.simulate(disturbance="recorded", seed=0)


def test_odometry_path_marks_the_gaps(rec):
    r = _dropout(rec, ("gyr2",), slice(100, 110))
    U, gaps = odometry_path(r.quat1, r.gyr1, r.quat2, r.gyr2, r.t, r.bias1, r.bias2)
    # gyro sample k+1 covers interval k: samples 100..109 spoil intervals 99..108
    assert np.flatnonzero(gaps).tolist() == list(range(99, 109))
    assert np.all(np.diff(U)[gaps] == 0.0) and np.isfinite(U).all()


def test_interval_q_delta():
    spec = HeadingSmootherParams().graph_spec(odometry=True)
    q = interval_q_delta(spec, 5, np.array([False, True, False, True]))
    np.testing.assert_array_equal(q, [Q_DELTA_ODOMETRY, Q_DELTA_ODOMETRY, Q_DELTA_DEFAULT, Q_DELTA_ODOMETRY,
                                      Q_DELTA_DEFAULT])
    with pytest.raises(ValueError, match=r"expected gaps of shape \(4,\), got \(5,\)"):
        interval_q_delta(spec, 5, np.zeros(5, bool))
    assert HeadingSmootherParams(q_delta_gap=0.2).graph_spec(True).q_delta_gap == 0.2
    with pytest.raises(ValueError, match="invalid q_delta_gap=0.0"):
        HeadingSmootherParams(q_delta_gap=0.0)


def test_recovers_after_a_full_dropout(rec):
    """4 s without any sample: measured after the gap, batch 0.42 and fixed-lag 0.70 deg (2.15 and 3.61 deg
    when the gap kept the stiff odometry noise); uninterrupted 0.16 / 0.07 deg."""
    r = _dropout(rec)
    after = np.zeros(rec.n, bool)
    after[1300:1500] = True
    for est, bound in ((HeadingSmoother(), 0.6), (FixedLagSmoother(), 1.0)):
        e = est.run(r)
        assert np.isnan(e.angle[GAP]).all()
        assert rmse_deg(e.angle, rec.truth.angle, mask=after) < bound, type(est).__name__
    # a larger gap density lets the estimate move more freely across the gap
    d1 = HeadingSmoother().run(r).delta_std[GAP].max()
    d2 = HeadingSmoother(q_delta_gap=0.2).run(r).delta_std[GAP].max()
    assert d2 > 2 * d1


def test_gyroscope_gap_with_orientations(rec):
    """Gyroscopes missing for 4 s, orientations present: measured 0.93 deg in the gap (orientation-only
    smoother 0.98; with the stiff odometry noise in the gap 2.92)."""
    r = _dropout(rec, ("gyr1", "gyr2"))
    inside = np.zeros(rec.n, bool)
    inside[GAP] = True
    assert rmse_deg(HeadingSmoother().run(r).angle, rec.truth.angle, mask=inside) < 1.3


def test_solvers_agree_with_gaps(rec):
    r = _dropout(rec.slice(0, 400), gap=slice(150, 200))
    a = HeadingSmoother().run(r)
    b = HeadingSmoother(solver="gtsam").run(r)
    np.testing.assert_allclose(a.info["delta_unwrapped"], b.info["delta_unwrapped"], atol=1e-8)
    np.testing.assert_allclose(a.delta_std, b.delta_std, rtol=1e-6)


def test_fixed_lag_step_equals_run_with_gaps(rec):
    r = _dropout(rec.slice(0, 600), gap=slice(200, 260))
    fl = FixedLagSmoother(lag=0.5)
    est = fl.run(r)
    fl.reset(r.axis1, r.axis2)
    w1, w2 = r.gyr1 - r.bias1, r.gyr2 - r.bias2
    steps = [fl.step(t, a, b, g, h) for t, a, b, g, h in zip(r.t, r.quat1, r.quat2, w1, w2)]
    np.testing.assert_array_equal([s.delta for s in steps], est.info["delta_newest"])
    d = np.concatenate([s.final_delta for s in steps] + [fl.window()["delta"]])
    np.testing.assert_array_equal(d, est.delta)


def test_fixed_lag_covering_the_recording_equals_batch_with_gaps(rec):
    r = _dropout(rec.slice(0, 400), gap=slice(150, 200))
    a = HeadingSmoother().run(r)
    b = FixedLagSmoother(lag=100.0).run(r)
    np.testing.assert_allclose(b.info["delta_unwrapped"], a.info["delta_unwrapped"], atol=1e-8)
