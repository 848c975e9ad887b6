"""Hinge-axis identification: exact recovery, sign conventions, excitation warnings, the peer, the rig, the CLI."""

from __future__ import annotations

import json
import math
import pickle
from pathlib import Path

import numpy as np
import pytest

import sim
from estimators import AxesFirst, estimate_hinge_axes
from estimators.axes import angle_between_deg, gyro_hinge_axes, hinge_axes, sign_convention
from estimators.registry import make
from eval import rig
from eval.axes import axis_error_deg, qmt_axes, random_mounting, remount, remounted_trial
from imujoint import io
from imujoint import quat as Q
from imujoint_cli.main import main
from imujoint_cli.sidecar import sidecar_path, update_sidecar
from sim.imu import IDEAL

DATA = Path(__file__).resolve().parent / "data"


def _sim(seed=0, duration=22.0, ideal=False, richness=1.0, orientation=None):
    mp = sim.MotionParams(rotation_scale=richness, jitter=0.3)
    return sim.simulate(seed=seed, orientation=orientation, disturbance=None, duration=duration, warmup=0.0,
                        motion=mp, imu=IDEAL if ideal else None)


def _remounted(seed, **kw):
    rec = remount(_sim(seed, **kw), *random_mounting(seed))
    t1, t2 = sign_convention(rec.axis1, rec.axis2)
    return rec.replace(axis1=None, axis2=None), t1, t2


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_free_simulation_recovers_axes_exactly_from_any_mounting(seed):
    rec, t1, t2 = _remounted(seed, ideal=True, duration=10.0)
    a1, a2, info = estimate_hinge_axes(rec, "gyro")
    # measured 1e-14 deg (the chord-form constraint is exact for delta-angle samples); bound 1e-6 rad
    assert math.radians(angle_between_deg(a1, t1)) < 1e-6
    assert math.radians(angle_between_deg(a2, t2)) < 1e-6
    assert info["warnings"] == [] and info["sign_source"] == "rate phase"
    assert np.abs(a1).argmax() == np.abs(t1).argmax() and a1[np.abs(a1).argmax()] > 0  # the documented convention


def test_dropouts_are_left_out():
    rec, t1, t2 = _remounted(3, duration=10.0)
    g1, g2 = np.array(rec.gyr1), np.array(rec.gyr2)
    g1[100:160] = np.nan
    g2[500:520] = np.nan
    a1, a2, info = estimate_hinge_axes(rec.replace(gyr1=g1, gyr2=g2))
    assert info["samples"] == rec.n - 80
    # measured 0.07 / 0.05 deg at the paper's noise; bound 0.3 deg
    assert angle_between_deg(a1, t1) < 0.3 and angle_between_deg(a2, t2) < 0.3


def test_paper_noise_error_and_uncertainty_against_the_scatter_over_seeds_and_the_peer():
    """8 remounted 10 s runs at the paper's noise: errors, calibration of the uncertainty, qmt run live."""
    err, unc, peer = [], [], []
    for seed in range(8):
        rec, t1, t2 = _remounted(seed, duration=10.0)
        a1, a2, info = estimate_hinge_axes(rec)
        p1, p2 = qmt_axes(rec)
        err += [angle_between_deg(a1, t1), angle_between_deg(a2, t2)]
        peer += [axis_error_deg(p1, t1), axis_error_deg(p2, t2)]
        unc += list(info["uncertainty_deg"])
    err, unc, peer = np.array(err), np.array(unc), np.array(peer)
    # measured: max 0.13 deg (target 0.5 deg at the paper's noise levels)
    assert err.max() < 0.5
    # measured RMS error / RMS predicted 0.90 (0.074 / 0.083 deg); bound within a factor of 2
    ratio = np.sqrt(np.mean(err**2) / np.mean(unc**2))
    assert 0.5 < ratio < 2.0
    # the peer on the same data: measured mean 0.068 vs ours 0.068 deg; bound: within 0.02 deg of each other
    assert abs(err.mean() - peer.mean()) < 0.02


