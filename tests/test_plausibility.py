"""Plausible-but-wrong input: each detector on simulated recordings made wrong in one known way.

The clean recordings are simulations (finger and knee scale, vqf 9D and 6D); every
bad input is the same recording with one export mistake applied, so each test checks
that the mistake is found, by its field and figure, and that the clean input gives
no finding at all.
"""

from __future__ import annotations

import functools
import math
import warnings

import numpy as np
import pytest

import sim
from imujoint import InputError, Recording
from imujoint import quat as Q
from imujoint.plausibility import (
    ImplausibleInputError,
    ImplausibleInputWarning,
    check_plausibility,
    gyroscope_unit_findings,
    quaternion_order_findings,
    too_short,
)


@functools.cache
def _sim(scenario: str = "finger", orientation: str = "vqf9d_norej", seed: int = 3) -> Recording:
    return sim.simulate(scenario, seed=seed, duration=6.0, warmup=2.0, orientation=orientation)


def _codes(rec: Recording) -> list[tuple[str, str, str]]:
    return [(f.code, f.field, f.severity) for f in check_plausibility(rec, emit=False)]


@pytest.mark.parametrize("scenario, orientation, seed", [("finger", "vqf9d_norej", 3), ("knee", "vqf9d", 4),
                                                         ("finger", "vqf6d", 5)])
def test_clean_simulations_have_no_finding(scenario, orientation, seed):
    rec = _sim(scenario, orientation, seed)
    assert _codes(rec) == []
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_plausibility(rec)  # neither raises nor warns


def test_clean_figures_have_margin():
    from imujoint.plausibility import AGREE, _gravity_agreement, _rate_agreement, _rate_scale

    rec = _sim("knee", "vqf9d", 4)
    # measured: rate agreement 0.998, gravity 0.951 (knee accelerations), scale 0.968; thresholds 0.8, a factor 2
    assert _rate_agreement(rec.t, rec.quat1, rec.gyr1)[0] > AGREE + 0.15
    assert _gravity_agreement(rec.quat2, rec.acc2)[0] > AGREE + 0.1
    assert abs(math.log(_rate_scale(rec.t, rec.quat1, rec.gyr1)[0])) < 0.1


@pytest.mark.parametrize("keep", ["gyr", "acc", "both"])
@pytest.mark.parametrize("order, perm", [("x, y, z, w", lambda q: q[:, [1, 2, 3, 0]]),
                                         ("conjugate", lambda q: q * [1, -1, -1, -1])])
def test_quaternion_order_is_an_error_with_evidence(keep, order, perm):
    rec = _sim()
    drop = {"gyr": {"acc1": None, "acc2": None}, "acc": {"gyr1": None, "gyr2": None}, "both": {}}[keep]
    bad = rec.replace(quat2=perm(rec.quat2), **drop)
    f = quaternion_order_findings(bad)
    assert [(x.code, x.field, x.severity) for x in f] == [("quat_order", "quat2", "error")]
    assert order in f[0].message and f[0].figure < 0.5
    with pytest.raises(ImplausibleInputError, match=r"quat2: .* agree to -?0\.\d\d as stored"):
        check_plausibility(bad)
    assert isinstance(ImplausibleInputError("x"), InputError) and isinstance(ImplausibleInputError("x"), ValueError)


def test_conjugate_is_found_by_the_rate_where_gravity_cannot_tell():
    from imujoint.plausibility import AGREE, _gravity_agreement

    rec = _sim("finger", "vqf6d", 5)
    conj = rec.quat1 * [1, -1, -1, -1]
    assert _gravity_agreement(conj, rec.acc1)[0] > AGREE  # measured 0.87: a near-level sensor tilts alike both ways
    f = quaternion_order_findings(rec.replace(quat1=conj))
    assert [(x.code, x.field) for x in f] == [("quat_order", "quat1")] and "conjugate" in f[0].message


def test_knee_scale_raw_signals_have_no_finding():
    rec = _sim("knee", "vqf9d", 4).replace(quat1=None, quat2=None)  # gravity-turning scale 0.9-3.4 here
    assert _codes(rec) == []
    f = gyroscope_unit_findings(rec.replace(gyr2=np.degrees(rec.gyr2)))
    assert [(x.code, x.field, x.severity) for x in f] == [("gyr_unit", "gyr2", "error")]


