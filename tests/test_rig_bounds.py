"""Error breakdown and interpolation bounds on the rig: the bundled trial, then all five shared trials."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from eval import rig, rig_bounds
from eval.metrics import angle_error, rmse_deg
from imujoint import quat as Q
from imujoint.angles import joint_angle

DATA = Path(__file__).resolve().parent / "data"
FIXTURE = DATA / "data_1D_01.mat"

# Measured with `python -m eval.rig_bounds` (deg): per trial the smoother, the oracle and the
# interpolation bounds with the reference offset known where the axis is > 75 / 60 / 45 deg from vertical,
# and (rt) the smoother on the orientations' headings with the reference's tilt.
MEASURED = {
    "data_1D_01": {"smoother": 0.635, "oracle": 0.596, 75.0: 0.621, 60.0: 0.620, 45.0: 0.604, "rt": 0.161},
    "data_1D_02": {"smoother": 0.453, "oracle": 0.435, 75.0: 0.450, 60.0: 0.439, 45.0: 0.437, "rt": 0.096},
    "data_1D_03": {"smoother": 0.386, "oracle": 0.374, 75.0: 0.383, 60.0: 0.375, 45.0: 0.374, "rt": 0.097},
    "data_1D_04": {"smoother": 0.517, "oracle": 0.449, 75.0: 0.473, 60.0: 0.459, 45.0: 0.456, "rt": 0.153},
    "data_1D_05": {"smoother": 0.337, "oracle": 0.261, 75.0: 0.354, 60.0: 0.326, 45.0: 0.330, "rt": 0.161},
}


@pytest.fixture(scope="module")
def trial():
    return rig_bounds.oriented_trial(FIXTURE)


@pytest.fixture(scope="module")
def fixture_row():
    return rig_bounds.trial_bounds(FIXTURE)


def test_known_everywhere_is_the_oracle(trial):
    rec, mask = trial
    d = rig_bounds.interpolated_reference_delta(rec, mask)
    ref = rig.reference_delta(rec)
    ok = mask & np.isfinite(ref)
    assert np.max(np.abs(np.angle(np.exp(1j * (d[ok] - ref[ok]))))) < 1e-12
    assert np.all(np.isfinite(d))  # glitches and gaps are bridged


def test_interpolation_is_linear_between_known_samples(trial):
    rec, mask = trial
    known = np.zeros(rec.n, bool)
    i, j = 100, 300
    known[[i, j]] = True
    d = rig_bounds.interpolated_reference_delta(rec, known)
    ref = np.unwrap(rig.reference_delta(rec)[[i, j]])
    mid = (i + j) // 2
    expect = ref[0] + (ref[1] - ref[0]) * (rec.t[mid] - rec.t[i]) / (rec.t[j] - rec.t[i])
    assert d[mid] == pytest.approx(expect, abs=1e-12)
    assert d[0] == pytest.approx(ref[0], abs=1e-12) and d[-1] == pytest.approx(ref[1], abs=1e-12)


def test_nothing_known_is_an_error(trial):
    rec, _ = trial
    with pytest.raises(ValueError, match="at least one known sample"):
        rig_bounds.interpolated_reference_delta(rec, np.zeros(rec.n, bool))


def test_inclination_bias_fit(trial):
    """eq. (8) on the bundled trial: biased by about +0.9 deg |j_z|/|h| against the reference (measured)."""
    rec, mask = trial
    c0, c1 = rig_bounds.inclination_bias_fit(rec, mask)
    assert 0.5 < np.degrees(c1) < 1.5 and -1.0 < np.degrees(c0) < 0.0


def test_bins_partition_the_error(trial, fixture_row):
    """Bin shares sum to one and the share-weighted mean square of the bins is the overall mean square."""
    r = fixture_row
    assert sum(r["fraction"]) == pytest.approx(1.0)
    for m, total in r["rmse"].items():
        b = np.nan_to_num(r["binned"][m])
        assert np.sqrt(np.sum(r["fraction"] * b * b)) == pytest.approx(total, rel=1e-9)
    assert sum(b["fraction"] for b in r["raw"]) == pytest.approx(1.0)


def test_fixture_figures_match_the_document(fixture_row, trial):
    m = MEASURED["data_1D_01"]
    r = fixture_row
    assert r["rmse"]["smoother"] == pytest.approx(m["smoother"], abs=0.01)
    assert r["rmse"]["oracle"] == pytest.approx(m["oracle"], abs=0.01)
    for thr in (75.0, 60.0, 45.0):
        assert r["bound"][thr] == pytest.approx(m[thr], abs=0.01)
    # the oracle column is eval.rig's oracle row
    rec, mask = trial
    ang = rig.angle_oracle(rec)
    assert r["rmse"]["oracle"] == pytest.approx(rmse_deg(ang, rec.truth.angle, mask=mask, remove_mean=True))
    # relative tilt error: positive, degrees, of the order of the oracle's residual error
    assert 0.2 < r["tilt_rms"] < 3.0


def test_heading_drives_the_angle_through_the_vertical_axis_component(trial):
    """d(angle)/d(delta) = -j_z (vertical component of the joint axis), the premise of the bins."""
    rec, mask = trial
    d0 = rig.reference_delta(rec)
    ok = mask & np.isfinite(d0)
    h = 1e-6
    a0 = joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2, delta=np.where(ok, d0, 0.0))
    a1 = joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2, delta=np.where(ok, d0, 0.0) + h)
    slope = angle_error(a1, a0)[ok] / h
    q2c = Q.mul(Q.rot_z(-np.where(ok, d0, 0.0)), rec.quat2)
    jz = 0.5 * (Q.rotate(rec.quat1, rec.axis1)[:, 2] + Q.rotate(q2c, rec.axis2)[:, 2])[ok]
    assert np.corrcoef(slope, -jz)[0, 1] > 0.99
    assert np.sqrt(np.mean((slope + jz) ** 2)) < 0.05


def test_reference_tilt_leaves_only_the_heading_problem(trial, fixture_row):
    """With the reference's tilt, the reference offset corrects the angle exactly; the smoother comes close."""
    rec, mask = trial
    rt = rig_bounds.with_reference_tilt(rec, mask)
    assert np.isnan(rt.quat1[~mask]).all() and rt.gyr1 is None
    ang = joint_angle(rt.quat1, rt.quat2, rt.axis1, rt.axis2, delta=rig.reference_delta(rt))
    assert rmse_deg(ang, rec.truth.angle, mask=mask, remove_mean=True) < 1e-6
    # the heading of each orientation is kept: the same offset to find
    ok = mask & np.isfinite(rig.reference_delta(rec))
    np.testing.assert_allclose(Q.wrap_to_pi(rig.reference_delta(rt)[ok] - rig.reference_delta(rec)[ok]), 0,
                               atol=1e-9)
    assert fixture_row["reference_tilt_smoother"] == pytest.approx(0.161, abs=0.01)