def test_flipping_a_sensor_frame_gives_the_same_hinge_angle_up_to_sign():
    """A sensor remounted by 180 deg about an axis perpendicular to its hinge axis (its axis convention flips)."""
    rec = _sim(4, duration=10.0)
    # the true orientations (an exact hinge), so that only the axes and the frames' zero can differ
    rec = rec.replace(quat1=rec.truth.quat1, quat2=rec.truth.quat2, axis1=None, axis2=None)
    base = make("smoother").run(rec)
    for i in (1, 2):
        ax = base.info["identified_axes"][f"axis{i}"]
        perp = np.cross(ax, [0.3, 0.5, 0.8])
        r = Q.from_axis_angle(perp / np.linalg.norm(perp), math.pi)
        kw = {f"gyr{i}": Q.rotate(Q.conj(r), getattr(rec, f"gyr{i}")),
              f"acc{i}": Q.rotate(Q.conj(r), getattr(rec, f"acc{i}")),
              f"mag{i}": Q.rotate(Q.conj(r), getattr(rec, f"mag{i}")),
              f"quat{i}": Q.mul(getattr(rec, f"quat{i}"), r)}
        flipped = make("smoother").run(rec.replace(**kw))
        back = Q.rotate(r, flipped.info["identified_axes"][f"axis{i}"])  # in the original sensor frame
        sign = 1.0 if back @ ax > 0 else -1.0
        if i == 2:
            assert sign == 1.0  # the relative sign follows sensor 1, which did not move
        assert angle_between_deg(back, sign * ax) < 1e-4  # the same physical axis (measured 1e-8 deg)
        d = Q.wrap_to_pi(flipped.angle - sign * base.angle)
        # measured std 1e-9 deg (the same physical axes; the angle's zero moves by a constant); bound 1e-4 deg
        assert np.degrees(np.std(d - np.mean(d))) < 1e-4


def test_warning_when_sensor_1_rests_while_the_joint_moves():
    rec, t1, t2 = _remounted(0, richness=0.0, duration=10.0)  # segment 1 does not turn: the axis stays vertical
    a1, a2, info = estimate_hinge_axes(rec)
    text = " ".join(info["warnings"])
    assert "sensor 1 is at rest" in text and "sensor 2 is at rest" not in text
    assert "within 10 deg of vertical" in text
    assert info["uncertainty_deg"][0] == math.inf and info["uncertainty_deg"][1] < 0.1
    assert angle_between_deg(a2, t2) < 0.5 or angle_between_deg(a2, -t2) < 0.5  # axis2 still found (the rates)


def test_warning_when_the_joint_does_not_move():
    rec, _, _ = _remounted(1, duration=10.0)
    r = Q.from_axis_angle([0.2, 0.9, 0.1], 1.0)
    rigid = rec.replace(gyr2=Q.rotate(Q.conj(r), rec.gyr1), acc2=Q.rotate(Q.conj(r), rec.acc1))  # one rigid body
    info = estimate_hinge_axes(rigid)[2]
    assert any("too little joint motion" in w for w in info["warnings"])


def test_rich_motion_has_no_warnings_and_planar_motion_sign_comes_from_the_accelerometers():
    info = estimate_hinge_axes(_remounted(2, duration=10.0)[0])[2]
    assert info["warnings"] == [] and info["sign_source"] == "rate phase"
    rec, t1, t2 = _remounted(2, richness=0.1, duration=22.0)  # nearly planar: the rate phase cannot tell the sign
    a1, a2, info = estimate_hinge_axes(rec)
    assert info["sign_source"] == "accelerometers"
    assert angle_between_deg(a2, t2) < 1.0  # the relative sign right (signed error; measured 0.04 deg)


