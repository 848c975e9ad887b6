"""Real-data evaluation on the rig: the bundled trial, the qmt sign convention, all five shared trials."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import imujoint
from eval import rig
from eval.alignment import align_reference
from eval.metrics import rmse_deg
from imujoint.angles import joint_angle

DATA = Path(__file__).resolve().parent / "data"
FIXTURE = DATA / "data_1D_01.mat"
HAVE_QMT = importlib.util.find_spec("qmt") is not None
HAVE_DFJIMU = importlib.util.find_spec("dfjimu") is not None

# Measured with `python -m eval.rig` (offset-removed RMSE in deg, glitch samples excluded; docs/realdata.md).
# Each estimator's figure is an upper bound: the measured value plus MARGIN. qmt, the peer, is not written here:
# the tests that compare with it run it live.
MEASURED = {
    "data_1D_01": {"filter": 0.88, "mhe": 0.67, "smoother": 0.64,
                   "smoother_rel": 0.55, "graph": 0.47, "n_glitch": 8, "lag_ms": -9.04},
    "data_1D_02": {"filter": 0.64, "mhe": 0.48, "smoother": 0.45,
                   "smoother_rel": 0.35, "graph": 0.28, "n_glitch": 0, "lag_ms": -4.64},
    "data_1D_03": {"filter": 0.64, "mhe": 0.41, "smoother": 0.39,
                   "smoother_rel": 0.32, "graph": 0.26, "n_glitch": 0, "lag_ms": -7.22},
    "data_1D_04": {"filter": 0.75, "mhe": 0.55, "smoother": 0.52,
                   "smoother_rel": 0.39, "graph": 0.40, "n_glitch": 0, "lag_ms": -4.63},
    "data_1D_05": {"filter": 1.93, "mhe": 0.42, "smoother": 0.34,
                   "smoother_rel": 0.29, "graph": 0.28, "n_glitch": 0, "lag_ms": -2.53},
}
MARGIN = 0.02  # deg above the measured (two-decimal) figure: rounding plus platform-dependent last bits


@pytest.fixture(scope="module")
def fixture_row():
    return rig.evaluate_trial(FIXTURE, {"none": rig.angle_none, "filter": rig.angle_filter})


def test_fixture_counts(fixture_row):
    m = MEASURED["data_1D_01"]
    assert fixture_row["n_glitch"] == m["n_glitch"]
    assert fixture_row["lag_ms"] == pytest.approx(m["lag_ms"], abs=1.0)
    assert fixture_row["n"] == 3007


def test_fixture_filter_rmse(fixture_row):
    r = fixture_row["rmse"]
    assert r["filter"]["offset_removed"] < MEASURED["data_1D_01"]["filter"] + MARGIN  # measured 0.88
    # on this trial the filter's correction does not help (measured 0.88 vs 0.68 without); bound: 0.3 deg worse
    assert r["filter"]["offset_removed"] <= r["none"]["offset_removed"] + 0.3
    for name in ("none", "filter"):
        assert r[name]["offset_removed"] <= r[name]["raw"] + 1e-12


def test_fixture_timing_is_optimal(fixture_row):
    """Shifting the aligned reference by +-5 ms makes every method worse (the lag suits vqf orientations)."""
    for name, r in fixture_row["rmse"].items():
        for shift, by_method in fixture_row["shift_check"].items():
            assert by_method[name] > r["offset_removed"] + 0.1, (name, shift)


@pytest.fixture(scope="module")
def oriented():
    rec = imujoint.io.load(FIXTURE)
    aligned, al = align_reference(rec)
    return imujoint.orient(aligned, "vqf6d"), al


@pytest.mark.skipif(not HAVE_QMT, reason="qmt is not installed")
def test_qmt_sign_convention(oriented):
    """qmt's quat2Corr = Rz(deltaFilt) * quat2 is this project's Rz(-delta) * quat2 with delta = -deltaFilt.

    A known heading offset of E2 relative to E1 (quat2 -> Rz(d0) * quat2) must come back as delta ~ d0.
    """
    import qmt

    rec0, al = oriented
    d0 = 0.8  # rad
    rec = rec0.replace(quat2=imujoint.quat.mul(imujoint.quat.rot_z(d0), rec0.quat2))
    q2corr, _, delta_filt, _, _ = qmt.headingCorrection(rec.gyr1, rec.gyr2, rec.quat1, rec.quat2, rec.t, rec.axis1,
                                                        None, {"constraint": "1d_corr"})
    ours = rig.qmt_delta(rec)
    np.testing.assert_allclose(ours, -np.ravel(delta_filt), atol=0)
    a_ours = joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2, delta=ours)
    a_qmt = joint_angle(rec.quat1, q2corr, rec.axis1, rec.axis2)
    np.testing.assert_allclose(a_ours, a_qmt, atol=1e-9)
    # the offset is recovered with this project's sign (after qmt's start-up, 10 s)
    late = rec.t > 10.0
    d_base = rig.qmt_delta(rec0)[late]
    err = imujoint.quat.wrap_to_pi(ours[late] - d_base - d0)
    assert np.max(np.abs(err)) < 0.02
    ref, mask = rec.truth.angle, al.mask
    good = rmse_deg(a_ours, ref, mask=mask, remove_mean=True)
    wrong = rmse_deg(joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2, delta=-ours), ref, mask=mask,
                     remove_mean=True)
    # qmt itself, run live in the same test: our sign reproduces its angle (above) and its score
    assert good == pytest.approx(rmse_deg(a_qmt, ref, mask=mask, remove_mean=True), abs=1e-9)
    assert wrong > 10.0 * good
    # close to the paper's filter on the same data
    assert rmse_deg(a_ours, rig.angle_filter(rec), mask=mask, remove_mean=True) < 1.0


def test_qmt_missing_is_skipped_cleanly(oriented, monkeypatch):
    rec, _ = oriented
    monkeypatch.setitem(sys.modules, "qmt", None)  # import qmt -> ImportError
    with pytest.raises(rig.MethodUnavailable, match="qmt is not installed"):
        rig.angle_qmt(rec)
    row = rig.evaluate_trial(FIXTURE, {"none": rig.angle_none, "qmt": rig.angle_qmt})
    assert math.isnan(row["rmse"]["qmt"]["raw"])
    assert "qmt" in row["skipped"]
    assert "not evaluated" in rig.format_table([row])


def test_custom_method_rows_and_shape_check():
    zero = {"zero": lambda rec: np.zeros(rec.n)}
    row = rig.evaluate_trial(FIXTURE, zero)
    assert set(row["rmse"]) == {"zero"}
    bad = {"bad": lambda rec: np.zeros(3)}
    with pytest.raises(ValueError, match=r"expected a hinge angle of shape \(3007,\)"):
        rig.evaluate_trial(FIXTURE, bad)


def test_shared_dir_from_env(monkeypatch, tmp_path):
    monkeypatch.setenv("IMUJOINT_SHARED", str(tmp_path))
    assert rig.shared_dir() == tmp_path
    assert rig.trial_paths() == []
    monkeypatch.delenv("IMUJOINT_SHARED")
    assert rig.shared_dir() == Path(rig.__file__).resolve().parent.parent.parent / "shared"
    assert rig.trial_paths(DATA) == [FIXTURE]


def test_main_writes_document(tmp_path, capsys):
    out = tmp_path / "realdata.md"
    assert rig.main(["--shared", str(DATA), "--out", str(out)]) == 0
    text = out.read_text()
    assert f"python -m eval.rig --shared {DATA} --out {out}" in text
    assert "| data_1D_01 |" in text and "| **mean** |" in text
    assert "| data_1D_01 |" in capsys.readouterr().out
    assert rig.main(["--shared", str(tmp_path)]) == 2


def test_offline_orientation_document(tmp_path):
    """--orientation vqf6d_offline: the command and the orientation stage are named in the document."""
    out = tmp_path / "offline.md"
    methods = {"none": rig.angle_none, "smoother": rig.METHODS["smoother"]}
    rows = rig.rig_table([FIXTURE], methods, orientation="vqf6d_offline")
    online = rig.rig_table([FIXTURE], methods)
    # offline orientations are better for both (measured 0.59 / 0.51 vs 0.68 / 0.64 deg)
    for m in methods:
        assert rows[0]["rmse"][m]["offset_removed"] < online[0]["rmse"][m]["offset_removed"]
    assert rig.main(["--shared", str(DATA), "--orientation", "vqf6d_offline", "--out", str(out)]) == 0
    text = out.read_text()
    assert f"python -m eval.rig --shared {DATA} --orientation vqf6d_offline --out {out}" in text
    assert "vqf.offlineVQF" in text


# Measured with `python -m eval.rig --out docs/realdata.md` (orientations vqf6d_offline, what --orientation auto
# picks for the batch smoothers; offset-removed RMSE, deg, three decimals). Bound: measured + OFFLINE_MARGIN.
MEASURED_OFFLINE = {
    "smoother": [0.507, 0.320, 0.297, 0.392, 0.312],  # mean 0.366
    "smoother_rel": [0.485, 0.300, 0.286, 0.367, 0.267],  # mean 0.341
    "oracle": [0.454, 0.284, 0.270, 0.339, 0.237],  # mean 0.317
}
OFFLINE_MARGIN = 0.01  # deg: rounding of the three decimals plus platform differences of the solvers


@pytest.fixture(scope="module")
def five():
    """:func:`eval.rig.auto_tables` of the five shared trials (online and offline orientations), or a skip."""
    from conftest import shared_dir

    paths = rig.trial_paths(shared_dir())
    if len(paths) != 5:
        pytest.skip(f"expected the five data_1D_*.mat trials in {rig.rig_dir(shared_dir())}, found {len(paths)}")
    absent = {"qmt"} if not HAVE_QMT else set()
    absent |= {"dfjimu_map", "dfjimu_mekf"} if not HAVE_DFJIMU else set()
    methods = {k: v for k, v in rig.METHODS.items() if k not in absent}
    return rig.auto_tables(paths, methods), methods


def test_all_five_shared_trials(five):
    tables, methods = five
    rows = tables[rig.ORIENTATION]
    assert [r["trial"] for r in rows] == [*MEASURED, "mean"]
    for r in rows[:-1]:
        m = MEASURED[r["trial"]]
        assert r["n_glitch"] == m["n_glitch"], r["trial"]
        assert r["lag_ms"] == pytest.approx(m["lag_ms"], abs=1.0), r["trial"]
        for name in ("filter", "mhe", "smoother", "smoother_rel", "graph"):
            assert r["rmse"][name]["offset_removed"] < m[name] + MARGIN, (r["trial"], name)
    if HAVE_DFJIMU:
        # the raw-IMU joint graph against the live raw-IMU peer: better on every trial (measured by 0.17-0.81 deg)
        for r in rows[:-1]:
            assert r["rmse"]["graph"]["offset_removed"] < r["rmse"]["dfjimu_map"]["offset_removed"], r["trial"]
    mean = rows[-1]["rmse"]
    # the correction pays off on average (measured means 1.33 / 0.97 / 0.47 deg for none / filter / smoother)
    assert mean["filter"]["offset_removed"] < mean["none"]["offset_removed"]
    # the batch smoother: far better than the filter, not worse than no correction where the axis is often
    # vertical (1D_05), above the reference-delta oracle
    assert mean["smoother"]["offset_removed"] < mean["filter"]["offset_removed"] - 0.25
    r5 = rows[4]["rmse"]
    assert r5["smoother"]["offset_removed"] < r5["none"]["offset_removed"] - 0.2
    for r in rows[:-1]:
        assert r["rmse"]["oracle"]["offset_removed"] < r["rmse"]["smoother"]["offset_removed"]
    if HAVE_QMT:
        # against the live peer: qmt better than the paper's filter on average, the batch smoother within 0.03 deg
        # of qmt on every trial (measured: below it on every trial), the relative smoother better on every trial
        # (measured by 0.04-0.16 deg)
        assert mean["qmt"]["offset_removed"] < mean["filter"]["offset_removed"]
        for r in rows[:-1]:
            q = r["rmse"]["qmt"]["offset_removed"]
            assert r["rmse"]["smoother"]["offset_removed"] < q + 0.03, r["trial"]
            assert r["rmse"]["smoother_rel"]["offset_removed"] < q, r["trial"]


def test_five_shared_trials_offline_orientations(five):
    """The smoothers on the offline orientations (--orientation auto's choice for them): per trial below the
    measured figures + OFFLINE_MARGIN, and every smoother gains against the online orientations on every trial."""
    tables, _ = five
    off, on = tables[rig.OFFLINE_ORIENTATION], tables[rig.ORIENTATION]
    for name, measured in MEASURED_OFFLINE.items():
        got = [r["rmse"][name]["offset_removed"] for r in off[:-1]]
        assert np.all(np.array(got) < np.array(measured) + OFFLINE_MARGIN), (name, got)
        assert off[-1]["rmse"][name]["offset_removed"] == pytest.approx(np.mean(measured), abs=OFFLINE_MARGIN)
    for name in ("smoother", "smoother_rel", "filter", "mhe"):
        for a, b in zip(off[:-1], on[:-1]):
            assert a["rmse"][name]["offset_removed"] < b["rmse"][name]["offset_removed"], (name, a["trial"])
    # the best result of the table (README): the raw-IMU joint graph, offline initial values, mean 0.332 deg
    # (the relative smoother 0.341)
    best = min((r for r in off[-1]["rmse"] if r != "oracle"), key=lambda m: off[-1]["rmse"][m]["offset_removed"])
    assert best == "graph"
    text = rig.format_auto_summary(tables)
    assert "| **HeadingSmoother** | `vqf6d_offline` (offline, auto) |" in text
    assert "| HeadingSmoother, online, for comparison | `vqf6d` (online) |" in text
    assert "| **HeadingFilter** | `vqf6d` (online, auto) |" in text


def test_auto_orientation_follows_the_registry():
    """--orientation auto in the rig tables: the stage imujoint.orientation.auto_method gives the rig files."""
    from estimators.registry import METHODS, is_causal
    from imujoint.orientation import auto_method

    rec = imujoint.io.load(FIXTURE)
    for name in METHODS:
        assert rig.auto_orientation(name) == auto_method(rec, causal=is_causal(name)), name
    assert rig.auto_orientation("smoother") == "vqf6d_offline" and rig.auto_orientation("filter") == "vqf6d"


def test_auto_document_on_the_fixture(tmp_path):
    """The default (auto) document: both stages scored, auto's choice in bold, baselines with both."""
    out = tmp_path / "auto.md"
    methods = {"none": rig.angle_none, "filter": rig.angle_filter, "smoother": rig.METHODS["smoother"],
               "oracle": rig.angle_oracle}
    tables = rig.auto_tables([FIXTURE], methods)
    cmp = rig.format_fusion_comparison(tables)
    on, off = (tables[o][0]["rmse"] for o in (rig.ORIENTATION, rig.OFFLINE_ORIENTATION))
    # measured 0.882 / 0.591 (filter), 0.635 / 0.507 (smoother): bold where auto picks
    assert (f"| data_1D_01 | **{on['filter']['offset_removed']:.3f}** | {off['filter']['offset_removed']:.3f} | "
            f"{on['smoother']['offset_removed']:.3f} | **{off['smoother']['offset_removed']:.3f}** |") in cmp
    assert off["oracle"]["offset_removed"] < on["oracle"]["offset_removed"]  # the baseline with each stage
    assert rig.main(["--shared", str(DATA), "--out", str(out)]) == 0
    text = out.read_text()
    assert "## Results, orientations `vqf6d`" in text and "## Results, orientations `vqf6d_offline`" in text
    assert "Why the offline fusion for the smoothers" in text
