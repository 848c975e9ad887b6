"""The vqf orientation stage: accurate inclination, dropouts bridged, clear errors."""

import numpy as np
import pytest

import sim
from imujoint import InputError, orient
from imujoint import quat as Q
from imujoint.orientation import auto_method, carry_heading, fuse, heading_difference, uniform_sample_time


def _inclination_error_deg(q_est, q_true):
    up_e = Q.rotate(Q.conj(q_est), [0, 0, 1.0])  # earth vertical in sensor coordinates
    up_t = Q.rotate(Q.conj(q_true), [0, 0, 1.0])
    return np.degrees(np.arccos(np.clip(np.sum(up_e * up_t, axis=-1), -1, 1)))


@pytest.fixture(scope="module")
def raw():
    return sim.simulate(disturbance=None, seed=3, orientation=None)


@pytest.mark.parametrize("method", ["vqf6d", "vqf9d", "vqf9d_norej", "vqf6d_offline", "vqf9d_offline"])
def test_inclination_accurate(raw, method):
    rec = orient(raw, method)
    err = _inclination_error_deg(rec.quat1, raw.truth.quat1)
    assert np.sqrt(np.mean(err**2)) < 1.0
    assert rec.meta["orientation"] == method


def test_9d_heading_follows_field_6d_does_not(raw):
    h9 = sim.heading_error(orient(raw, "vqf9d").quat1, raw.truth.quat1)
    assert np.degrees(np.max(np.abs(h9[-500:]))) < 3.0
    # 6D starts from an arbitrary heading: its heading error is unrelated to the earth frame but constant-ish
    h6 = sim.heading_error(orient(raw, "vqf6d").quat1, raw.truth.quat1)
    assert np.degrees(np.ptp(np.unwrap(h6[-500:]))) < 3.0


def test_dropout_rows_become_nan_and_fusion_resumes(raw):
    g = np.array(raw.gyr1)
    g[1000:1050] = np.nan
    rec = orient(raw.replace(gyr1=g), "vqf6d")
    assert np.isnan(rec.quat1[1000:1050]).all()
    assert np.isfinite(rec.quat1[1050:]).all() and np.isfinite(rec.quat2).all()
    # same numbers as an uninterrupted run before the gap
    ref = orient(raw, "vqf6d")
    np.testing.assert_array_equal(rec.quat1[:1000], ref.quat1[:1000])


def test_offline_is_vqfs_offline_variant_and_more_accurate(raw):
    """vqf6d_offline = vqf.offlineVQF on each IMU; its inclination beats the causal filter's on the same data."""
    import vqf

    rec = orient(raw, "vqf6d_offline")
    ts = uniform_sample_time(raw.t)
    ref = vqf.offlineVQF(np.ascontiguousarray(raw.gyr1), np.ascontiguousarray(raw.acc1), None, ts,
                         {"magDistRejectionEnabled": True})
    np.testing.assert_array_equal(rec.quat1, ref["quat6D"])
    np.testing.assert_array_equal(rec.bias1, ref["bias"])
    on = orient(raw, "vqf6d")
    rms = [np.sqrt(np.mean(_inclination_error_deg(r.quat1, raw.truth.quat1) ** 2)) for r in (rec, on)]
    assert rms[0] < rms[1]


def test_offline_dropouts_split_the_recording_and_carry_the_heading(raw):
    """Each dropout-free run is vqf's offline fusion of that run alone; in 6D every run after the first is turned
    about the vertical so that the heading is held across the gap (inclination untouched)."""
    import vqf

    g = np.array(raw.gyr1)
    g[1000:1050] = np.nan
    rec = orient(raw.replace(gyr1=g), "vqf6d_offline")
    assert np.isnan(rec.quat1[1000:1050]).all() and np.isnan(rec.bias1[1000:1050]).all()
    assert np.isfinite(rec.quat1[:1000]).all() and np.isfinite(rec.quat1[1050:]).all()
    alone = orient(raw.replace(gyr1=g).slice(0, 1000), "vqf6d_offline")
    np.testing.assert_array_equal(rec.quat1[:1000], alone.quat1)
    ts = uniform_sample_time(raw.t)
    after = vqf.offlineVQF(np.ascontiguousarray(g[1050:]), np.ascontiguousarray(raw.acc1[1050:]), None, ts,
                           {})["quat6D"]
    turn = heading_difference(rec.quat1[1050:], after)
    np.testing.assert_allclose(np.diff(turn), 0.0, atol=1e-9)  # one rotation about the vertical for the run
    np.testing.assert_allclose(_inclination_error_deg(rec.quat1[1050:], after), 0.0, atol=1e-5)
    # the heading held across the gap: the state before sample 1050's gyroscope step has the last heading before it
    before_step = Q.mul(rec.quat1[1050], Q.from_rotvec(-(g[1050] - rec.bias1[1050]) * ts))
    assert abs(heading_difference(rec.quat1[999], before_step)) < 1e-12
    assert abs(heading_difference(rec.quat1[999], rec.quat1[1050])) > 1e-4  # (the step itself turns it)
    np.testing.assert_array_equal(rec.quat2, orient(raw, "vqf6d_offline").quat2)  # sensor 2 had no dropout


