"""The incremental fixed-lag window against independent references.

References that stay in the repository: the full Gauss-Newton re-solve of the window per sample on the
generic core (``solver="reference"``), the batch smoother (a lag covering the recording; the batch
smoother on every prefix of the recording for a short lag), and a dense numpy solve of a window.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import imujoint
import sim
from estimators.fixed_lag import FixedLagSmoother
from estimators.graph import heading_window as hw
from estimators.heading_smoother import HeadingSmoother
from imujoint import quat as Q

FIXTURE = Path(__file__).resolve().parent / "data" / "data_1D_01.mat"
LINEAR = {"robust": "none", "drift": "random_walk"}  # no M-estimator, linear drift: the hinge alone is nonlinear
TOL = 1e-10  # the Gauss-Newton tolerance (rad) of the defaults: relin_tol=TOL relinearises to the optimum


def _rms_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.mean(Q.wrap_to_pi(a - b) ** 2))))


def _max_rad(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(Q.wrap_to_pi(a - b))))


@pytest.fixture(scope="module")
def disturbed() -> imujoint.Recording:
    """A simulated finger run with the recorded disturbance (orientations and gyroscopes), 12 s at 100 Hz."""
    return sim.simulate(disturbance="recorded", seed=2, duration=12.0, warmup=5.0)


@pytest.fixture(scope="module")
def approximate() -> imujoint.Recording:
    """An approximate hinge: 10 deg sensor-to-segment and 10 deg joint-constraint errors (large hinge residuals)."""
    return sim.simulate(disturbance="recorded", seed=0, es_deg=10.0, ej_deg=10.0, duration=12.0, warmup=5.0)


@pytest.fixture(scope="module")
def rig_trial() -> imujoint.Recording:
    """The bundled rig trial (1D_01, 50 Hz, vqf 6D orientations), first 1500 samples."""
    from eval.rig import prepare_trial

    return prepare_trial(FIXTURE)[2].slice(0, 1500)


# bounds (rad): the linear configuration as the issue states it (measured 3.6e-10); elsewhere the re-solve
# itself stops on its relative cost decrease (1e-12) where Gauss-Newton converges slowly (a large hinge
# residual in the disturbance), which leaves up to about 1e-9 (measured 6.2e-10 default, 1.5e-9 without
# odometry, 1.2e-9 Cauchy); and the incremental window relinearised to 1e-13 gives the same difference.
@pytest.mark.parametrize(("cfg", "bound"), [(LINEAR, 1e-9), ({}, 3e-9), ({"gyro_odometry": "off"}, 3e-9),
                                            ({"robust": "cauchy"}, 3e-9)],
                         ids=["linear", "default", "no-odometry", "cauchy"])
def test_relinearised_to_tolerance_equals_reference(disturbed, cfg, bound) -> None:
    """relin_tol at the Gauss-Newton tolerance: every window at its optimum, as the full re-solve per sample."""
    ref = FixedLagSmoother(solver="reference", **cfg).run(disturbed)
    inc = FixedLagSmoother(relin_tol=TOL, **cfg).run(disturbed)
    assert _max_rad(inc.delta, ref.delta) < bound
    assert _max_rad(inc.info["delta_newest"], ref.info["delta_newest"]) < bound
    np.testing.assert_allclose(inc.delta_std, ref.delta_std, rtol=1e-7)
    np.testing.assert_allclose(inc.angle, ref.angle, atol=bound)


@pytest.mark.parametrize("cfg", [{}, LINEAR], ids=["default", "linear"])
def test_default_relinearisation_within_bound_of_reference(disturbed, approximate, rig_trial, cfg) -> None:
    """The default relin_tol: within 0.002 deg RMS of the full re-solve (simulation and the rig trial)."""
    for rec in (disturbed, approximate, rig_trial):
        ref = FixedLagSmoother(solver="reference", **cfg).run(rec)
        inc = FixedLagSmoother(**cfg).run(rec)
        # measured (python -m eval.fixed_lag_agreement and these recordings): final estimates <= 1.8e-4 deg RMS,
        # newest <= 2.1e-4; bound 0.002
        assert _rms_deg(inc.delta, ref.delta) < 0.002
        assert _rms_deg(inc.info["delta_newest"], ref.info["delta_newest"]) < 0.002
        # largest single deviation: measured <= 1.5e-3 deg (20 deg hinge model errors), 4e-4 here; bound 0.005
        assert np.degrees(_max_rad(inc.delta, ref.delta)) < 0.005
        np.testing.assert_allclose(inc.delta_std, ref.delta_std, rtol=1e-3)


@pytest.mark.parametrize("cfg", [{}, LINEAR, {"gyro_odometry": "off"}], ids=["default", "linear", "no-odometry"])
def test_lag_covering_recording_equals_batch(disturbed, cfg) -> None:
    rec = disturbed.slice(0, 600)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # shorter than the lag
        f = FixedLagSmoother(lag=1e6, **cfg).run(rec)
    b = HeadingSmoother(**cfg).run(rec)
    assert f.info["n_final"] == 0
    # measured: 1e-12 .. 3e-11 rad
    assert _max_rad(f.delta, b.delta) < 1e-9
    np.testing.assert_allclose(f.delta_std, b.delta_std, rtol=1e-7)


def test_short_lag_against_batch_on_prefixes(disturbed) -> None:
    """The estimate made final at sample k is the batch smoother's on samples 0..k (up to the linearisation
    of the marginalised hinge factors at their final estimates, which the batch smoother re-solves)."""
    rec = disturbed.slice(0, 400)
    lag = 0.3
    est = FixedLagSmoother(lag=lag, relin_tol=TOL, **LINEAR).run(rec)
    for k in (60, 150, 399):
        i = int(np.flatnonzero(rec.t <= rec.t[k] - lag + 1e-9)[-1])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            b = HeadingSmoother(**LINEAR).run(rec.slice(0, k + 1))
        # measured: 2e-6 .. 1e-5 rad (the marginalised factors stay linearised at the final estimates)
        assert abs(Q.wrap_to_pi(est.delta[i] - b.delta[i])) < 1e-4


def test_window_against_dense_solve(disturbed) -> None:
    """A window of the incremental smoother (relinearised to the tolerance) is the minimiser of its own problem:
    the dense normal equations of its hinge (through the same factor rows), drift and prior give a zero step."""
    from estimators.graph.heading import chain_rows, interval_q_delta
    from factors.rows import alloc_rows

    rec = disturbed.slice(0, 40)
    fl = FixedLagSmoother(lag=1e6, relin_tol=TOL, **LINEAR)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = fl.run(rec)
    # the problem of the whole window (nothing was made final): dense Gauss-Newton from its estimate
    n = rec.n
    W = fl._W[:n]
    x = est.info["delta_unwrapped"][:, None] - est.info["odometry"][:, None]
    spec = fl._spec
    rows = alloc_rows(n, 1, 2)
    h1, h2 = W[:, [hw.H1X, hw.H1Y]].copy(), W[:, [hw.H2X, hw.H2Y]].copy()
    qd = interval_q_delta(spec, n, None)
    qd[1:] = W[1:, hw.QD]
    prior_R = np.diag(1.0 / np.asarray(spec.prior_std))
    chain_rows(np.ascontiguousarray(x), n, W[:, hw.T].copy(), h1, h2, qd, spec.hinge, spec.drift,
               np.array([W[0, hw.XP0]]), prior_R, rows)
    J = np.zeros((2 * n + (n - 1) + 1, n))
    r = np.zeros(J.shape[0])
    sw = np.sqrt(rows.hw)
    for i in range(n):
        J[2 * i:2 * i + 2, i] = sw[i] * rows.hJ[i, :, 0]
        r[2 * i:2 * i + 2] = sw[i] * rows.hr[i]
    for i in range(n - 1):
        J[2 * n + i, i], J[2 * n + i, i + 1] = rows.dJ0[i, 0, 0], rows.dJ1[i, 0, 0]
        r[2 * n + i] = rows.dr[i, 0]
    J[-1, 0], r[-1] = rows.pJ[0, 0, 0], rows.pr[0, 0]
    step = np.linalg.lstsq(J, -r, rcond=None)[0]
    assert np.max(np.abs(step)) < 1e-9  # measured 1e-12
    cov = np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(est.delta_std, np.sqrt(np.diag(cov)), rtol=1e-7)


@pytest.mark.parametrize("solver", ["incremental", "reference"])
def test_step_equals_run_with_window_growth(solver) -> None:
    """1 kHz with a 0.2 s lag: the window outgrows its first allocation (run and step grow it); with a dropout."""
    rec = sim.simulate(disturbance="recorded", seed=4, duration=1.0, warmup=2.0, rate=1000.0)
    q1 = np.array(rec.quat1)
    q1[300:320] = np.nan
    rec = rec.replace(quat1=q1)
    w1, w2 = rec.gyr1 - rec.bias1, rec.gyr2 - rec.bias2
    fl = FixedLagSmoother(lag=0.2, solver=solver)
    est = fl.run(rec)
    fl.reset(rec.axis1, rec.axis2)
    steps = [fl.step(t, a, b, g, h) for t, a, b, g, h in zip(rec.t, rec.quat1, rec.quat2, w1, w2)]
    w = fl.window()
    np.testing.assert_array_equal(np.concatenate([s.final_delta for s in steps] + [w["delta"]]), est.delta)
    np.testing.assert_array_equal(np.concatenate([s.final_delta_std for s in steps] + [w["delta_std"]]),
                                  est.delta_std)
    fa = np.concatenate([s.final_angle for s in steps])
    np.testing.assert_array_equal(fa, est.angle[:fa.size])
    np.testing.assert_array_equal([s.delta for s in steps], est.info["delta_newest"])
    np.testing.assert_array_equal([s.angle for s in steps], est.info["angle_newest"])


def test_relinearisation_counts_and_lag_zero(disturbed) -> None:
    """The counters say how much relinearisation the default threshold costs; lag 0 is the iterated filter."""
    fl = FixedLagSmoother()
    fl.run(disturbed)
    c = fl._ctr
    assert c[hw.C_RELIN] > 0 and c[hw.C_SWEEPS] < disturbed.n  # fewer sweeps than samples
    z = FixedLagSmoother(lag=0.0).run(disturbed)
    np.testing.assert_array_equal(z.delta, z.info["delta_newest"])
    zr = FixedLagSmoother(lag=0.0, solver="reference", relin_tol=TOL).run(disturbed)
    assert _max_rad(z.delta, zr.delta) < 1e-4


@pytest.mark.parametrize(("kw", "msg"), [
    ({"solver": "dense"}, 'invalid solver="dense" \\(valid: incremental, reference\\)'),
    ({"relin_tol": 0.0}, r"invalid relin_tol=0.0"),
    ({"relin_tol": float("nan")}, r"invalid relin_tol=nan"),
])
def test_params(kw, msg) -> None:
    with pytest.raises(ValueError, match=msg):
        FixedLagSmoother(**kw)
