"""JointGraphFixedLag: step equals run bitwise, causality, the whole-recording lag against the batch graph,
axes and lever arms given or identified from the calibration window, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from estimators import JointGraphFixedLag, JointGraphSmoother, estimate_hinge_axes
from estimators.joint_centre import estimate_joint_centre
from eval.metrics import rmse_deg
from imujoint import InputError, Recording
from imujoint import quat as Q
from sim.scenario import simulate

#: fixed densities and no identification: the fixed-lag and the batch graph then solve the same problem
FIXED = {"hinge_density": 3e-3, "joint_centre": "off", "axes": "given", "density_rounds": 0}


@pytest.fixture(scope="module")
def horizontal() -> Recording:
    return simulate("horizontal", disturbance=None, orientation="vqf6d", seed=1, duration=8.0)


@pytest.fixture(scope="module")
def knee_off() -> Recording:
    """A knee with the sensors mounted 5 deg off their nominal axes (the recording's axes are 5 deg wrong)."""
    return simulate("knee", disturbance=None, orientation=None, seed=2, es_deg=5.0, duration=8.0)


def _steps(f: JointGraphFixedLag, rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    f.reset(rec.axis1, rec.axis2)
    out = [f.step(rec.t[k], rec.gyr1[k], rec.acc1[k], rec.gyr2[k], rec.acc2[k]) for k in range(rec.n)]
    return np.array([o.angle for o in out]), np.stack([o.quat2 for o in out])


def test_step_equals_run_bitwise_with_the_calibration_window(knee_off: Recording) -> None:
    rec = knee_off.slice(0, 400)
    kw = {"lag": 0.5, "calibration": 1.5, "identify_axes": True}  # both identified at 1.5 s, inside the recording
    est = JointGraphFixedLag(**kw).run(rec)
    f = JointGraphFixedLag(**kw)
    ang, q2 = _steps(f, rec)
    np.testing.assert_array_equal(ang, est.angle)
    np.testing.assert_array_equal(q2, est.quat2)
    assert "identified" in est.info["axes_source"] and "calibration window" in est.info["axes_source"]
    assert "identified" in est.info["levers_source"]
    np.testing.assert_array_equal(f.sources()["hinge_axes"], est.info["hinge_axes"])


def test_causal_future_samples_do_not_change_past_outputs(knee_off: Recording) -> None:
    rec = knee_off.slice(0, 400)
    k0 = 237  # not a keyframe
    rng = np.random.default_rng(0)
    kw = {}
    for name in ("gyr1", "gyr2", "acc1", "acc2"):
        a = np.array(getattr(rec, name))
        a[k0 + 1:] += rng.normal(0.0, 0.5, a[k0 + 1:].shape)
        kw[name] = a
    p = {"lag": 1.0, "calibration": 1.0}
    a = JointGraphFixedLag(**p).run(rec)
    b = JointGraphFixedLag(**p).run(rec.replace(**kw))
    np.testing.assert_array_equal(a.angle[:k0 + 1], b.angle[:k0 + 1])  # bitwise up to the changed sample
    np.testing.assert_array_equal(a.quat1[:k0 + 1], b.quat1[:k0 + 1])
    assert np.abs(a.angle[k0 + 1:] - b.angle[k0 + 1:]).max() > 1e-3  # and the change does reach the outputs


def test_lag_of_the_whole_recording_approaches_the_batch_graph(horizontal: Recording) -> None:
    rec = horizontal
    batch = JointGraphSmoother(**FIXED).run(rec)
    f = JointGraphFixedLag(lag=100.0, calibration=0.0, graph=FIXED)
    newest = f.run(rec)
    w = f.window_estimate()  # the last window: the whole recording up to the last keyframe
    m = w["t"].size
    assert m >= rec.n - f.gp.keyframe_stride and w["t"][0] == rec.t[0]
    d = np.degrees(np.abs(Q.wrap_to_pi(w["angle"] - batch.angle[:m])))
    # measured: max 0.058 deg (the remaining difference: g, a running median online, the whole recording's
    # median in the batch; and the batch's cost_rtol stop); margin 2x
    assert d.max() < 0.12
    tr = rec.truth.angle
    # the smoothed window is as good as the batch (measured 0.046 against 0.056 deg), the newest-sample
    # estimates (causal, with the cold start) far worse (measured 9.1 deg, the first second 36 deg RMS)
    assert rmse_deg(w["angle"], tr[:m], remove_mean=True) < rmse_deg(batch.angle, tr, remove_mean=True) + 0.02
    assert rmse_deg(newest.angle, tr, remove_mean=True) > 1.0


def test_axes_and_lever_arms_from_a_calibration_recording_help(knee_off: Recording) -> None:
    calib = simulate("knee", disturbance=None, orientation=None, seed=2, es_deg=5.0, duration=20.0, warmup=40.0)
    a1, a2, _ = estimate_hinge_axes(calib, "gyro")  # offline, on another recording of the same mounting
    tr = knee_off.truth.angle
    nominal = JointGraphFixedLag(lag=1.0, calibration=0.0).run(knee_off)
    given = JointGraphFixedLag(lag=1.0, calibration=0.0, hinge_axes=(tuple(a1), tuple(a2))).run(knee_off)
    assert given.info["axes_source"] == "given (hinge_axes)"
    e_nom = rmse_deg(nominal.angle[200:], tr[200:], remove_mean=True)
    e_giv = rmse_deg(given.angle[200:], tr[200:], remove_mean=True)
    # measured after the first 2 s: the recording's axes (5 deg off) 2.48 deg, the identified ones 1.87;
    # bound: at least half the measured gain of 0.61 deg
    assert e_giv < e_nom - 0.3
    r1, r2, _ = estimate_joint_centre(calib, axes=(a1, a2))  # and the lever arms (the example of the docstring)
    both = JointGraphFixedLag(lag=1.0, calibration=0.0, hinge_axes=(tuple(a1), tuple(a2)),
                              graph={"lever1": tuple(r1), "lever2": tuple(r2)}).run(knee_off)
    assert both.info["levers_source"] == "given"
    # measured 1.06 deg (the joint-centre factor on, against none before 30 s); bound: half the gain of 0.81
    assert rmse_deg(both.angle[200:], tr[200:], remove_mean=True) < e_giv - 0.4


def test_bad_parameters_and_input() -> None:
    with pytest.raises(ValueError, match="hinge_axes"):
        JointGraphFixedLag(hinge_axes=((0, 1, 0),))
    with pytest.raises(ValueError, match="hinge_axes"):
        JointGraphFixedLag(hinge_axes=((0, 1, 0), (0, 0, 0)))
    with pytest.raises(ValueError, match="identify_axes"):
        JointGraphFixedLag(identify_axes=1)
    with pytest.raises(ValueError, match="calibration"):
        JointGraphFixedLag(calibration=-1.0)
    f = JointGraphFixedLag(calibration=0.0, graph={"joint_centre": "estimate"})
    with pytest.raises(InputError, match="calibration window"):
        f.reset([0, 1, 0], [0, 1, 0])
    with pytest.raises(InputError, match="lever arms"):
        JointGraphFixedLag(calibration=0.0, graph={"joint_centre": "on"}).reset([0, 1, 0], [0, 1, 0])
    with pytest.raises(InputError, match="both lever arms"):
        JointGraphFixedLag().reset([0, 1, 0], [0, 1, 0], [0.1, 0, 0], None)
    with pytest.raises(InputError, match="reset"):
        JointGraphFixedLag().sources()


def test_lag_table_of_a_short_simulation(monkeypatch: pytest.MonkeyPatch, horizontal: Recording) -> None:
    import eval.joint_graph_lag as L

    monkeypatch.setattr(L, "LAGS", (0.5,))
    r = L.method_errors(horizontal.slice(0, 600))
    assert set(r) == {"0.5", *L.PEERS}
    for key, (full, late, rate) in r.items():
        if key == "dfjimu_mekf" and not np.isfinite(full):
            continue  # the peer is not installed
        assert np.isfinite(full) and np.isfinite(late) and rate > 0
    assert r["graph"][0] < r["0.5"][0]  # the batch graph beats the cold-started online one
    text = L.format_table({"sim horizontal": [r]}, 1, "python -m eval.joint_graph_lag --runs 1")
    assert "| **sim horizontal** |" in text and "lag 0.5 s" in text and "from 5 s on" in text
