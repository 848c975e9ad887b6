"""simulate(): reproducibility, truth consistency, warm-up and accuracy figures."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from imujoint import Recording
from imujoint import quat as Q
from imujoint.angles import correct, joint_angle
from sim.scenario import heading_error


def _arrays(rec: Recording) -> dict[str, np.ndarray]:
    out = {k: getattr(rec, k) for k in ("t", "quat1", "quat2", "gyr1", "gyr2", "acc1", "acc2", "mag1", "mag2")}
    out.update({f"true_{k}": getattr(rec.truth, k) for k in ("angle", "delta", "quat1", "quat2")})
    return out


@pytest.mark.parametrize("dist", ["recorded", "dipoles", None])
def test_same_seed_reproduces_bit_identically_and_seeds_differ(dist):
    kw = dict(scenario="finger", disturbance=dist, es_deg=3.0, ej_deg=2.0, motion=sim.MotionParams(jitter=0.2))
    a, b, c = sim.simulate(seed=7, **kw), sim.simulate(seed=7, **kw), sim.simulate(seed=8, **kw)
    for k, v in _arrays(a).items():
        np.testing.assert_array_equal(v, _arrays(b)[k], err_msg=k)
    for k in ("gyr1", "acc2", "mag1", "quat1", "true_angle"):
        assert np.abs(_arrays(a)[k] - _arrays(c)[k]).max() > 1e-6, k


def test_recording_layout():
    rec = sim.simulate("knee", "recorded", seed=0, rate=50.0, duration=10.0, warmup=5.0)
    assert rec.n == 500 and rec.t[0] == 0.0 and rec.rate == pytest.approx(50.0)
    np.testing.assert_array_equal(rec.axis1, [0.0, -1.0, 0.0])
    np.testing.assert_array_equal(rec.axis2, [0.0, -1.0, 0.0])
    assert rec.meta["scenario"] == "knee" and rec.meta["orientation"] == "vqf9d_norej"
    assert rec.truth.axis_inclination.shape == (500,)


def test_truth_delta_follows_the_interface_sign():
    rec = sim.simulate("finger", "recorded", seed=1)
    tr = rec.truth
    # sensor 2 in E1 is Rz(-delta) * quat2; it then matches the true orientation up to sensor 1's heading error
    q2_e1 = correct(rec.quat2, tr.delta)
    e1 = heading_error(rec.quat1, tr.quat1)
    e2_in_e1 = heading_error(q2_e1, tr.quat2)
    np.testing.assert_allclose(Q.wrap_to_pi(e2_in_e1 - e1), 0.0, atol=1e-9)
    # correcting with the true delta removes almost all of the joint-angle error
    err_true = Q.wrap_to_pi(joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2, tr.delta) - tr.angle)
    err_none = Q.wrap_to_pi(joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2) - tr.angle)
    assert np.degrees(np.sqrt(np.mean(err_true**2))) < 2.0
    assert np.degrees(np.sqrt(np.mean(err_none**2))) > 15.0
    # the fused inclination stays accurate: the remaining error is mostly heading
    for q, qt in ((rec.quat1, tr.quat1), (rec.quat2, tr.quat2)):
        up, up_t = Q.rotate(Q.conj(q), [0, 0, 1.0]), Q.rotate(Q.conj(qt), [0, 0, 1.0])  # vertical in sensor frame
        tilt = np.arccos(np.clip(np.sum(up * up_t, axis=1), -1, 1))
        assert np.degrees(tilt).max() < 5.0


def test_warmup_leaves_fusion_settled():
    warm = sim.simulate("finger", None, seed=0)
    cold = sim.simulate("finger", None, seed=0, warmup=0.0)
    e_warm = np.degrees(np.abs(warm.meta["heading_error1"][:100]).max())
    e_cold = np.degrees(np.abs(cold.meta["heading_error1"][:100]).max())
    assert e_warm < 3.0
    assert e_cold > 2.0 * e_warm


def _rmse_deg(rec: Recording) -> float:
    err = Q.wrap_to_pi(joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2) - rec.truth.angle)
    return float(np.degrees(np.sqrt(np.mean(err**2))))


def test_uncorrected_accuracy_homogeneous_vs_disturbed():
    hom = [_rmse_deg(sim.simulate("finger", None, seed=s)) for s in range(3)]
    dis = [_rmse_deg(sim.simulate("finger", "recorded", seed=s)) for s in range(3)]
    knee = [_rmse_deg(sim.simulate("knee", "recorded", seed=s)) for s in range(3)]
    assert 0.3 < np.mean(hom) < 2.0
    assert np.mean(dis) > 18.0
    assert abs(np.mean(knee) - np.mean(dis)) < 3.0


def test_orientation_none_leaves_quats_empty():
    rec = sim.simulate("finger", None, orientation=None)
    assert rec.quat1 is None and rec.truth.delta is None and rec.truth.quat1 is not None
