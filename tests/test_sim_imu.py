"""IMU error model and parameter validation of the simulation."""

from __future__ import annotations

import math

import numpy as np
import pytest

import sim
from imujoint import quat as Q
from sim.imu import ImuParams, gyro_bias, measure


def test_noise_standard_deviations_follow_the_densities():
    p = ImuParams(bias_std=0.0, bias_drift_std=0.0)
    rng = np.random.default_rng(0)
    n, rate = 40000, 100.0
    q = np.tile([1.0, 0, 0, 0], (n, 1))
    z = np.zeros((n, 3))
    s = measure(q, z, z, z, rate, p, rng)
    np.testing.assert_allclose(s.gyr.std(axis=0), math.radians(0.01) * 10.0, rtol=0.03)
    np.testing.assert_allclose((s.acc - [0, 0, 9.81]).std(axis=0), 200e-6 * 9.81 * 10.0, rtol=0.03)
    np.testing.assert_allclose(s.mag.std(axis=0), 0.3, rtol=0.03)


def test_gyro_bias_statistics():
    p = ImuParams()
    rate = 100.0
    b = np.array([gyro_bias(3700, rate, p, np.random.default_rng(k)) for k in range(300)])  # (runs, N, 3)
    total = math.hypot(p.bias_std, p.bias_drift_std)
    assert b[:, 0].std() == pytest.approx(total, rel=0.1)
    # slowly varying: the drift over 37 s is of the order of the drift std, not of the bias
    change = np.abs(b[:, -1] - b[:, 0])
    assert 0.3 * p.bias_drift_std < np.median(change) < 2.0 * p.bias_drift_std
    # biases of about 1 deg/s occur in a study: largest bias norm among 300 sensors near 1 deg/s,
    # typical largest axis of a two-sensor run about 0.4 deg/s
    per_run = np.abs(b[:, 0]).reshape(150, 6).max(axis=1)
    assert 0.3 < np.degrees(np.median(per_run)) < 0.6
    assert 0.7 < np.degrees(np.linalg.norm(b[:, 0], axis=1).max()) < 1.5


def test_bias_scale_parameter_scales_the_bias():
    rec0 = sim.simulate("finger", None, seed=2, orientation=None, imu=ImuParams().scaled(bias=0.0))
    rec2 = sim.simulate("finger", None, seed=2, orientation=None, imu=ImuParams().scaled(bias=2.0))
    assert np.abs(rec0.meta["gyr_bias1"]).max() == 0.0
    np.testing.assert_allclose(rec2.gyr1 - rec0.gyr1, rec2.meta["gyr_bias1"], atol=1e-12)


@pytest.mark.parametrize(
    ("cls", "kw", "name"),
    [
        (ImuParams, {"gyr_noise_density": -1.0}, "gyr_noise_density"),
        (ImuParams, {"bias_drift_tau": 0.0}, "bias_drift_tau"),
        (sim.MotionParams, {"segment_length": 0.0}, "segment_length"),
        (sim.MotionParams, {"jitter": 0.9}, "jitter"),
        (sim.EarthField, {"dip": 2.0}, "dip"),
        (sim.DisturbanceWindow, {"duration": 1.0}, "duration"),
        (sim.RecordedField, {"trial": 7}, "trial"),
        (sim.RecordedField, {"speed": 0.0}, "speed"),
        (sim.DipoleField, {"count": 2.5}, "count"),
    ],
)
def test_params_validation_names_field_value_and_range(cls, kw, name):
    with pytest.raises(ValueError, match=name) as e:
        cls(**kw)
    msg = str(e.value)
    assert "valid" in msg and str(next(iter(kw.values()))) in msg


def test_params_are_frozen_and_keyword_only():
    p = ImuParams()
    with pytest.raises(AttributeError):
        p.bias_std = 1.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        ImuParams(0.1)  # type: ignore[misc]


def test_simulate_rejects_invalid_names():
    with pytest.raises(ValueError, match=r"scenario.*finger, knee"):
        sim.simulate("elbow")
    with pytest.raises(ValueError, match=r"disturbance.*recorded, dipoles"):
        sim.simulate(disturbance="magnet")
    with pytest.raises(ValueError, match=r"orientation.*vqf6d"):
        sim.simulate(orientation="madgwick")
    with pytest.raises(ValueError, match="es_deg"):
        sim.simulate(es_deg=-1.0)
    with pytest.raises(ValueError, match="seed"):
        sim.simulate(seed=-3)


