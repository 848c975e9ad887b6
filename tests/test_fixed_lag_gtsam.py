"""The moving horizon on gtsam's IncrementalFixedLagSmoother against the exact windowed solve."""

import pytest

import sim
from estimators import FixedLagSmoother, GtsamFixedLagSmoother, HeadingSmoother
from eval.metrics import rmse_deg


@pytest.fixture(scope="module")
def rec():
    return sim.simulate(disturbance="recorded", seed=2).slice(0, 500)


def test_agrees_with_the_exact_window(rec):
    g = GtsamFixedLagSmoother(lag=0.5).run(rec)
    f = FixedLagSmoother(lag=0.5).run(rec)
    assert rmse_deg(g.info["delta_newest"], f.info["delta_newest"]) < 0.01
    assert rmse_deg(g.delta, f.delta) < 0.1
    assert abs(rmse_deg(g.angle, rec.truth.angle) - rmse_deg(f.angle, rec.truth.angle)) < 0.05


def test_lag_covering_the_recording_is_the_batch_solution(rec):
    short = rec.slice(0, 250)
    g = GtsamFixedLagSmoother(lag=1e3, relinearize_threshold=1e-6).run(short)
    b = HeadingSmoother().run(short)
    assert rmse_deg(g.delta, b.delta) < 0.01


def test_params_validation():
    with pytest.raises(ValueError, match=r"invalid lag=0.0 \(valid: \(0.0, inf\)\)"):
        GtsamFixedLagSmoother(lag=0.0)
