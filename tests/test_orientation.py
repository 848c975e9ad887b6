"""The vqf orientation stage: accurate inclination, dropouts bridged, clear errors."""

import numpy as np
import pytest

import sim
from imujoint import InputError, orient
from imujoint import quat as Q
from imujoint.orientation import uniform_sample_time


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


def test_offline_dropouts_split_the_recording(raw):
    g = np.array(raw.gyr1)
    g[1000:1050] = np.nan
    with pytest.warns(RuntimeWarning, match="2 dropout-free runs are fused separately"):
        rec = orient(raw.replace(gyr1=g), "vqf6d_offline")
    assert np.isnan(rec.quat1[1000:1050]).all() and np.isnan(rec.bias1[1000:1050]).all()
    assert np.isfinite(rec.quat1[:1000]).all() and np.isfinite(rec.quat1[1050:]).all()
    # each dropout-free run is fused on its own: the part before the gap is the offline fusion of that part alone
    alone = orient(raw.replace(gyr1=g).slice(0, 1000), "vqf6d_offline")
    np.testing.assert_array_equal(rec.quat1[:1000], alone.quat1)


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
