"""The evidence search's physical caps (a joint that is not a hinge), and its cheap evaluations against the
reference ones: the tilt chain's rescaled blocks against a fresh linearisation, the heading graph's one-step
evidence and per-interval drift terms against a full solve and the factors' rows."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from estimators import HeadingSmoother, RelativeSmoother
from estimators.graph.evidence import chain_terms, log_evidence, log_partition
from estimators.graph.heading import HeadingGraphParams, HeadingProblem
from estimators.graph.normal_equations import NormalEquations
from estimators.graph.relative import RelativeProblem
from estimators.tuning import (
    HEADING_CAPS,
    HeadingEvidence,
    Intervals,
    TiltChain,
    TuningWarning,
    heading_log_evidence,
    maximise,
    on_cap,
    tune_densities,
    unary_terms,
)
from eval.metrics import rmse_deg
from factors.tilt import TiltParams
from imujoint import quat as Q
from sim import simulate


def test_on_cap_rejects_an_evidence_rising_to_the_cap_not_an_optimum_below_it() -> None:
    bounds = {"a": (0.01, 1.0)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TuningWarning)
        rising = maximise(lambda v: math.log(v["a"]), {"a": 0.1}, bounds)
    assert on_cap(lambda v: math.log(v["a"]), rising, {"a": 1.0}) == ("a",)
    peak = lambda v: -math.log(v["a"] / 0.85) ** 2  # noqa: E731  (optimum 0.16 in log below the cap)
    near = maximise(peak, {"a": 0.1}, bounds)
    assert near.values["a"] == pytest.approx(0.85, rel=0.05)
    assert on_cap(peak, near, {"a": 1.0}) == ()
    # a flat stretch before the rise: the first sweep checks the interval's ends
    flat = lambda v: 1e-3 * max(0.0, math.log(v["a"] / 0.3))  # noqa: E731
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TuningWarning)
        res = maximise(flat, {"a": 0.05}, bounds)
    assert res.values["a"] == pytest.approx(1.0)


@pytest.mark.parametrize("model", ["tilt", "heading"])
def test_tilt_chain_rescaled_blocks_equal_a_fresh_linearisation(model: str) -> None:
    # the chain's rows evaluated once at unit densities and rescaled (TiltChain) against the factors' rows and
    # normal equations linearised afresh at each density (RelativeProblem), with dropouts and uneven intervals
    rng = np.random.default_rng(7)
    n = 300
    t = np.cumsum(rng.uniform(0.005, 0.02, n))
    b = rng.normal(size=(n, 3))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    a = b + 0.02 * rng.normal(size=(n, 3))
    a[[5, 6, 120]] = np.nan
    chain = TiltChain(t, a, b, 0.1)
    sel = {"tilt": [0, 1, 2], "heading": [2]}[model]
    for p in (TiltParams(0.03, 0.05, 0.02, 0.1), TiltParams(0.2, 0.001, 0.0003, 0.1)):
        ev, eps = chain.solve(p, model, temper=3.0)
        prob = RelativeProblem(t, a, b, p)
        R = prob.rows_at(np.zeros((n, 3)))
        k = np.arange(n)
        ne = NormalEquations(n, len(sel))
        ne.add(k, R.hr, J0=R.hJ[:, :, sel], w=R.hw)
        ne.add(k[:-1], R.dr[:, sel], J0=R.dJ0[:, sel][:, :, sel], J1=R.dJ1[:, sel][:, :, sel])
        ne.add(k[:1], R.pr[:, sel], J0=R.pJ[:, sel][:, :, sel])
        dx, dp = ne.solve(0.0)
        cost = 0.5 * float(np.sum(R.hr[R.hw > 0] ** 2)) + ne.model_change(dx, dp)
        ok = R.hw > 0
        norm = chain_terms(R, n, np.array(sel)) + unary_terms(np.full(int(ok.sum()), math.log(1 / p.sigma)), 3,
                                                               log_partition(3), 3.0)
        ref = log_evidence(ne, cost, norm)
        assert ev.log_evidence == pytest.approx(ref.log_evidence, abs=1e-7)
        np.testing.assert_allclose(eps[:, sel], dx, atol=1e-12)


def test_heading_step_evidence_and_interval_terms_equal_the_full_solve_and_the_rows() -> None:
    rng = np.random.default_rng(4)
    n = 600
    t = np.cumsum(rng.choice([0.01, 0.01, 0.01, 0.02], n))  # uneven intervals, repeated
    phi = 2 * np.pi * t / 5.0
    h1 = 0.7 * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    delta = 0.3 + np.cumsum(0.01 * np.sqrt(np.diff(t, prepend=t[0])) * rng.normal(size=n))
    v = h1 + 0.03 * rng.normal(size=(n, 2))
    c, s = np.cos(delta), np.sin(delta)
    h2 = np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], axis=1)
    j = np.array([0.0, -1.0, 0.0])
    up = lambda h: np.concatenate([h, np.sqrt(1 - np.sum(h ** 2, axis=1, keepdims=True))], axis=1)  # noqa: E731
    q1, q2 = Q.from_two_vectors(j, up(h1)), Q.from_two_vectors(j, up(h2))
    gaps = np.zeros(n - 1, bool)
    gaps[200:230] = True
    for drift in ("random_walk", "constant_velocity"):
        par = HeadingGraphParams(drift=drift, tilt_sigma=0.0, gyro_odometry="off")
        x0 = np.zeros((n, 1 if drift == "random_walk" else 2))
        x0[:, 0] = np.unwrap(np.arctan2(h2[:, 1], h2[:, 0]) - np.arctan2(h1[:, 1], h1[:, 0]))
        model = HeadingEvidence(t=t, q1=q1, q2e=q2, j1=j, j2=j, gaps=gaps, params=par, odometry=False, x=x0)
        vals = {"sigma": 0.05, "q_delta": 0.02}
        full = model.evidence(vals)  # a full solve: the state is the solution
        prob: HeadingProblem = model.last["problem"]
        # the drift and prior terms from one whitening per distinct interval equal those of the rows
        assert Intervals.of(t, gaps).terms(prob) == pytest.approx(chain_terms(prob.rows_at(model.x), n), abs=1e-8)
        _, log_w = model.problem(vals)
        rows_ev = heading_log_evidence(prob, model.x, model.last["info"].normal_equations, model.last["info"].cost,
                                       log_w, model.log_c)
        assert full.log_evidence == pytest.approx(rows_ev.log_evidence, abs=1e-8)
        # at the solution the one-step evidence of the search is the solved one; a step from a nearby density's
        # solution is within 1e-3 nats of a full solve (measured 1e-6 .. 1e-5)
        assert model.step(vals).log_evidence == pytest.approx(full.log_evidence, abs=1e-6)
        near = {"sigma": 0.06, "q_delta": 0.03}
        stepped = model.step(near).log_evidence
        assert stepped == pytest.approx(model.evidence(near).log_evidence, abs=1e-3)


def test_heading_problem_updated_in_place_equals_a_fresh_one() -> None:
    # the search's evaluations reuse one problem (its workspaces kept): updated to other inputs and densities, its
    # cost, normal equations and step equal those of a problem built fresh (bit for bit)
    rng = np.random.default_rng(5)
    n = 300
    t = np.arange(n) * 0.01
    h1 = rng.normal(size=(n, 2))
    h2 = rng.normal(size=(n, 2))
    h1[40] = np.nan
    gaps = np.zeros(n - 1, bool)
    gaps[100:120] = True
    x = np.stack([0.1 * np.cumsum(rng.normal(size=n)) * 0.01, 0.01 * rng.normal(size=n)], axis=1)
    p1 = HeadingGraphParams(sigma=0.05, q_delta=0.02, q_rate=0.003).graph_spec(True)
    p2 = HeadingGraphParams(sigma=0.2, q_delta=0.001, q_rate=0.03).graph_spec(True)
    reused = HeadingProblem(t, h1, h2, 0.3, p1, gaps)
    reused.linearize(x)
    reused.update(h2, h1, -0.2, p2)  # other inputs too (the inclination weighting moves them with sigma)
    fresh = HeadingProblem(t, h2, h1, -0.2, p2, gaps)
    (a, ca), (b, cb) = reused.linearize(x), fresh.linearize(x)
    assert ca == cb
    for name in ("H_diag", "H_off", "g_x"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert np.array_equal(a.solve(0.0)[0], b.solve(0.0)[0]) and a.logdet() == b.logdet()
    with pytest.raises(ValueError, match="dimension"):
        reused.update(h1, h2, 0.0, HeadingGraphParams(drift="random_walk").graph_spec(True))


def _ej_recording(ej_deg: float):
    return simulate("finger", seed=1, orientation="vqf6d", duration=12.0, warmup=5.0, rate=50.0, ej_deg=ej_deg)


def test_joint_play_rejects_the_tuned_densities_and_the_tilt_model() -> None:
    # EJ = 5 deg: the evidence asks for q_delta and tilt_q on their physical caps; measured on this recording
    # (seed 1, 12 s at 50 Hz): HeadingSmoother 0.234 deg (auto = defaults, rejected), RelativeSmoother default
    # 0.291, auto 0.213 (the heading-only model with the given densities on the recording's axes)
    rec = _ej_recording(5.0)
    err = lambda e: rmse_deg(e.angle, rec.truth.angle, remove_mean=True)  # noqa: E731
    with pytest.warns(TuningWarning, match="physical cap"):
        ha = HeadingSmoother(tune="auto").run(rec)
    hd = HeadingSmoother().run(rec)
    tun = ha.info["tuning"]
    assert tun["rejected"] == ("q_delta",) and tun["optimum"]["q_delta"] == pytest.approx(HEADING_CAPS["q_delta"],
                                                                                           rel=0.3)
    given = HeadingSmoother().params.graph_spec(True)
    assert tun["values"] == {"sigma": given.sigma, "q_delta": given.q_delta, "q_rate": given.q_rate}
    np.testing.assert_allclose(ha.angle, hd.angle, atol=1e-8)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TuningWarning)
        ra = RelativeSmoother(tune="auto").run(rec)
        rp = tune_densities(rec, "smoother_rel")
    assert ra.info["tuning"]["fallback"] == "given" and ra.info["model"] == "heading"
    assert "tilt_q" in ra.info["tuning"]["rejected"]
    np.testing.assert_allclose(ra.info["axes"][0], rec.axis1)
    # bounds: the 0.02 deg over the better of HeadingSmoother and the default RelativeSmoother
    assert err(ra) <= min(err(hd), err(RelativeSmoother().run(rec))) + 0.02
    # the offline step reproduces the fallback
    assert rp["identify_axes"] is False and rp["model"] == "heading"
    np.testing.assert_allclose(RelativeSmoother(**rp).run(rec).angle, ra.angle, atol=1e-6)


def test_a_hinge_keeps_its_tuned_densities_and_the_tilt_model() -> None:
    # the same recording without joint play: nothing on a cap (measured log Bayes factor tilt vs heading 30.7)
    rec = _ej_recording(0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TuningWarning)
        ha = HeadingSmoother(tune="auto").run(rec)
        ra = RelativeSmoother(tune="auto").run(rec)
    assert ha.info["tuning"]["rejected"] == ()
    assert ra.info["tuning"]["fallback"] is None and ra.info["model"] == "tilt"
    assert ra.info["tuning"]["rejected"] == () and ra.info["tuning"]["log_bayes_factor"] > 10