def test_foreign_quaternions_are_a_warning():
    rec = _sim()
    rng = np.random.default_rng(0)
    bad = rec.replace(quat1=Q.random(rec.n, rng))  # unrelated to the gyroscope in every order
    assert ("quat_frame", "quat1", "warning") in _codes(bad)


@pytest.mark.parametrize("drop, basis", [({}, "angular rate of quat1"),
                                         ({"quat1": None, "quat2": None}, "turning of gravity in acc1")])
def test_gyroscope_in_deg_per_s(drop, basis):
    rec = _sim().replace(**drop)
    bad = rec.replace(gyr1=np.degrees(rec.gyr1))
    f = gyroscope_unit_findings(bad)
    assert [(x.code, x.field, x.severity) for x in f] == [("gyr_unit", "gyr1", "error")]
    assert basis in f[0].message and 50 < f[0].figure < 65  # measured 57.0 / 57.5 against 57.3
    assert gyroscope_unit_findings(rec) == []


def test_gyroscope_range_without_other_evidence():
    rec = _sim().replace(quat1=None, quat2=None, acc1=None, acc2=None)
    assert gyroscope_unit_findings(rec) == []
    f = gyroscope_unit_findings(rec.replace(gyr2=np.degrees(rec.gyr2)))
    assert [(x.code, x.field) for x in f] == [("gyr_unit", "gyr2")] and f[0].figure > math.radians(2000)


def test_gyroscope_scale_mismatch_is_a_warning():
    rec = _sim()
    assert ("gyr_scale", "gyr2", "warning") in _codes(rec.replace(gyr2=3.0 * rec.gyr2))


@pytest.mark.parametrize("factor, unit, severity", [(1 / 9.80665, "g", "error"), (1000 / 9.80665, "mg", "error"),
                                                    (0.03, None, "warning")])
def test_accelerometer_units(factor, unit, severity):
    rec = _sim()
    f = [x for x in check_plausibility(rec.replace(acc2=factor * rec.acc2), emit=False) if x.code == "acc_unit"]
    assert [(x.field, x.severity) for x in f] == [("acc2", severity)]
    if unit:
        assert f"it is in {unit}: multiply by" in f[0].message


def test_magnetometer_units():
    rec = _sim()
    assert 20 < np.median(np.linalg.norm(rec.mag1, axis=1)) < 70  # uT
    for scale in (1e-2, 10.0, 1e3):  # G, mG, nT: any unit of the Earth's field is accepted in both
        assert _codes(rec.replace(mag1=scale * rec.mag1, mag2=scale * rec.mag2)) == []
    assert ("mag_ratio", "mag2", "warning") in _codes(rec.replace(mag2=10.0 * rec.mag2))
    assert ("mag_unit", "mag1", "warning") in _codes(rec.replace(mag1=1e-4 * rec.mag1, mag2=1e-4 * rec.mag2))


@pytest.mark.parametrize("factor, unit", [(1e3, "milliseconds"), (1e6, "microseconds")])
def test_time_stamps_in_ms_or_us(factor, unit):
    rec = _sim()
    with pytest.raises(ImplausibleInputError, match=rf"t: median sample interval .* as {unit} they give 100 Hz"):
        check_plausibility(rec.replace(t=rec.t * factor))


def test_huge_rate_is_a_warning():
    rec = _sim()
    codes = _codes(rec.replace(t=rec.t * 1e-4))  # 1 MHz: and the gyroscopes disagree with the time base
    assert codes == [("t_unit", "t", "warning"), ("gyr_scale", "gyr1", "warning"), ("gyr_scale", "gyr2", "warning")]


def test_duplicated_time_stamps_are_named():
    with pytest.raises(InputError, match=r"duplicated time stamps \(2 in all\), the first t\[1\] = t\[2\] = 0.01"):
        Recording(t=[0.0, 0.01, 0.01, 0.02, 0.02])