def test_orientation_method_refines_from_the_gyro_start():
    rec, t1, t2 = _remounted(5, duration=22.0)
    import imujoint

    rec = imujoint.orient(rec, "vqf9d_norej")
    a1, a2, info = estimate_hinge_axes(rec, "orientation")
    assert info["method"] == "orientation" and info["start"]["method"] == "gyro"
    # measured 0.07 / 0.12 deg (the fusion's relative tilt error); bound 1 deg
    assert angle_between_deg(a1, t1) < 1.0 and angle_between_deg(a2, t2) < 1.0
    g1, g2, _ = estimate_hinge_axes(rec, "orientation", axis1=t1, axis2=t2)
    assert angle_between_deg(g1, a1) < 0.5
    # orientations alone (no gyroscopes): "auto" takes the orientation method, started from the principal
    # axes of the uncorrected relative orientation
    o1, o2, info = estimate_hinge_axes(rec.replace(gyr1=None, gyr2=None))
    assert info["method"] == "orientation" and info["start"]["method"].startswith("principal axes")
    assert angle_between_deg(o1, t1) < 1.0 and angle_between_deg(o2, t2) < 1.0  # measured 0.05 / 0.11 deg
    # hinge_axes (the relative smoother's step) is the same function
    from estimators import relative_smoother

    assert relative_smoother.hinge_axes is hinge_axes


def test_bad_arguments():
    rec, _, _ = _remounted(0, duration=2.0)
    with pytest.raises(ValueError, match='invalid axis method "x" .valid: auto, gyro, orientation'):
        estimate_hinge_axes(rec, "x")
    with pytest.raises(ValueError, match="invalid rest_rate=-1"):
        estimate_hinge_axes(rec, rest_rate=-1)
    with pytest.raises(ValueError, match="needs Recording fields quat1, quat2"):
        estimate_hinge_axes(rec, "orientation")
    with pytest.raises(ValueError, match="at least 10 samples"):
        gyro_hinge_axes(rec.t[:5], rec.gyr1[:5], rec.gyr2[:5])


def test_registry_identifies_missing_axes_once_for_every_estimator():
    rec = _sim(6, duration=8.0, orientation="vqf9d_norej")
    bare = rec.replace(axis1=None, axis2=None)
    a1, a2, _ = estimate_hinge_axes(bare)
    for name in ("filter", "smoother", "smoother_rel", "mhe"):
        est = make(name)
        assert isinstance(est, AxesFirst)
        out = est.run(bare)
        ident = out.info["identified_axes"]
        np.testing.assert_allclose(ident["axis1"], a1)
        ref = make(name).run(bare.replace(axis1=a1, axis2=a2))
        assert "identified_axes" not in ref.info
        np.testing.assert_allclose(out.angle, ref.angle, equal_nan=True)
    est = pickle.loads(pickle.dumps(make("smoother")))  # studies send estimators to worker processes
    assert est.name == "smoother" and est.run(rec).info["method"] == "smoother"


