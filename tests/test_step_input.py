"""Online ``step`` input handling: validation as strict as ``Recording``, dropouts, continuing after ``run``."""

from __future__ import annotations

import math

import numpy as np
import pytest

import sim
from estimators import HeadingFilter
from estimators.fixed_lag import FixedLagSmoother
from estimators.heading_smoother import HeadingSmoother
from estimators.registry import METHODS, REFERENCE_ONLY, make
from imujoint.recording import InputError


@pytest.fixture(scope="module")
def rec():
    return sim.simulate(disturbance="recorded", seed=3).slice(0, 400)


def _started(est, rec):
    est.reset(rec.axis1, rec.axis2)
    est.step(rec.t[0], rec.quat1[0], rec.quat2[0])
    return est


@pytest.mark.parametrize("cls", [HeadingFilter, FixedLagSmoother])
@pytest.mark.parametrize("q, msg", [
    ([1.0, np.nan, 0.0, 0.0], "all finite or all NaN"),
    ([np.inf, 0.0, 0.0, 0.0], "all finite or all NaN"),
    ([5.0, 0.0, 0.0, 0.0], "unit quaternion .* got norm 5"),
    ([0.0, 0.0, 0.0, 0.0], "got norm 0"),
    ([1.0, 0.0, 0.0], r"quat1 of shape \(4,\), got shape \(3,\)"),
    (["a", 0, 0, 0], "quat1 as 4 real numbers"),
])
def test_step_rejects_bad_quaternions(cls, rec, q, msg):
    est = _started(cls(), rec)
    before = est.step(rec.t[1], rec.quat1[1], rec.quat2[1]).delta
    with pytest.raises(InputError, match=msg):
        est.step(rec.t[2], q, rec.quat2[2])
    # the estimator is unharmed: the next valid sample is processed normally
    after = est.step(rec.t[2], rec.quat1[2], rec.quat2[2]).delta
    assert math.isfinite(before) and math.isfinite(after)


@pytest.mark.parametrize("cls", [HeadingFilter, FixedLagSmoother])
@pytest.mark.parametrize("t0", [math.nan, math.inf, "0.0", True])
def test_step_rejects_bad_first_time(cls, rec, t0):
    est = cls()
    est.reset(rec.axis1, rec.axis2)
    with pytest.raises(InputError, match="t"):
        est.step(t0, rec.quat1[0], rec.quat2[0])
    assert math.isfinite(est.step(rec.t[0], rec.quat1[0], rec.quat2[0]).delta)


@pytest.mark.parametrize("cls", [HeadingFilter, FixedLagSmoother])
def test_time_must_increase_across_dropouts(cls, rec):
    est = _started(cls(), rec)
    est.step(0.5, [np.nan] * 4, [np.nan] * 4)
    with pytest.raises(InputError, match=r"expected t > 0.5"):
        est.step(0.2, rec.quat1[1], rec.quat2[1])


@pytest.mark.parametrize("cls", [HeadingFilter, FixedLagSmoother])
def test_step_normalises_like_recording(cls, rec):
    """Quaternions within QUAT_TOL of unit norm: step normalises them exactly as Recording does."""
    scale = 1.0 + 0.008 * np.sin(np.arange(rec.n))[:, None]
    q1, q2 = rec.quat1 * scale, rec.quat2 * scale[::-1]
    # orientations only, as the steps below get no gyroscopes
    ref = cls().run(rec.replace(quat1=q1, quat2=q2, gyr1=None, gyr2=None, bias1=None, bias2=None))
    est = cls()
    est.reset(rec.axis1, rec.axis2)
    newest = [est.step(t, a, b).delta for t, a, b in zip(rec.t, q1, q2)]
    expect = ref.info["delta_newest"] if cls is FixedLagSmoother else ref.delta
    np.testing.assert_array_equal(newest, expect)


def test_fixed_lag_step_gyro_validation(rec):
    est = _started(FixedLagSmoother(), rec)
    with pytest.raises(InputError, match="gyr1 all finite or all NaN"):
        est.step(rec.t[1], rec.quat1[1], rec.quat2[1], [0.0, np.nan, 0.0], rec.gyr2[1])
    with pytest.raises(InputError, match=r"gyr2 of shape \(3,\)"):
        est.step(rec.t[1], rec.quat1[1], rec.quat2[1], rec.gyr1[1], [0.0, 0.0])


def test_filter_step_continues_after_run(rec):
    whole = HeadingFilter().run(rec).delta
    f = HeadingFilter()
    f.run(rec.slice(0, 250))
    cont = [f.step(t, a, b).delta for t, a, b in zip(rec.t[250:], rec.quat1[250:], rec.quat2[250:])]
    np.testing.assert_array_equal(cont, whole[250:])


def test_fixed_lag_step_continues_after_run(rec):
    """run() on the first part, then step() through the rest: the same estimates as run() on the whole."""
    w1, w2 = rec.gyr1 - rec.bias1, rec.gyr2 - rec.bias2
    whole = FixedLagSmoother(lag=0.5).run(rec)
    fl = FixedLagSmoother(lag=0.5)
    first = fl.run(rec.slice(0, 250))
    steps = [fl.step(t, a, b, g, h) for t, a, b, g, h in
             zip(rec.t[250:], rec.quat1[250:], rec.quat2[250:], w1[250:], w2[250:])]
    final_t = np.concatenate([s.final_t for s in steps])
    final_d = np.concatenate([s.final_delta for s in steps])
    n_first = first.info["n_final"]
    np.testing.assert_array_equal(final_t, rec.t[n_first:n_first + final_t.size])
    np.testing.assert_allclose(final_d, whole.delta[n_first:n_first + final_d.size], atol=1e-9)
    np.testing.assert_allclose([s.delta for s in steps], whole.info["delta_newest"][250:], atol=1e-9)
    w = fl.window()
    np.testing.assert_allclose(w["delta"], whole.delta[-w["t"].size:], atol=1e-9)


@pytest.mark.parametrize("cls", [HeadingSmoother, FixedLagSmoother])
def test_all_nan_gyros_mean_no_odometry(cls, rec):
    """gyro_odometry="auto" with gyroscopes that never have a valid sample: as without gyroscopes."""
    nan = np.full((rec.n, 3), np.nan)
    without = cls().run(rec.replace(gyr1=None, gyr2=None, bias1=None, bias2=None))
    with_nan = cls().run(rec.replace(gyr1=nan, gyr2=nan, bias1=None, bias2=None))
    np.testing.assert_array_equal(with_nan.delta, without.delta)


@pytest.mark.parametrize("kw, msg", [
    ({"sigma": "0.1"}, r"invalid sigma='0.1' \(valid: a real number in \(0.0, inf\), got str\)"),
    ({"sigma": None}, "invalid sigma=None .*got NoneType"),
    ({"sigma": np.array([0.1, 0.2])}, "invalid sigma=.*got ndarray"),
    ({"sigma": True}, "invalid sigma=True .*got bool"),
    ({"max_iter": True}, "invalid max_iter=True"),
])
def test_parameter_types(kw, msg):
    with pytest.raises(ValueError, match=msg):
        HeadingSmoother(**kw)


def test_info_method_is_the_registry_name(rec):
    for name in METHODS:
        if name in REFERENCE_ONLY:
            continue
        assert make(name).run(rec).info["method"] == name


def test_gtsam_lm_reports_non_convergence(rec):
    short = rec.slice(0, 200)
    assert HeadingSmoother(solver="gtsam_lm", max_iter=1).run(short).info["converged"] is False
    assert HeadingSmoother(solver="gtsam_lm").run(short).info["converged"] is True