def test_heading_difference_and_carry_heading_by_hand():
    q = Q.mul(Q.rot_z(np.array([0.3, -2.0])), Q.from_axis_angle([1.0, 0, 0], [0.2, 0.5]))
    np.testing.assert_allclose(heading_difference(Q.mul(Q.rot_z(np.full(2, 0.7)), q), q), 0.7, atol=1e-12)
    np.testing.assert_allclose(heading_difference(q[1], q[0]), -2.3, atol=1e-12)
    qq = np.stack([q[0], q[0], [np.nan] * 4, q[1], q[1]])
    out = carry_heading(qq, np.array([[0, 2], [3, 5]]))
    np.testing.assert_array_equal(out[:2], qq[:2])
    np.testing.assert_allclose(heading_difference(out[3:], out[1]), 0.0, atol=1e-12)
    np.testing.assert_allclose(_inclination_error_deg(out[3:], qq[3:]), 0.0, atol=1e-6)
    # with the gyroscope: a pure yaw rate w over one sample ts turns the held heading by w * ts
    gyr = np.zeros((5, 3))
    gyr[3] = Q.rotate(Q.conj(qq[3]), [0.0, 0.0, 2.0])  # 2 rad/s about the vertical, in sensor coordinates
    out = carry_heading(qq, np.array([[0, 2], [3, 5]]), gyr, 0.01)
    np.testing.assert_allclose(heading_difference(out[3], out[1]), 0.02, atol=1e-12)


_RAW = ("gyr1", "gyr2", "acc1", "acc2", "mag1", "mag2")
# The dropout cases of the tests: 4 s of every raw signal (tests/test_dropout_bridging.py, its GAP) and 0.5 s of
# one gyroscope (test above). HeadingSmoother hinge-angle RMSE (deg) vs truth, measured:
#   case                  fusion  online   offline (heading carried)   offline, heading restarted per run
#   4 s, both sensors     6D      13.37    0.69                        0.40
#   4 s, both sensors     9D      13.37    0.69                        0.26
#   0.5 s, one gyroscope  6D       1.69    0.75                        0.62
#   0.5 s, one gyroscope  9D       1.69    0.75                        0.23
# (the online fusion resumes with the inclination it had before the gap, ~3 s to reconverge; restarting loses
# up to 30 deg against online on other cases, docs/orientation_dropouts.md). Bound: offline at most 0.02 deg
# above online (the requirement), and below the measured value + 0.1 deg.
DROPOUT_CASES = {
    "4 s both, 6D": (dict(disturbance="recorded", seed=0), _RAW, ((900, 1300),), "vqf6d", 0.69),
    "4 s both, 9D": (dict(disturbance="recorded", seed=0), _RAW, ((900, 1300),), "vqf9d", 0.69),
    "0.5 s gyr1, 6D": (dict(disturbance=None, seed=3), ("gyr1",), ((1000, 1050),), "vqf6d", 0.75),
    "0.5 s gyr1, 9D": (dict(disturbance=None, seed=3), ("gyr1",), ((1000, 1050),), "vqf9d", 0.75),
}


@pytest.mark.parametrize("case", list(DROPOUT_CASES))
def test_offline_fusion_with_dropouts_loses_nothing_against_online(case):
    from estimators import HeadingSmoother
    from eval.metrics import rmse_deg
    from eval.orientation_dropouts import dropout

    kw, fields, spans, online, measured = DROPOUT_CASES[case]
    full = sim.simulate(orientation=None, **kw)
    rec = dropout(full, fields, spans)
    on, off = (rmse_deg(HeadingSmoother().run(orient(rec, m)).angle, full.truth.angle)
               for m in (online, f"{online}_offline"))
    assert off < on + 0.02
    assert off < measured + 0.1