def test_cli_auto_axes_on_the_bundled_trial(tmp_path, capsys):
    out = tmp_path / "o.csv"
    (tmp_path / "o.json").write_text(json.dumps({"stale": 1}))  # an earlier run's sidecar: replaced
    assert main(["estimate", str(DATA / "data_1D_01.mat"), "--method", "smoother", "--axis1", "auto",
                 "--axis2", "auto", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "joint axes identified (gyro): axis1 [" in printed and "excitation" in printed
    doc = json.loads((tmp_path / "o.json").read_text())
    assert "stale" not in doc and doc["orientation"]["used"] == "vqf6d_offline"  # the axes merge beside it
    ax = doc["axes"]
    assert ax["source"] == "identified" and ax["method"] == "gyro" and ax["warnings"] == []
    # the rig's hinge is sensor y: measured 0.63 / 0.69 deg from it; bound 2 deg
    assert angle_between_deg(ax["axis1"], [0, 1, 0]) < 2.0 and angle_between_deg(ax["axis2"], [0, 1, 0]) < 2.0
    assert len(ax["uncertainty_deg"]) == 2 and max(ax["uncertainty_deg"]) < 0.5
    header = out.read_text().splitlines()[0]
    assert header.startswith("t,angle_deg,delta_deg")


def test_cli_identifies_axes_when_the_file_has_none(tmp_path, capsys):
    rec = _sim(7, duration=6.0, orientation="vqf9d_norej")
    p = tmp_path / "rec.npz"
    io.save(p, rec.replace(axis1=None, axis2=None))
    out = tmp_path / "o.csv"
    assert main(["estimate", str(p), "--method", "smoother", "-o", str(out)]) == 0
    assert "joint axes identified" in capsys.readouterr().out
    assert json.loads((tmp_path / "o.json").read_text())["axes"]["source"] == "identified"
    assert main(["estimate", str(p), "--axis1", "auto", "--axis2", "0,1,0", "-o", str(out)]) == 2
    assert "expected both auto or both x,y,z" in capsys.readouterr().err


def test_simulation_tables_and_figure(tmp_path, monkeypatch):
    import eval.axes as E

    monkeypatch.setattr(E, "LENGTHS_S", (3.0,))
    monkeypatch.setattr(E, "RICHNESS", (0.0,))
    monkeypatch.setattr(E, "FAMILIES", {"finger, EJ 1 deg": ("finger", 1.0)})
    study = E.sim_study(1)
    text = E.sim_tables(study)
    assert "| 3 | " in text and "| 0 | " in text and "| finger, EJ 1 deg | " in text
    assert "inf (a sensor at rest)" in text and "| 1/1 |" in text  # richness 0: warned
    assert E.plot_sim(study, tmp_path / "f.png").stat().st_size > 1000


def test_sidecar_merge_is_atomic_and_keeps_other_keys(tmp_path):
    p = sidecar_path(tmp_path / "o.csv")
    update_sidecar(tmp_path / "o.csv", {"a": {"x": np.arange(2)}})
    update_sidecar(tmp_path / "o.csv", {"b": math.nan, "c": [np.float64(np.inf), 1.5]})
    assert json.loads(p.read_text()) == {"a": {"x": [0, 1]}, "b": None, "c": [None, 1.5]}
    assert [f.name for f in tmp_path.iterdir()] == ["o.json"]  # no temporary file left behind


@pytest.mark.slow
def test_rig_trials_remounted_within_the_targets_and_better_than_the_peer(shared):
    paths = rig.trial_paths(shared)
    if len(paths) != 5:
        pytest.skip(f"expected the five data_1D_*.mat trials in {rig.rig_dir(shared)}, found {len(paths)}")
    ours, peer = [], []
    for k, p in enumerate(paths):
        rec, r1, r2, _ = remounted_trial(p, seed=k)
        a1, a2, info = estimate_hinge_axes(rec)
        assert info["warnings"] == []
        ours.append((axis_error_deg(a1, r1, signed=True), axis_error_deg(a2, r2, signed=True)))
        q1, q2 = qmt_axes(rec)
        peer.append((axis_error_deg(q1, r1), axis_error_deg(q2, r2)))
    ours, peer = np.array(ours), np.array(peer)
    # measured mean 0.06 / 0.17 deg, max 0.10 / 0.21 deg (targets: mean 0.7, max 2); bounds: mean 0.35, max 0.6
    assert (ours.mean(axis=0) < 0.35).all() and (ours.max(axis=0) < 0.6).all()
    # the peer, live: measured mean 0.15 / 0.29 deg; ours better on the mean of each sensor
    assert (ours.mean(axis=0) < peer.mean(axis=0)).all()


def test_rig_end_to_end_with_estimated_axes(shared):
    from eval.axes import rig_trial

    paths = rig.trial_paths(shared)
    if not paths:
        pytest.skip(f"no data_1D_*.mat trials in {rig.rig_dir(shared)}")
    row = rig_trial(paths[1], seed=1)
    # measured 0.465 vs 0.460 deg (loss 0.005 deg); target loss <= 0.05 deg, bound 0.03 deg for this trial
    assert row["rmse_gyro"] - row["rmse_reference"] < 0.03