def test_jitter_and_gaps_are_reported_with_figures():
    rec = _sim()
    rng = np.random.default_rng(1)
    tj = np.concatenate([[0.0], np.cumsum(rng.uniform(0.007, 0.013, rec.n - 1))])  # +-30 %: std 17 %
    f = [x for x in check_plausibility(rec.replace(t=tj), emit=False) if x.code == "t_jitter"]
    assert len(f) == 1 and 0.15 < f[0].figure < 0.19 and "jitter 1" in f[0].message and f[0].threshold == 0.05
    tj = np.concatenate([[0.0], np.cumsum(rng.uniform(0.0099, 0.0101, rec.n - 1))])  # 0.6 %: fine
    assert _codes(rec.replace(t=tj)) == []
    keep = np.r_[0:200, 230:rec.n]
    gap = Recording(t=rec.t[keep], gyr1=rec.gyr1[keep], quat1=rec.quat1[keep])
    f = check_plausibility(gap, emit=False)
    assert [(x.code, x.severity) for x in f] == [("t_gap", "warning")] and abs(f[0].figure - 0.31) < 1e-9
    with pytest.warns(ImplausibleInputWarning, match=r"t: 1 gap\(s\) without samples, longest 0.31 s = 31.0"):
        check_plausibility(gap)


@pytest.mark.parametrize("f, severity", [("gyr", "error"), ("acc", "error"), ("mag", "error"), ("quat", "warning")])
def test_one_sensor_repeated_in_the_other(f, severity):
    rec = _sim()
    bad = rec.replace(**{f"{f}2": getattr(rec, f"{f}1")})
    assert ("repeated", f"{f}2", severity) in _codes(bad)
    assert _codes(Recording(t=rec.t, gyr1=np.zeros((rec.n, 3)), gyr2=np.zeros((rec.n, 3)))) == []  # still, no copy


def test_too_short_and_fixed_lag_window():
    from estimators import FixedLagSmoother

    rec = _sim().slice(0, 50)  # 0.49 s
    assert too_short(rec, 0.4, "x") == []
    f = too_short(rec, 1.0, "the window")
    assert f[0].figure == pytest.approx(0.49) and "lasts 0.49 s (50 samples), shorter than the window" in f[0].message
    with pytest.warns(ImplausibleInputWarning, match=r"shorter than the 1 s window \(lag\) of FixedLagSmoother"):
        FixedLagSmoother().run(rec)


def test_estimators_refuse_implausible_input():
    from estimators.registry import make

    rec = _sim()
    with pytest.raises(ImplausibleInputError, match="quat1"):
        make("smoother").run(rec.replace(quat1=rec.quat1[:, [1, 2, 3, 0]]))
    with pytest.raises(ImplausibleInputError, match="gyr2: reads 5"):
        make("filter").run(rec.replace(gyr2=np.degrees(rec.gyr2)))


def test_checks_cost_is_bounded():
    from imujoint.plausibility import MAX_SAMPLES, _pairs, _spread

    assert _spread(10).tolist() == list(range(10)) and _pairs(10).tolist() == list(range(9))
    k = _pairs(10 * MAX_SAMPLES)
    assert k.size == MAX_SAMPLES and k[0] == 0 and k[-1] == 10 * MAX_SAMPLES - 2


def _broad(shared, name: str) -> Recording:
    import h5py

    with h5py.File(shared / "data" / "broad" / name) as f:
        gyr, acc, mag, q = (np.array(f[k]) for k in ("imu_gyr", "imu_acc", "imu_mag", "opt_quat"))
        rate = float(f.attrs["sampling_rate"])
    ok = np.isfinite(q).all(axis=1)
    q[ok] /= np.linalg.norm(q[ok], axis=1, keepdims=True)
    return Recording(t=np.arange(gyr.shape[0]) / rate, quat1=q, gyr1=gyr, acc1=acc, mag1=mag)


@pytest.mark.parametrize("name", ["30_disturbed_stationary_magnet_C.hdf5", "31_disturbed_stationary_magnet_D.hdf5"])
def test_real_hand_held_imu(shared, name):
    """BROAD: optical orientations of a hand-held IMU moved with translations near a magnet."""
    from imujoint.plausibility import DISAGREE, _rate_agreement

    rec = _broad(shared, name)
    assert _codes(rec) == [] and _codes(rec.replace(quat1=None)) == []
    bad = rec.replace(quat1=rec.quat1[:, [1, 2, 3, 0]])
    assert _rate_agreement(rec.t, bad.quat1, rec.gyr1)[0] < DISAGREE - 0.15  # measured 0.45-0.47 against 0.7
    assert _codes(bad) == [("quat_order", "quat1", "error")]
    assert _codes(rec.replace(quat1=None, gyr1=np.degrees(rec.gyr1))) == [("gyr_unit", "gyr1", "error")]