def test_format_and_main(tmp_path, fixture_row):
    text = rig_bounds.format_bounds([fixture_row])
    assert "oracle known > 60 deg" in text and "**mean**" in text and "eq. (8)" in text
    with pytest.raises(ValueError, match="at least one trial"):
        rig_bounds.format_bounds([])
    out, png = tmp_path / "b.md", tmp_path / "img" / "b.png"
    assert rig_bounds.main(["--shared", str(DATA), "--out", str(out), "--plot", str(png)]) == 0
    doc = out.read_text()
    assert f"python -m eval.rig_bounds --shared {DATA} --out {out} --plot {png}" in doc
    assert "](img/b.png)" in doc and png.stat().st_size > 10_000
    assert rig_bounds.main(["--shared", str(tmp_path)]) == 2


def test_all_five_shared_trials(shared, fixture_row):
    paths = rig.trial_paths(shared)
    if len(paths) != 5:
        pytest.skip(f"expected the five data_1D_*.mat trials in {rig.rig_dir(shared)}, found {len(paths)}")
    rows = [rig_bounds.trial_bounds(p) for p in paths[1:]]  # the fixture trial is checked above
    for r in rows:
        m = MEASURED[r["trial"]]
        assert r["rmse"]["smoother"] == pytest.approx(m["smoother"], abs=0.01)
        assert r["rmse"]["oracle"] == pytest.approx(m["oracle"], abs=0.01)
        for thr in (75.0, 60.0, 45.0):
            assert r["bound"][thr] == pytest.approx(m[thr], abs=0.01)
        assert r["reference_tilt_smoother"] == pytest.approx(m["rt"], abs=0.01)
    # knowing the heading offset exactly wherever the axis is > 60 deg from vertical (measured mean 0.444 deg,
    # > 75 deg: 0.456) still leaves the relative smoother, which also corrects the relative tilt, ahead (0.380):
    # once the reference's clock drift is aligned (eval.alignment) the rig's error is a tilt problem
    every = [fixture_row, *rows]
    mean = {thr: np.mean([r["bound"][thr] for r in every]) for thr in (75.0, 60.0)}
    rel = np.mean([r["rmse"]["smoother_rel"] for r in every])
    assert mean[75.0] > mean[60.0] > rel + 0.03
    # and removing eq. (8)'s inclination bias (fitted to the reference) makes the smoother worse, not better
    assert np.mean([r["rmse"]["smoother_debiased"] for r in every]) > np.mean([r["rmse"]["smoother"] for r in every])
