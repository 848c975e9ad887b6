"""Noise densities by maximum evidence: the evidence against dense and quadrature references, recovery of known
densities from data drawn from the model, the model choice of RelativeSmoother, the API."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy import integrate
from scipy.stats import multivariate_normal

from estimators import FixedLagSmoother, HeadingSmoother, RelativeSmoother
from estimators.graph.evidence import LOG_2PI, log_partition
from estimators.graph.heading import HeadingGraphParams, HeadingProblem
from estimators.graph.optimize import optimize
from estimators.tuning import (
    HeadingEvidence,
    TuningWarning,
    heading_log_evidence,
    maximise,
    tilt_evidence,
    tune_densities,
    tune_heading,
    tune_tilt,
)
from factors.robust import loss_weight, robust_code
from factors.tilt import TiltParams
from imujoint import quat as Q
from sim import simulate


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _skew(b: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -b[2], b[1]], [b[2], 0.0, -b[0]], [-b[1], b[0], 0.0]])


@pytest.mark.parametrize("model", ["tilt", "heading"])
def test_tilt_evidence_equals_dense_marginal_likelihood(model: str) -> None:
    # the tilt chain is linear-Gaussian: y_k = jE1 - jE2 = -[jE2]x eps_k + v_k, eps a random walk from a prior,
    # so the evidence is the density of N(0, C P C^T + sigma^2 I) at the stacked y (scipy, dense)
    rng = np.random.default_rng(3)
    n = 7
    t = np.cumsum(rng.uniform(0.01, 0.05, n))
    b = _unit(rng.normal(size=(n, 3)))
    a = b + 0.02 * rng.normal(size=(n, 3))
    a[4] = np.nan  # a dropout: no hinge factor there
    p = TiltParams(sigma=0.03, tilt_q=0.05, heading_q=0.02, prior_std=0.1)
    ev, eps = tilt_evidence(t, a, b, p, model)
    sel = [0, 1, 2] if model == "tilt" else [2]
    s = np.array([p.tilt_q, p.tilt_q, p.heading_q])[sel]
    d = len(sel)
    P = np.zeros((n * d, n * d))  # cov of the stacked eps (selected components)
    for j in range(n):
        for k in range(n):
            m = min(j, k)
            P[j * d:(j + 1) * d, k * d:(k + 1) * d] = np.diag(p.prior_std ** 2 + s ** 2 * (t[m] - t[0]))
    ok = [k for k in range(n) if np.isfinite(a[k]).all()]
    C = np.zeros((3 * len(ok), n * d))
    for i, k in enumerate(ok):
        C[3 * i:3 * i + 3, k * d:(k + 1) * d] = -_skew(b[k])[:, sel]
    y = np.concatenate([a[k] - b[k] for k in ok])
    dense = multivariate_normal(np.zeros(y.size), C @ P @ C.T + p.sigma ** 2 * np.eye(y.size)).logpdf(y)
    assert ev.log_evidence == pytest.approx(dense, abs=1e-8)
    # and the solution is the posterior mean
    mean = P @ C.T @ np.linalg.solve(C @ P @ C.T + p.sigma ** 2 * np.eye(y.size), y)
    np.testing.assert_allclose(eps[:, sel].reshape(-1), mean, atol=1e-10)


@pytest.mark.parametrize("robust", ["none", "huber", "cauchy"])
def test_log_partition_against_plane_quadrature(robust: str) -> None:
    code, k = robust_code(robust), {"none": 1.0, "huber": 1.345, "cauchy": 2.3849}[robust]
    val, _ = integrate.dblquad(lambda y, x: math.exp(-loss_weight(math.hypot(x, y), code, k)[0]),
                               -60, 60, -60, 60, epsabs=1e-10)
    assert log_partition(2, robust) == pytest.approx(math.log(val), abs=1e-5)
    assert log_partition(3, "none") == pytest.approx(1.5 * LOG_2PI)


def test_heading_evidence_against_quadrature() -> None:
    # nonlinear hinge factors on two states (random walk): Laplace's evidence against the integral of the
    # product of the factors' densities over (delta_0, delta_1), by quadrature; informative factors make
    # Laplace's approximation close (measured difference 2e-4 nats; bound 5e-3)
    rng = np.random.default_rng(1)
    t = np.array([0.0, 0.5])
    h1 = 0.8 * _unit(rng.normal(size=(2, 2)))
    d_true = np.array([0.3, 0.35])
    c, s = np.cos(d_true), np.sin(d_true)
    h2 = np.stack([c * h1[:, 0] - s * h1[:, 1], s * h1[:, 0] + c * h1[:, 1]], axis=1) + 0.02 * rng.normal(size=(2, 2))
    par = HeadingGraphParams(sigma=0.05, robust="none", drift="random_walk", q_delta=0.1, delta0_std=0.5)
    spec = par.graph_spec()
    prob = HeadingProblem(t, h1, h2, 0.2, spec)
    x, oi = optimize(prob, np.array([[0.3], [0.3]]), method="gn", tol=1e-12)
    ev = heading_log_evidence(prob, x, oi.normal_equations, oi.cost, np.full(2, math.log(1 / par.sigma)),
                              log_partition(2))
    lognorm = ev.log_normaliser

    def integrand(b: float, a: float) -> float:
        return math.exp(-prob.cost(np.array([[a], [b]])) + lognorm)

    lo, hi = x[:, 0] - 0.4, x[:, 0] + 0.4
    val, _ = integrate.dblquad(integrand, lo[0], hi[0], lo[1], hi[1], epsabs=0, epsrel=1e-9)
    assert ev.log_evidence == pytest.approx(math.log(val), abs=5e-3)


def _tilt_chain_data(rng: np.random.Generator, n: int, dt: float, p: TiltParams) -> tuple:
    t = dt * np.arange(n)
    eps = np.cumsum(np.array([p.tilt_q, p.tilt_q, p.heading_q]) * math.sqrt(dt) * rng.normal(size=(n, 3)), axis=0)
    ang = 2 * np.pi * t / 4.0  # the axis sweeps around, so every component of eps is seen
    b = _unit(np.stack([np.cos(ang), np.sin(ang), 0.8 * np.sin(0.37 * ang)], axis=1))
    a = b + np.cross(eps, b) + p.sigma * rng.normal(size=(n, 3))
    return t, a, b


def test_tilt_densities_recovered_from_data_of_the_model() -> None:
    # 60 s at 100 Hz drawn from the chain's own model; measured ratios estimate/true on seed 0: sigma 1.00,
    # tilt_q 1.10, heading_q 1.02 (seeds 0-4: 0.76-1.38, sigma within 2 %); bound: a factor 1.5
    true = TiltParams(sigma=0.01, tilt_q=0.003, heading_q=0.001, prior_std=0.1)
    t, a, b = _tilt_chain_data(np.random.default_rng(0), 6000, 0.01, true)
    with warnings.catch_warnings():
        warnings.simplefilter("error", TuningWarning)
        choice = tune_tilt(t, a, b, TiltParams(sigma=0.1, tilt_q=0.01, heading_q=0.0003, prior_std=0.1))
    assert choice.model == "tilt"
    for k in ("sigma", "tilt_q", "heading_q"):
        assert 1 / 1.5 < choice.values[k] / getattr(true, k) < 1.5, (k, choice.values[k])


def test_heading_densities_recovered_from_data_of_the_model() -> None:
    # a random-walk heading offset (q_delta 0.02 rad/sqrt(s)) seen through hinge residuals of std 0.05 for
    # 40 s at 100 Hz; measured estimate/true: sigma 1.00, q_delta 0.96; bound: a factor 1.5
    rng = np.random.default_rng(2)
    n, dt, sigma, q = 4000, 0.01, 0.05, 0.02
    t = dt * np.arange(n)
    delta = 0.4 + np.cumsum(q * math.sqrt(dt) * rng.normal(size=n))
    phi = 2 * np.pi * t / 5.0
    h1 = 0.7 * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    v = h1 + sigma * rng.normal(size=(n, 2))
    c, s = np.cos(delta), np.sin(delta)
    h2 = np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], axis=1)  # Rz(-delta) h2 = h1 + noise
    j = np.array([0.0, -1.0, 0.0])
    up = lambda h: np.concatenate([h, np.sqrt(1 - np.sum(h ** 2, axis=1, keepdims=True))], axis=1)  # noqa: E731
    q1, q2 = Q.from_two_vectors(j, up(h1)), Q.from_two_vectors(j, up(h2))
    par = HeadingGraphParams(drift="random_walk", robust="none", tilt_sigma=0.0, gyro_odometry="off")
    x0 = np.unwrap(np.arctan2(h2[:, 1], h2[:, 0]) - np.arctan2(h1[:, 1], h1[:, 0]))[:, None]
    model = HeadingEvidence(t=t, q1=q1, q2e=q2, j1=j, j2=j, gaps=None, params=par, odometry=False, x=x0)
    res = tune_heading(model)
    assert 1 / 1.5 < res.values["sigma"] / sigma < 1.5, res.values
    assert 1 / 1.5 < res.values["q_delta"] / q < 1.5, res.values
    assert res.log_evidence >= res.start_log_evidence


def test_maximise_warns_at_the_edge_of_the_range() -> None:
    with pytest.warns(TuningWarning, match="edge of the search range of a"):
        r = maximise(lambda v: -v["a"], {"a": 1.0}, {"a": (0.1, 10.0)})
    assert r.at_edge == ("a",)
    r = maximise(lambda v: -math.log(v["a"] / 2.0) ** 2, {"a": 1.0}, {"a": (0.1, 10.0)})
    assert r.values["a"] == pytest.approx(2.0, rel=0.05) and r.at_edge == ()


def _hinge_recording(tilt_deg: float):
    """The finger motion with orientations that carry heading drifts only (relative tilt exact) and, for
    ``tilt_deg`` > 0, a relative tilt drift of that amplitude on sensor 2 (periods of 7 s and 11 s)."""
    rec = simulate("finger", seed=0, orientation=None, duration=10.0, warmup=0.0, rate=50.0)
    t, tr = rec.t, rec.truth
    ez = np.array([0.0, 0.0, 1.0])
    q1 = Q.mul(Q.from_axis_angle(ez, 0.3 + 0.02 * t), tr.quat1)
    q2 = Q.mul(Q.from_axis_angle(ez, -0.5 + 0.3 * np.sin(0.2 * t)), tr.quat2)
    a = math.radians(tilt_deg)
    rv = np.stack([a * np.sin(2 * np.pi * t / 7.0), a * np.cos(2 * np.pi * t / 11.0), 0 * t], axis=1)
    return rec.replace(quat1=q1, quat2=Q.mul(Q.from_rotvec(rv), q2), gyr1=None, gyr2=None)


def test_relative_smoother_falls_back_without_tilt_error_and_not_with_a_tilt_drift() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TuningWarning)
        exact = RelativeSmoother(tune="auto").run(_hinge_recording(0.0))
        drift = RelativeSmoother(tune="auto").run(_hinge_recording(1.5))
    # measured log Bayes factors (tilt vs heading-only, tempered): -11.9 (exact) and 55.8 (drift); threshold 3
    assert exact.info["tuning"]["model"] == "heading" and exact.info["model"] == "heading"
    assert np.all(exact.info["eps"][:, :2] == 0.0)
    assert drift.info["tuning"]["model"] == "tilt" and drift.info["tuning"]["log_bayes_factor"] > 30
    assert drift.info["tilt_correction_deg"] > 0.2  # measured 0.34 deg RMS (the drift: 1.06 deg RMS per axis)


def test_tune_api_and_offline_step_for_the_fixed_lag_smoother() -> None:
    rec = simulate("finger", seed=1, orientation="vqf6d", duration=8.0, warmup=5.0, rate=50.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TuningWarning)
        est = HeadingSmoother(tune="auto").run(rec)
        tun = est.info["tuning"]
        assert set(tun["values"]) == {"sigma", "q_delta", "q_rate"}
        assert tun["log_evidence"] >= tun["start_log_evidence"] and tun["evaluations"] > 3
        assert est.info["params"]["sigma"] == tun["values"]["sigma"]
        off = HeadingSmoother(tune="off").run(rec)
        assert "tuning" not in off.info
        # the tuned densities given as parameters reproduce the tuned run
        again = HeadingSmoother(**tun["values"]).run(rec)
        np.testing.assert_allclose(again.angle, est.angle, atol=1e-6)
        params = tune_densities(rec, "fixed_lag", lag=0.5)
        assert params["lag"] == 0.5 and params["sigma"] == tun["values"]["sigma"]
        fl = FixedLagSmoother(**params).run(rec)
        assert np.isfinite(fl.angle).all()
        rel = RelativeSmoother(tune="auto").run(rec)
        rp = tune_densities(rec, "smoother_rel")
        assert rp["model"] == rel.info["model"] and set(rp["heading"]) == {"sigma", "q_delta", "q_rate"}
        np.testing.assert_allclose(RelativeSmoother(**rp).run(rec).angle, rel.angle, atol=1e-6)
    with pytest.raises(ValueError, match="tune"):
        HeadingSmoother(tune="yes")
    with pytest.raises(ValueError, match="tune"):
        RelativeSmoother(tune=True)


def test_correlation_length_of_white_and_ar1_residuals() -> None:
    # integrated autocorrelation time of an AR(1) series: (1 + phi) / (1 - phi) = 19 for phi = 0.9; white: 1.
    # measured 16.9 (AR(1), 20,000 samples, two components; Sokal's window truncates the sum, biased low) and
    # 1.0 (white); bounds 20 %, and [1, 1.2]
    from estimators.graph.evidence import correlation_length

    rng = np.random.default_rng(5)
    e = rng.normal(size=(20000, 2))
    x = np.zeros_like(e)
    for k in range(1, e.shape[0]):
        x[k] = 0.9 * x[k - 1] + e[k]
    assert correlation_length(x) == pytest.approx(19.0, rel=0.2)
    assert 1.0 <= correlation_length(e) < 1.2
    valid = np.ones(e.shape[0], bool)
    valid[::3] = False
    assert 1.0 <= correlation_length(e, valid) < 1.2
