"""IMU measurement model: accelerometer, gyroscope (with time-variant bias) and magnetometer.

Noise figures are those of a typical consumer-grade MEMS IMU of the class of
the InvenSense MPU-9250 / Bosch BMX055 / BMI160 + BMM150 (data-sheet values:
gyroscope rate noise density 0.007-0.01 deg/s/sqrt(Hz), accelerometer noise
density 150-300 ug/sqrt(Hz), magnetometer RMS noise 0.3-0.6 uT). White noise of
density ``N`` is sampled as a discrete sequence of standard deviation
``N * sqrt(rate)`` (the variance of the sample mean of continuous white noise
over one sample interval).

The gyroscope bias is a constant random offset per axis plus a first-order
Gauss-Markov (Ornstein-Uhlenbeck) drift: slowly varying, bounded in
distribution, with biases of about 1 deg/s occurring across axes and sensors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter

from imujoint import quat as Q

from ._check import check_range

__all__ = ["ImuParams", "ImuSignals", "GRAVITY", "IDEAL", "measure", "gyro_bias"]

Array = NDArray[np.float64]

#: Gravitational acceleration, m/s^2 (earth z up; gravity points along -z).
GRAVITY = 9.81


@dataclass(frozen=True, kw_only=True)
class ImuParams:
    """IMU error model, SI units (rad, s, m), magnetic field in uT.

    Attributes
    ----------
    gyr_noise_density : float, rad/s/sqrt(Hz)
        Gyroscope white noise. Default 0.01 deg/s/sqrt(Hz) (MPU-9250 data sheet).
    acc_noise_density : float, m/s^2/sqrt(Hz)
        Accelerometer white noise. Default 200 ug/sqrt(Hz) = 1.96e-3 m/s^2/sqrt(Hz).
    mag_noise_std : float, uT
        Magnetometer white noise, standard deviation per sample and axis. Default 0.3 uT.
    bias_std : float, rad/s
        Standard deviation of the constant part of the gyroscope bias, per axis.
        Default 0.25 deg/s, so that biases of about 1 deg/s occur in a study of many
        runs (the paper's "biases of about 1 deg/s"; the largest bias norm over 200
        simulated sensors is about 0.9 deg/s); the bias scale of the model (0
        switches bias off). With 0.35 deg/s (and 0.1 deg/s drift) the uncorrected
        homogeneous-field RMSE over 100 runs rises to 1.65 deg, above the paper's
        "about 1 deg".
    bias_drift_std : float, rad/s
        Stationary standard deviation of the slowly varying part, per axis. Default 0.07 deg/s.
    bias_drift_tau : float, s
        Correlation time of the slowly varying part. Default 30 s.
    gravity : float, m/s^2
        Magnitude of gravity. Default 9.81.
    acc_bias_std : float, m/s^2
        Standard deviation of a constant accelerometer bias, per axis. Default 0 (off, and then
        no draw is made, so the other draws are those of a model without it). Consumer MEMS
        accelerometers have zero-g offsets of 20-60 mg (0.2-0.6 m/s^2) before calibration and
        about 0.05-0.2 m/s^2 after it; the rig recordings show 0.1-0.19 m/s^2.
    """

    gyr_noise_density: float = math.radians(0.01)
    acc_noise_density: float = 200e-6 * 9.81
    mag_noise_std: float = 0.3
    bias_std: float = math.radians(0.25)
    bias_drift_std: float = math.radians(0.07)
    bias_drift_tau: float = 30.0
    gravity: float = GRAVITY
    acc_bias_std: float = 0.0

    def __post_init__(self) -> None:
        check_range("gyr_noise_density", self.gyr_noise_density, 0.0, 1.0)
        check_range("acc_noise_density", self.acc_noise_density, 0.0, 10.0)
        check_range("mag_noise_std", self.mag_noise_std, 0.0, 100.0)
        check_range("bias_std", self.bias_std, 0.0, 1.0)
        check_range("bias_drift_std", self.bias_drift_std, 0.0, 1.0)
        check_range("bias_drift_tau", self.bias_drift_tau, 0.0, math.inf, lo_open=True)
        check_range("gravity", self.gravity, 0.0, 100.0)
        check_range("acc_bias_std", self.acc_bias_std, 0.0, 10.0)

    def scaled(self, noise: float = 1.0, bias: float = 1.0) -> ImuParams:
        """A copy with all noise terms multiplied by ``noise`` and both bias terms by ``bias``."""
        check_range("noise", noise, 0.0)
        check_range("bias", bias, 0.0)
        return ImuParams(
            gyr_noise_density=noise * self.gyr_noise_density, acc_noise_density=noise * self.acc_noise_density,
            mag_noise_std=noise * self.mag_noise_std, bias_std=bias * self.bias_std,
            bias_drift_std=bias * self.bias_drift_std, bias_drift_tau=self.bias_drift_tau, gravity=self.gravity,
            acc_bias_std=bias * self.acc_bias_std,
        )


#: Perfect sensor: no noise, no bias.
IDEAL = ImuParams().scaled(noise=0.0, bias=0.0)


@dataclass(frozen=True)
class ImuSignals:
    """Raw signals of one IMU, each (N, 3): gyr rad/s, acc m/s^2, mag uT; the true gyro bias (N, 3) rad/s
    and the true accelerometer bias (3,) m/s^2."""

    gyr: Array
    acc: Array
    mag: Array
    gyr_bias: Array
    acc_bias: Array


def gyro_bias(n: int, rate: float, params: ImuParams, rng: np.random.Generator) -> Array:
    """Gyroscope bias (n, 3) rad/s: constant ``N(0, bias_std)`` plus a Gauss-Markov drift.

    The drift is exact discretisation of ``db = -b / tau dt + sigma sqrt(2 / tau) dW``
    started in its stationary distribution.
    """
    const = rng.normal(0.0, params.bias_std, 3)
    phi = math.exp(-1.0 / (rate * params.bias_drift_tau))
    innov = rng.normal(0.0, params.bias_drift_std * math.sqrt(1.0 - phi * phi), (n, 3))
    x0 = rng.normal(0.0, params.bias_drift_std, 3)
    innov[0] = x0
    drift = lfilter([1.0], [1.0, -phi], innov, axis=0)
    return const + drift


def measure(
    quat: Array,
    omega_earth: Array,
    acc_earth: Array,
    field_earth: Array,
    rate: float,
    params: ImuParams,
    rng: np.random.Generator,
) -> ImuSignals:
    """Raw IMU signals from the exact kinematics of the sensor.

    Parameters
    ----------
    quat : (N, 4)
        True sensor orientation, sensor -> earth.
    omega_earth : (N, 3) rad/s
        Angular velocity in earth coordinates.
    acc_earth : (N, 3) m/s^2
        Acceleration of the sensor's position in earth coordinates (without gravity).
    field_earth : (N, 3) uT
        Magnetic field at the sensor's position in earth coordinates.
    rate : float, Hz
        Sampling rate (sets the discrete noise standard deviations).
    params : ImuParams
    rng : numpy.random.Generator
        Source of the bias and noise draws (bias first, then gyr, acc, mag noise, then the
        accelerometer bias when ``acc_bias_std`` > 0).

    Returns
    -------
    ImuSignals
        ``gyr = w_k + bias + noise``, ``acc = R^T (a + g e_z) + acc_bias + noise`` (specific
        force; at rest ``(0, 0, 9.81)`` for a level sensor), ``mag = R^T B + noise``.

    Notes
    -----
    The gyroscope sample ``w_k`` is the mean body rate over the interval ending at
    ``t_k``, ``log(q_{k-1}^-1 q_k) / dt`` (an IMU's delta-angle output, the convention
    of strapdown integration and of vqf), so that integrating the bias- and
    noise-free samples reproduces the true orientation exactly. The first sample
    is the instantaneous rate ``R^T w``. An instantaneous rate at every sample would
    lag the integrated orientation by half a sample (about 0.5 deg of hinge angle in
    the finger motion).
    """
    n = quat.shape[0]
    inv = Q.conj(quat)
    bias = gyro_bias(n, rate, params, rng)
    sq = math.sqrt(rate)
    rate_true = np.empty((n, 3))
    rate_true[0] = Q.rotate(inv[0], omega_earth[0])
    rate_true[1:] = Q.to_rotvec(Q.mul(inv[:-1], quat[1:])) * rate
    gyr = rate_true + bias + rng.normal(0.0, params.gyr_noise_density * sq, (n, 3))
    g = np.array([0.0, 0.0, params.gravity])
    acc = Q.rotate(inv, acc_earth + g) + rng.normal(0.0, params.acc_noise_density * sq, (n, 3))
    mag = Q.rotate(inv, field_earth) + rng.normal(0.0, params.mag_noise_std, (n, 3))
    acc_bias = rng.normal(0.0, params.acc_bias_std, 3) if params.acc_bias_std > 0 else np.zeros(3)
    return ImuSignals(gyr, acc + acc_bias, mag, bias, acc_bias)