@pytest.mark.parametrize(
    ("call", "msg"),
    [
        (lambda: sim.simulate(ej_deg="3"), r"invalid ej_deg='3' \(valid: a real number in \[0.0, 180.0\], got str\)"),
        (lambda: sim.simulate(rate="100"), r"invalid rate='100' \(valid: a real number in \[1.0, 10000.0\], got str\)"),
        (lambda: sim.simulate(es_deg=True),
         r"invalid es_deg=True \(valid: a real number in \[0.0, 360.0\], got bool\)"),
        (lambda: sim.simulate(duration=None), r"invalid duration=None \(valid: a real number in .*got NoneType\)"),
        (lambda: sim.simulate(seed=1.0), r"invalid seed=1.0 \(valid: an integer in \[0, inf\), got float\)"),
        (lambda: sim.simulate(seed=True), r"invalid seed=True \(valid: an integer in \[0, inf\), got bool\)"),
        (lambda: sim.simulate(scenario=1), r"invalid scenario=1 \(valid: one of finger, knee, horizontal, got int\)"),
        (lambda: sim.simulate(disturbance=0),
         r"invalid disturbance=0 \(valid: one of recorded, dipoles, None, got int\)"),
        (lambda: sim.simulate(imu={"bias_std": 0.0}),
         r"invalid imu=\{'bias_std': 0.0\} \(valid: ImuParams or None, got dict\)"),
        (lambda: sim.simulate(vqf_params=[1]), r"invalid vqf_params=\[1\] \(valid: dict or None, got list\)"),
        (lambda: ImuParams(gyr_noise_density="0.001"),
         r"invalid gyr_noise_density='0.001' \(valid: a real number in \[0.0, 1.0\], got str\)"),
        (lambda: ImuParams().scaled(noise="2"), r"invalid noise='2' \(valid: a real number in \[0.0, inf\), got str\)"),
        (lambda: sim.MotionParams(jitter=np.array([0.1])), r"invalid jitter=array\(\[0.1\]\) .*got ndarray\)"),
        (lambda: sim.EarthField(norm=np.bool_(True)), r"invalid norm=.*True_? \(valid: a real number .*got bool_?\)"),
        (lambda: sim.RecordedField(trial=30.0), r"invalid trial=30.0 \(valid: an integer in 30, 31, got float\)"),
        (lambda: sim.RecordedField(trial="30"), r"invalid trial='30' \(valid: an integer in 30, 31, got str\)"),
        (lambda: sim.RecordedField(trial=True), r"invalid trial=True \(valid: an integer in 30, 31, got bool\)"),
        (lambda: sim.RecordedField(trial=np.int64(32)), r"invalid trial=.*32\)? \(valid: 30, 31\)"),
        (lambda: sim.RecordedField(start="1"), r"invalid start='1' \(valid: a real number in .*got str\)"),
        (lambda: sim.RecordedField().deviation(np.zeros(2), sim.DisturbanceWindow(), sensor=1.0),
         r"invalid sensor=1.0 \(valid: an integer in 1, 2, got float\)"),
        (lambda: sim.DipoleField(count=5.0), r"invalid count=5.0 \(valid: an integer in \[1, 100\], got float\)"),
        (lambda: sim.DipoleField(count=True), r"invalid count=True \(valid: an integer in \[1, 100\], got bool\)"),
        (lambda: sim.mounting_error("0.1", np.random.default_rng(0)), r"invalid es='0.1' .*got str\)"),
    ],
)
def test_parameter_types_are_checked_by_name(call, msg):
    """Strings, bools, arrays and floats where an integer is meant: a ValueError naming field, kind and type."""
    with pytest.raises(ValueError, match=msg):
        call()


def test_numpy_scalars_are_accepted():
    assert sim.RecordedField(trial=np.int64(31)).deviation(np.zeros(2), sim.DisturbanceWindow(), 2).shape == (2, 3)
    assert sim.DipoleField(count=np.int32(3)).count == 3
    assert ImuParams(bias_std=np.float32(0.01)).scaled(noise=np.float64(2.0)).bias_std == pytest.approx(0.01)
    rec = sim.simulate(seed=np.int64(2), es_deg=np.float64(3.0), rate=np.int64(50), orientation=None,
                       duration=2.0, warmup=1.0)
    assert rec.meta["seed"] == 2 and rec.meta["rate"] == 50.0 and rec.n == 100


def test_magnetometer_measures_field_in_sensor_frame():
    rec = sim.simulate("finger", "dipoles", seed=1, orientation=None, imu=sim.imu.IDEAL)
    np.testing.assert_allclose(Q.rotate(rec.truth.quat1, rec.mag1), rec.meta["field1"], atol=1e-9)
