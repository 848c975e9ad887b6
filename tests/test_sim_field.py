"""Magnetic fields of the simulation: dipole formula, recorded field, disturbance strength."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

import sim
from imujoint import quat as Q
from sim.field import dip_angle, dipole_field, field_heading, load_broad_field


def shared_dir() -> Path:
    env = os.environ.get("IMUJOINT_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared"


def test_earth_field_vector():
    b = sim.EarthField().vector()
    assert np.linalg.norm(b) == pytest.approx(49.0)
    assert np.degrees(dip_angle(b)) == pytest.approx(65.0)
    assert b[0] == 0.0 and b[1] > 0 and b[2] < 0  # north along +y, pointing down


def test_dipole_field_axial_and_equatorial():
    m = np.array([[0.0, 0.0, 2.0]])  # A m^2
    c = np.zeros((1, 3))
    r = 0.1
    axial = dipole_field([[0.0, 0.0, r]], c, m)[0]
    equat = dipole_field([[r, 0.0, 0.0]], c, m)[0]
    k = 1e-7 * 1e6  # mu0/4pi in uT m/A
    np.testing.assert_allclose(axial, [0, 0, 2 * k * 2.0 / r**3], rtol=1e-12)
    np.testing.assert_allclose(equat, [0, 0, -k * 2.0 / r**3], rtol=1e-12)
    # divergence-free: numerical divergence vanishes
    p = np.array([0.03, -0.05, 0.07])
    h = 1e-6
    div = sum((dipole_field([p + h * e], c, m)[0, i] - dipole_field([p - h * e], c, m)[0, i]) / (2 * h)
              for i, e in enumerate(np.eye(3)))
    assert abs(div) < 1e-3 * np.linalg.norm(dipole_field([p], c, m))


def test_window_envelope():
    w = sim.DisturbanceWindow(onset=2.0, duration=18.0, ramp=1.0)
    env = w.envelope(np.array([-5.0, 2.0, 2.5, 3.0, 10.0, 19.5, 20.0, 21.0]))
    np.testing.assert_allclose(env, [0, 0, 0.5, 1, 1, 0.5, 0, 0], atol=1e-12)


def _spans(field: np.ndarray, b0: np.ndarray) -> tuple[float, float]:
    dip = np.degrees(dip_angle(field))
    horiz = np.hypot(field[:, 0], field[:, 1]) > 0.25 * np.hypot(b0[0], b0[1])
    hd = np.degrees(Q.wrap_to_pi(field_heading(field) - field_heading(b0)))[horiz]
    return float(np.ptp(dip)), float(np.percentile(hd, 95) - np.percentile(hd, 5))


def test_recorded_field_dip_and_heading_vary_strongly_at_default_amplification():
    b0 = sim.EarthField().vector()
    strong = sim.simulate("finger", "recorded", seed=0, orientation=None)
    raw = sim.simulate("finger", "recorded", seed=0, orientation=None, recorded=sim.RecordedField(amplification=1.0))
    for k in (1, 2):
        dip, hd = _spans(strong.meta[f"field{k}"], b0)
        assert dip > 40.0 and hd > 100.0
        dip1, hd1 = _spans(raw.meta[f"field{k}"], b0)
        assert dip1 < 20.0 and hd1 < 50.0
    # the two sensors see different parts of the disturbance
    d = np.linalg.norm(strong.meta["field1"] - strong.meta["field2"], axis=1)
    assert d.max() > 20.0
    # homogeneous outside the window (fade-in from t = 2 s)
    np.testing.assert_allclose(strong.meta["field1"][:150] - b0, 0.0, atol=1e-9)


def test_heading_offset_large_when_disturbed_small_when_homogeneous():
    dip, rec = [], []
    for seed in (0, 1, 2, 3):
        hom = sim.simulate("finger", None, seed=seed)
        assert np.degrees(np.abs(hom.truth.delta).max()) < 6.0
        rec.append(np.degrees(np.abs(sim.simulate("finger", "recorded", seed=seed).truth.delta).max()))
        dip.append(np.degrees(np.abs(sim.simulate("finger", "dipoles", seed=seed).truth.delta).max()))
    assert min(rec) > 40.0 and np.mean(rec) > 45.0
    # dipole placement is random per seed: strong on the whole, weaker in some runs
    assert np.median(dip) > 30.0 and max(dip) > 45.0
    # with the rejection on, vqf keeps the heading error small
    rej = sim.simulate("finger", "recorded", seed=0, orientation="vqf9d")
    assert np.degrees(np.abs(rej.truth.delta).max()) < 15.0


def test_same_field_for_both_sensors_cancels_in_delta():
    same = sim.simulate("finger", "recorded", seed=0, recorded=sim.RecordedField(lag=0.0, turn2=0.0))
    np.testing.assert_allclose(same.meta["field1"], same.meta["field2"], atol=1e-12)
    assert np.degrees(np.abs(same.meta["heading_error1"]).max()) > 30.0
    assert np.degrees(np.abs(same.truth.delta).max()) < 0.5 * np.degrees(np.abs(same.meta["heading_error1"]).max())


def test_replay_outside_the_recording_is_rejected():
    with pytest.raises(ValueError, match="replay"):
        sim.simulate(recorded=sim.RecordedField(start=170.0))


def test_shipped_field_table_is_compact_and_attributed():
    data = Path(sim.__file__).parent / "data"
    assert (data / "broad_field.npz").stat().st_size < 1_000_000
    assert "Laidig" in (data / "README.md").read_text() and "7e2f8189" in (data / "README.md").read_text()
    assert "Attribution 4.0" in (data / "LICENSE_CC-BY-4.0.txt").read_text()
    d = load_broad_field()
    assert float(d["rate"]) == 100.0
    for k in (30, 31):
        assert d[f"field_{k}"].shape[1] == 3 and d[f"field_{k}"].shape[0] > 17000
        assert np.linalg.norm(d[f"ref_{k}"]) == pytest.approx(43.9, abs=1.0)


def test_shipped_field_matches_fresh_extraction():
    broad = shared_dir() / "data" / "broad"
    if not (broad / "30_disturbed_stationary_magnet_C.hdf5").is_file():
        pytest.skip(f"BROAD trials not found in {broad}")
    import importlib.util

    script = Path(__file__).resolve().parents[1] / "scripts" / "extract_broad_field.py"
    spec = importlib.util.spec_from_file_location("extract_broad_field", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    fresh = mod.extract(broad)
    shipped = load_broad_field()
    assert sorted(fresh) == sorted(shipped)
    for k, v in fresh.items():
        np.testing.assert_allclose(shipped[k], v, rtol=0, atol=1e-4 if np.ndim(v) else 0.0, err_msg=k)
    assert math.isclose(float(shipped["start_30"]), float(fresh["start_30"]))