def test_real_rig_recordings_have_no_finding(shared):
    import imujoint

    for p in sorted((shared / "data" / "weygers-rig").glob("data_*D_0[13].mat")):
        rec = imujoint.io.load(p)
        assert _codes(rec) == [] and _codes(imujoint.orient(rec, "vqf6d")) == [], p.name


def test_report_joins_errors_and_warns_the_rest():
    from imujoint.plausibility import Finding, report

    e1 = Finding(code="a", field="t", figure=1.0, threshold=0.5, severity="error", message="first")
    e2 = Finding(code="b", field="t", figure=1.0, threshold=0.5, severity="error", message="second")
    w = Finding(code="c", field="t", figure=1.0, threshold=0.5, severity="warning", message="third")
    with pytest.raises(ImplausibleInputError, match=r"^first \(and 1 more: second\)$"):
        report([e1, w, e2])
    with pytest.warns(ImplausibleInputWarning, match="^third$"):
        report([w])
    with pytest.raises(ValueError, match='invalid severity "fatal"'):
        Finding(code="a", field="t", figure=1.0, threshold=0.5, severity="fatal", message="x")


# --- the compiled pair pass and sums against the numpy formulas they replace --------------------------------
def _numpy_pair_motion(t, q, gyr):
    """The former numpy form of plausibility._pair_motion: to_rotvec of q_k^-1 q_k+1 and row norms."""
    from imujoint.plausibility import _pairs

    k = _pairs(t.size)
    a, b = q[k], q[k + 1]
    g = 0.5 * (gyr[k] + gyr[k + 1])
    ok = np.isfinite(a[:, 0]) & np.isfinite(b[:, 0]) & np.isfinite(g[:, 0])
    dq = Q.mul(Q.conj(a[ok]), b[ok])
    rv = Q.to_rotvec(dq)
    return rv, np.linalg.norm(rv, axis=1), g[ok], np.linalg.norm(g[ok], axis=1), (t[k + 1] - t[k])[ok]


@pytest.mark.parametrize("case", ["stored", "xyzw", "deg", "dropouts", "still"])
def test_compiled_rate_figures_equal_numpy(case: str) -> None:
    """_pair_motion, _rate_agreement and _rate_scale (compiled, one pass) equal the numpy formulas to 1e-12
    (measured: the pair arrays equal to the last bit, the figures within 2e-15 relative, only the order of the
    sums differs; margin 500x), on good and bad input."""
    from imujoint.plausibility import MIN_RATE, _pair_motion, _rate_agreement, _rate_scale

    rec = _sim(seed=4)
    q, gyr = rec.quat1.copy(), rec.gyr1.copy()
    if case == "xyzw":
        q = q[:, [1, 2, 3, 0]]
    elif case == "deg":
        gyr = np.degrees(gyr)
    elif case == "dropouts":
        q[100:900] = np.nan
        gyr[2000:2500] = np.nan
    elif case == "still":
        q[:] = q[0]
    ref = _numpy_pair_motion(rec.t, q, gyr)
    got = _pair_motion(rec.t, q, gyr)
    for r, g in zip(ref, got):
        np.testing.assert_allclose(g, r, rtol=1e-12, atol=1e-15)
    rv, ang, g, gn, dt = ref
    use = (gn > MIN_RATE) & (ang < 1.0)
    w = rv[use] / dt[use, None]
    agree = float(np.sum(np.einsum("ij,ij->i", w, g[use])) / np.sum(np.linalg.norm(w, axis=1) * gn[use]))
    use2 = (ang > 1e-3) & (ang < 1.0)
    w2 = rv[use2] / dt[use2, None]
    scale = float(np.sum(w2 * g[use2]) / np.sum(w2 * w2)) if use2.sum() >= 20 else math.nan
    a, na = _rate_agreement(rec.t, q, gyr)
    s, ns = _rate_scale(rec.t, q, gyr)
    assert (na, ns) == (int(use.sum()), int(use2.sum()))
    if na >= 20:
        assert a == pytest.approx(agree, rel=1e-12, abs=1e-14)
    else:
        assert math.isnan(a)
    if ns >= 20:
        assert s == pytest.approx(scale, rel=1e-12)
    else:
        assert math.isnan(s)


