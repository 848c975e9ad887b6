"""Reference alignment: known rotation, lag and glitches on synthetic data; the bundled rig trial."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import imujoint
from eval.alignment import (
    AlignmentParams,
    align_reference,
    aligned_recording,
    estimate_alignment,
    fit_rotation,
    interval_rates,
    resample_quat,
)
from imujoint import Recording, Truth
from imujoint import quat as Q
from imujoint.recording import InputError

FIXTURE = Path(__file__).resolve().parent / "data" / "data_1D_01.mat"
RATE = 50.0
LAG = 0.0073  # s, the reference is late by 0.365 samples
Q_BI1 = Q.from_rotvec([0.05, -0.03, 0.08])  # IMU 1 -> marker body 1, 5.6 deg
Q_BI2 = Q.from_rotvec([-0.02, 0.06, -0.04])  # IMU 2 -> marker body 2, 4.3 deg
GLITCH1 = [(400, 1), (900, 3)]  # (first raw sample, length) of reference glitches, body 1
GLITCH2 = [(1200, 1)]


def _motion(t: np.ndarray, seed: int) -> np.ndarray:
    """Smooth 3-D orientation trajectory (N, 4) at times t, rates up to a few rad/s."""
    rng = np.random.default_rng(seed)
    amp = rng.uniform(0.5, 1.2, (3, 3))
    freq = rng.uniform(0.15, 0.8, (3, 3))
    phase = rng.uniform(0, 2 * np.pi, (3, 3))
    rv = np.sum(amp[None] * np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None]), axis=2)
    return Q.from_rotvec(rv)


def _synthetic(n: int = 1500, noise: float = 0.005, glitches: bool = True) -> tuple[Recording, np.ndarray]:
    """Recording with gyros from known IMU motion and a rotated, delayed, glitched reference.

    Returns the recording and the expected glitch mask of the aligned (resampled) reference.
    """
    rng = np.random.default_rng(7)
    t = np.arange(n) / RATE
    expected = np.zeros(n, dtype=bool)
    kw = {}
    for i, (seed, q_bi, gl) in enumerate(((1, Q_BI1, GLITCH1), (2, Q_BI2, GLITCH2)), start=1):
        q_imu = _motion(t, seed)
        # gyro sample k: the mean rate over (t_{k-1}, t_k] (strapdown convention)
        g = np.empty((n, 3))
        g[1:] = interval_rates(q_imu, t)
        g[0] = g[1]
        g += noise * rng.standard_normal((n, 3))
        # reference body orientation, sampled late by LAG: q_ref_body(t_k) = q_imu(t_k - LAG) * q_bi^-1
        ref = Q.mul(_motion(t - LAG, seed), Q.conj(q_bi))
        if glitches:
            for k0, length in gl:
                jump = Q.from_rotvec(np.radians(12.0) * np.array([0.6, -0.48, 0.64]))
                ref[k0 : k0 + length] = Q.mul(ref[k0 : k0 + length], jump)
                # resampled sample j interpolates raw j and j+1 (0 < LAG < ts): raw k spoils j = k-1, k
                expected[k0 - 1 : k0 + length] = True
        kw[f"gyr{i}"] = g
        kw[f"ref{i}"] = ref
    rec = Recording(t=t, gyr1=kw["gyr1"], gyr2=kw["gyr2"], axis1=[0, 1, 0], axis2=[0, 1, 0],
                    truth=Truth(quat1=kw["ref1"], quat2=kw["ref2"]))
    return rec, expected


@pytest.fixture(scope="module")
def synthetic():
    rec, expected = _synthetic()
    return rec, expected, estimate_alignment(rec)


def test_recovers_rotation(synthetic):
    _, _, al = synthetic
    for got, want in ((al.q_body_imu1, Q_BI1), (al.q_body_imu2, Q_BI2)):
        err = np.degrees(Q.angle(Q.mul(Q.conj(want), got)))
        assert err < 0.1


def test_recovers_lag(synthetic):
    _, _, al = synthetic
    assert al.lag == pytest.approx(LAG, abs=1e-3)
    # no clock drift where there is none: measured 1.2 ppm (0.03 ms at the ends of the 30 s); bound 5 ppm
    assert abs(al.drift) < 5e-6


def test_finds_all_glitches_without_false_positives(synthetic):
    _, expected, al = synthetic
    np.testing.assert_array_equal(np.flatnonzero(al.glitch), np.flatnonzero(expected))
    assert al.n_glitch == 8


def test_no_glitches_on_clean_reference():
    rec, _ = _synthetic(glitches=False)
    al = estimate_alignment(rec)
    assert al.n_glitch == 0
    assert al.lag == pytest.approx(LAG, abs=1e-3)


def test_aligned_reference_matches_imu_motion(synthetic):
    """The aligned reference is the IMU orientation: q_ref_body(t + lag) * q_body_imu."""
    rec, expected, al = synthetic
    out = aligned_recording(rec, al)
    t = rec.t
    for i, seed in ((1, 1), (2, 2)):
        q = getattr(out.truth, f"quat{i}")
        ok = np.isfinite(q).all(1)
        assert np.all(~ok[expected])  # glitch samples are NaN
        err = np.degrees(Q.angle(Q.mul(Q.conj(_motion(t, seed)[ok]), q[ok])))
        assert np.max(err) < 0.2


def test_rotation_side_lowers_the_residual(synthetic):
    """Applying q_body_imu on the right (q_ref * q_bi) explains the gyro; the other side does not."""
    rec, _, al = synthetic
    t = rec.t
    ref = resample_quat(t, rec.truth.quat1, t + al.lag)
    g = rec.gyr1[1:]

    def res(q: np.ndarray) -> float:
        r = np.linalg.norm(interval_rates(q, t) - g, axis=1)
        return float(np.nanmedian(r))

    right = res(Q.mul(ref, al.q_body_imu1))
    left = res(Q.mul(al.q_body_imu1, ref))
    assert right < 0.02
    assert left > 3 * right
    assert al.residual_rms[0] < al.residual_rms_raw[0]


def test_fit_rotation_exact_and_with_bias():
    rng = np.random.default_rng(3)
    b = rng.standard_normal((200, 3))
    q = Q.from_rotvec([0.3, -0.2, 0.5])
    c = np.array([0.01, -0.02, 0.03])
    a = Q.rotate(q, b - c)
    got, _ = fit_rotation(a, b - c)
    assert np.degrees(Q.angle(Q.mul(Q.conj(q), got))) < 1e-8
    got, cb = fit_rotation(a, b, fit_bias=True, iterations=20)
    assert np.degrees(Q.angle(Q.mul(Q.conj(q), got))) < 1e-3
    np.testing.assert_allclose(cb, c, atol=1e-4)


def test_resample_quat_hits_samples_and_midpoints():
    t = np.arange(5) * 0.02
    q = Q.from_rotvec(np.outer(np.arange(5), [0.0, 0.0, 0.1]))
    np.testing.assert_allclose(resample_quat(t, q, t), q, atol=1e-12)
    mid = resample_quat(t, q, t[:-1] + 0.01)
    np.testing.assert_allclose(Q.to_rotvec(mid)[:, 2], 0.1 * np.arange(4) + 0.05, atol=1e-12)
    out = resample_quat(t, q, np.array([-0.001, 0.081]))
    assert np.isnan(out).all()


def test_input_errors_say_what_was_expected():
    with pytest.raises(ValueError, match="lag_max"):
        AlignmentParams(lag_max=-1.0)
    with pytest.raises(ValueError, match="glitch_gap"):
        AlignmentParams(glitch_gap=0)
    with pytest.raises(InputError, match=r"\(K, 3\)"):
        fit_rotation(np.zeros((5, 3)), np.zeros((5, 2)))
    rec = Recording(t=np.arange(20) / RATE, gyr1=np.zeros((20, 3)), gyr2=np.zeros((20, 3)))
    with pytest.raises(InputError, match="truth.quat1"):
        estimate_alignment(rec)


# --- the bundled rig trial (measured: lag -9.04 ms, drift 140 ppm, 8 glitch samples) -----------------------------


@pytest.fixture(scope="module")
def rig():
    rec = imujoint.io.load(FIXTURE)
    return (rec, *align_reference(rec))


def test_rig_glitches_and_lag(rig):
    rec, _, al = rig
    assert al.n_glitch == 8
    # one episode around samples 745-749 (jumps of up to 80 deg), one around 801-803 (800 too with a constant lag)
    np.testing.assert_array_equal(np.flatnonzero(al.glitch), [745, 746, 747, 748, 749, 801, 802, 803])
    assert al.lag == pytest.approx(-0.00904, abs=1e-3)
    # the optical clock runs 140 ppm apart from the IMUs' (windowed lags: -11.1 ms at 15 s, -7.0 ms at 45 s)
    assert al.drift == pytest.approx(140e-6, abs=20e-6)
    assert np.all(al.residual_rms < 0.6 * al.residual_rms_raw)
    # marker frames are close to the IMU frames (below 1 deg)
    assert max(al.rotation_deg()) < 1.0


def test_rig_aligned_truth_angle(rig):
    rec, aligned, al = rig
    a = aligned.truth.angle
    assert np.all(np.isnan(a[al.glitch]))
    ok = np.isfinite(a)
    assert ok.sum() >= rec.n - al.n_glitch - 1
    # the alignment changes the reference angle by a small amount (rotations < 1 deg, lag < 1 sample)
    d = np.degrees(np.abs(Q.wrap_to_pi(a[ok] - rec.truth.angle[ok])))
    assert np.median(d) < 2.0


def test_lag_outside_the_search_range_is_an_error(synthetic):
    """A reference further out of step than lag_max: an error, not a lag silently capped at the edge."""
    rec, _, _ = synthetic
    with pytest.raises(ValueError, match=r"expected the reference lag within \+-4 ms, got .* at the edge"):
        estimate_alignment(rec, AlignmentParams(lag_max=0.004, lag_step=0.002))


def test_recovers_clock_drift():
    """A reference whose clock runs 150 ppm apart (the rig: 85-150 ppm): lag and drift recovered; the constant-lag
    fit leaves a larger rate residual."""
    n, drift = 3000, 150e-6
    t = np.arange(n) / RATE
    tm = 0.5 * (t[0] + t[-1])
    rng = np.random.default_rng(3)
    kw = {}
    for i, seed in ((1, 1), (2, 2)):
        g = np.empty((n, 3))
        g[1:] = interval_rates(_motion(t, seed), t)
        g[0] = g[1]
        kw[f"gyr{i}"] = g + 0.005 * rng.standard_normal((n, 3))
        # the reference at IMU time t shows the motion of IMU time t - LAG - drift (t - tm)
        kw[f"ref{i}"] = _motion(t - LAG - drift * (t - tm), seed)
    rec = Recording(t=t, gyr1=kw["gyr1"], gyr2=kw["gyr2"], axis1=[0, 1, 0], axis2=[0, 1, 0],
                    truth=Truth(quat1=kw["ref1"], quat2=kw["ref2"]))
    al = estimate_alignment(rec)
    # measured: drift within 0.12 ppm, lag within 0.001 ms; bounds 3 ppm and 0.1 ms
    assert al.drift == pytest.approx(drift, abs=3e-6)
    assert al.lag == pytest.approx(LAG, abs=1e-4)
    const = estimate_alignment(rec, AlignmentParams(fit_drift=False))
    assert const.drift == 0.0
    assert np.all(al.residual_rms < 0.8 * const.residual_rms)
    np.testing.assert_allclose(al.reference_time(t), t + LAG + drift * (t - tm), atol=1e-4)