def test_carried_heading_helps_where_one_sensor_drops_out():
    """Sensor 2 missing twice for 1 s: restarting vqf's offline 6D heading makes the offset jump at each restart;
    carried across the gaps, measured HeadingSmoother 2.73 deg (restarted 4.93, online fusion 9.10)."""
    from estimators import HeadingSmoother
    from eval.metrics import rmse_deg
    from eval.orientation_dropouts import dropout, orient_variant

    full = sim.simulate(disturbance=None, seed=1, orientation=None)
    rec = dropout(full, ("gyr2", "acc2", "mag2"), ((500, 600), (1500, 1600)))
    carried, restarted, online = (rmse_deg(HeadingSmoother().run(orient_variant(rec, "6d", v)).angle,
                                           full.truth.angle) for v in ("carry", "restart", "online"))
    np.testing.assert_array_equal(orient_variant(rec, "6d", "carry").quat2, orient(rec, "vqf6d_offline").quat2)
    assert carried < 2.73 + 0.3
    assert carried < restarted - 1.5 and carried < online - 5.0


def test_restarted_runs_are_vqfs_offline_fusion_of_each_run():
    import vqf

    from eval.orientation_dropouts import dropout, orient_variant

    full = sim.simulate(disturbance=None, seed=1, orientation=None, duration=8.0)
    rec = dropout(full, ("gyr2",), ((300, 340),))
    got = orient_variant(rec, "6d", "restart").quat2
    ts = uniform_sample_time(rec.t)
    for a, b in ((0, 300), (340, rec.n)):
        ref = vqf.offlineVQF(np.ascontiguousarray(rec.gyr2[a:b]), np.ascontiguousarray(rec.acc2[a:b]), None, ts,
                             {})["quat6D"]
        np.testing.assert_array_equal(got[a:b], ref)
    with pytest.raises(ValueError, match='invalid dropout_heading "hold" \\(valid: carry, restart\\)'):
        fuse(rec.gyr1, rec.acc1, None, ts, offline=True, dropout_heading="hold")


def test_errors(raw):
    with pytest.raises(ValueError, match=r'invalid orientation method "vqf" \(valid: vqf6d, vqf9d, vqf9d_norej, '):
        orient(raw, "vqf")
    with pytest.raises(InputError, match=r'orient\(method="vqf9d"\) needs Recording fields mag1, mag2'):
        orient(raw.replace(mag1=None, mag2=None), "vqf9d")
    t = np.array(raw.t)
    t[500:] += 0.5
    with pytest.raises(InputError, match="expected uniform sampling"):
        orient(raw.replace(t=t), "vqf6d")


@pytest.mark.parametrize("params, msg", [
    ({"tauAcc": 0}, r"invalid vqf parameter tauAcc=0 \(valid: a time constant > 0 s\)"),
    ({"restFilterTau": -1.0}, "invalid vqf parameter restFilterTau=-1.0"),
    ({"tauAcc": float("nan")}, "valid: a finite number"),
    ({"motionBiasEstEnabled": 1}, r"motionBiasEstEnabled=1 \(valid: True or False\)"),
    ({"tauacc": 2.0}, r"invalid vqf parameters \['tauacc'\] \(valid: tauAcc, tauMag, "),
])
def test_vqf_parameters_checked_before_vqf_sees_them(raw, params, msg):
    """vqf itself aborts the process on tauAcc <= 0: the check must come first, for both variants."""
    for method in ("vqf6d", "vqf6d_offline"):
        with pytest.raises(ValueError, match=msg):
            orient(raw.slice(0, 100), method, vqf_params=params)


def test_auto_method(raw):
    """Given orientations kept; else offline fusion for a batch estimator, online for a causal one; 9D with mags."""
    assert auto_method(orient(raw, "vqf6d"), causal=False) is None
    assert auto_method(raw, causal=False) == "vqf9d_offline"
    assert auto_method(raw, causal=True) == "vqf9d"
    no_mag = raw.replace(mag1=None, mag2=None)
    assert auto_method(no_mag, causal=False) == "vqf6d_offline"
    assert auto_method(no_mag, causal=True) == "vqf6d"
    assert auto_method(raw.replace(mag2=None), causal=True) == "vqf6d"