def test_compiled_repeated_rows_and_interval_stats_equal_numpy() -> None:
    """_repeated_rows and _interval_stats (compiled) against the numpy formulas of the repeated-sensor and the
    time detectors: counts exact, the interval spread to 1e-12 relative (measured 2e-16, the order of the sums;
    for exactly regular stamps, a spread of rounding size, to 1e-18 s absolute)."""
    from imujoint.plausibility import GAP_FACTOR, _interval_stats, _repeated_rows, _spread

    rng = np.random.default_rng(8)
    for case in range(6):
        a = rng.normal(size=(3000, 3))
        b = rng.normal(size=(3000, 3))
        b[: 500 * case] = a[: 500 * case]  # 0 to 83 % of the rows repeated
        if case == 4:
            a[:], b[:] = a[0], a[0]  # repeated but constant: no variation
        a[rng.integers(0, 3000, 200)] = np.nan
        b[rng.integers(0, 3000, 100)] = np.nan
        k = _spread(a.shape[0], 1000)
        aa, bb = a[k], b[k]
        ok = np.isfinite(aa[:, 0]) & np.isfinite(bb[:, 0])
        aa, bb = aa[ok], bb[ok]
        same = np.all(aa == bb, axis=1)
        varies = bool(np.any(aa[same] != aa[same][:1]))
        assert _repeated_rows(a, b, k) == (int(ok.sum()), int(same.sum()), varies)
    for jitter, gaps in ((0.0, 0), (0.01, 3), (0.2, 40)):
        t = np.cumsum(0.01 * (1 + jitter * rng.standard_normal(5000)))
        t[rng.integers(0, 5000, gaps)] += 0.05
        t = np.sort(t)
        dt = np.diff(t)
        med = float(np.median(dt[_spread(dt.size)]))
        regular = dt <= GAP_FACTOR * med
        n, std, n_gaps = _interval_stats(t, GAP_FACTOR * med)
        assert (n, n_gaps) == (int(regular.sum()), int((~regular).sum()))
        assert std == pytest.approx(float(np.std(dt[regular])), rel=1e-12, abs=1e-18)


def _tilt_scale_reference(t, acc, gyr):
    """The numpy formulas of imujoint.plausibility._tilt_scale."""
    from imujoint.plausibility import MIN_EVIDENCE, _finite_rows, _pairs

    k = _pairs(t.size)
    a0, a1, g = acc[k], acc[k + 1], 0.5 * (gyr[k] + gyr[k + 1])
    ok = _finite_rows(a0, a1, g)
    a0, a1, g, dt = a0[ok], a1[ok], g[ok], (t[k + 1] - t[k])[ok]
    n0, n1 = np.linalg.norm(a0, axis=1), np.linalg.norm(a1, axis=1)
    if n0.size < MIN_EVIDENCE:
        return math.nan, 0.0, 0.0
    med = float(np.median(n0))
    use = (np.abs(n0 - med) < 0.1 * med) & (np.abs(n1 - med) < 0.1 * med) & (n0 > 0)
    if use.sum() < MIN_EVIDENCE:
        return math.nan, 0.0, 0.0
    u0, u1 = a0[use] / n0[use, None], a1[use] / n1[use, None]
    m = np.cross(g[use], 0.5 * (u0 + u1)) * dt[use, None]
    d = u1 - u0
    mm = float(np.sum(m * m))
    if mm == 0.0:
        return math.nan, 0.0, 0.0
    dd = float(np.sum(d * d))
    s = -float(np.sum(d * m)) / mm
    fit = -float(np.sum(d * m)) / math.sqrt(mm * dd) if dd > 0 else 0.0
    return s, float(np.sum(np.linalg.norm(d, axis=1))), fit


@pytest.mark.parametrize("n", [15, 800, 12000])
def test_tilt_scale_sums_equal_the_numpy_formulas(n):
    from imujoint.plausibility import _tilt_scale

    rng = np.random.default_rng(n)
    t = np.arange(n) * 0.01
    gyr = rng.normal(size=(n, 3))
    up = np.cumsum(rng.normal(size=(n, 3)) * 0.02, axis=0) + [0, 0, 1]
    acc = 9.81 * up / np.linalg.norm(up, axis=1, keepdims=True) + rng.normal(size=(n, 3)) * 0.3
    acc[n // 3] = np.nan
    gyr[n // 2] = np.nan
    got, ref = _tilt_scale(t, acc, gyr), _tilt_scale_reference(t, acc, gyr)
    # summation order only: measured 1e-15 relative, bound 1e-12
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=0)
    if n < 20:
        assert np.isnan(got[0]) and got[1:] == (0.0, 0.0)
