"""Registry entries of the raw-IMU factors on rotation variables (:mod:`factors.imu`, :mod:`factors.joint`,
:mod:`factors.prior`), so that :func:`factors.registry.check_factor` checks them like every other factor.

Each entry evaluates the factor's own kernel for one instance and names its gtsam version (the
``CustomFactor`` wrappers that call the same kernel, or gtsam's built-in ``PriorFactorRot3``). The
variables are ``Rot3`` keyframe orientations (right perturbations) and ``Vector3`` gyroscope biases.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from . import imu, joint, prior, so3
from .registry import FactorSpec, register

__all__: list[str] = []

Array = NDArray[np.float64]

_RATE = 100.0  # Hz, the sampling rate of the examples


def _unit_noise(dim: int):  # noqa: ANN202 - a gtsam noise model
    import gtsam

    return gtsam.noiseModel.Unit.Create(dim)


def _segment_example(rng: np.random.Generator, n: int) -> tuple[Array, Array]:
    """Gyroscope rates (n, 3) rad/s and intervals (n,) s of one keyframe segment (first row: the keyframe)."""
    return rng.normal(scale=2.0, size=(n, 3)), np.full(n, 1.0 / _RATE)


def _at_sample(gyr: Array, dt: Array, b: Array) -> tuple[Array, Array]:
    """Preintegrated rotation from the keyframe to the segment's last sample and its bias Jacobian."""
    if gyr.shape[0] == 1:
        return np.eye(3), np.zeros((3, 3))
    D, J, _ = imu.segment(gyr, dt, b, 0.0, 0.0)
    return D, J


# --- gyroscope between keyframes: (R_a, R_b, bias) ------------------------------------------------------------------

def _gyro_residual(data: tuple, Ra: Array, Rb: Array, b: Array) -> tuple[Array, list[Array]]:
    gyr, dt, gyro_var = data
    D, J, var = imu.segment(gyr, dt, b, gyro_var, 0.0)
    r, Ja, Jb, Jp = imu.gyro_rows(Ra[None], Rb[None], D[None], J[None], np.array([1.0 / math.sqrt(var)]))
    return r[0], [Ja[0], Jb[0], Jp[0]]


def _gyro_example(rng: np.random.Generator) -> tuple[tuple, list[Array]]:
    gyr, dt = _segment_example(rng, 6)
    Ra = so3.exp(rng.normal(size=3))
    D, _, _ = imu.segment(gyr, dt, np.zeros(3), 0.0, 0.0)
    Rb = Ra @ D @ so3.exp(0.05 * rng.normal(size=3))
    return (gyr, dt, 9e-6), [Ra, Rb, 0.02 * rng.normal(size=3)]


register(FactorSpec(
    name="imu_gyro", dims=(3, 3, 3), kinds=("rot3", "rot3", "vector"), residual=_gyro_residual,
    gtsam_factor=lambda data, keys: imu.gyro_custom_factor(keys[0], keys[1], keys[2], data[0], data[1], data[2],
                                                           0.0, _unit_noise(3)),
    example=_gyro_example))


# --- gravity direction of one sample: (R_keyframe, bias) --------------------------------------------------------------

def _gravity_residual(data: tuple, Rk: Array, b: Array) -> tuple[Array, list[Array]]:
    gyr, dt, f, sigma = data
    D, J = _at_sample(gyr, dt, b)
    r, JR = imu.gravity_rows((Rk @ D)[None], f[None], np.array([1.0 / sigma]))
    Jk, Jp = imu.attach(JR, D[None], J[None])
    return r[0], [Jk[0], Jp[0]]


def _gravity_example(rng: np.random.Generator) -> tuple[tuple, list[Array]]:
    gyr, dt = _segment_example(rng, int(rng.integers(1, 6)))
    Rk = so3.exp(rng.normal(size=3))
    f = 9.81 * (Rk.T[:, 2] + 0.1 * rng.normal(size=3))
    return (gyr, dt, f, 0.07), [Rk, 0.02 * rng.normal(size=3)]


register(FactorSpec(
    name="imu_gravity", dims=(3, 3), kinds=("rot3", "vector"), residual=_gravity_residual,
    gtsam_factor=lambda data, keys: imu.gravity_custom_factor(keys[0], keys[1], data[0], data[1], data[2], data[3],
                                                              _unit_noise(3)),
    example=_gravity_example))


# --- agreement of two sensors' vectors (hinge axis, joint-centre acceleration): (R1_k, R2_k, b1, b2) -----------------

def _agreement_residual(data: tuple, R1: Array, R2: Array, b1: Array, b2: Array) -> tuple[Array, list[Array]]:
    seg1, seg2, u, v, sigma = data
    D1, J1 = _at_sample(*seg1, b1)
    D2, J2 = _at_sample(*seg2, b2)
    r, JR1, JR2 = joint.agreement_rows((R1 @ D1)[None], u[None], (R2 @ D2)[None], v[None], np.array([1.0 / sigma]))
    a1, p1 = imu.attach(JR1, D1[None], J1[None])
    a2, p2 = imu.attach(JR2, D2[None], J2[None])
    return r[0], [a1[0], a2[0], p1[0], p2[0]]


def _agreement_example(rng: np.random.Generator) -> tuple[tuple, list[Array]]:
    n = int(rng.integers(1, 6))
    seg1, seg2 = _segment_example(rng, n), _segment_example(rng, n)
    R1, R2 = so3.exp(rng.normal(size=3)), so3.exp(rng.normal(size=3))
    u = rng.normal(size=3)
    v = R2.T @ R1 @ u + 0.1 * rng.normal(size=3)
    return (seg1, seg2, u, v, 0.03), [R1, R2, 0.02 * rng.normal(size=3), 0.02 * rng.normal(size=3)]


register(FactorSpec(
    name="joint_agreement", dims=(3, 3, 3, 3), kinds=("rot3", "rot3", "vector", "vector"),
    residual=_agreement_residual,
    gtsam_factor=lambda data, keys: joint.agreement_custom_factor(*keys, data[0], data[1], data[2], data[3], data[4],
                                                                  _unit_noise(3)),
    example=_agreement_example))


# --- Gaussian prior on one rotation (marginalised fixed-lag window): gtsam's PriorFactorRot3 ------------------------

def _prior_residual(data: tuple, R: Array) -> tuple[Array, list[Array]]:
    Rp, Lt = data
    r, J = prior.rotation_prior_rows(np.ascontiguousarray(R[None]), Rp[None], Lt)
    return r, [J]


def _prior_example(rng: np.random.Generator) -> tuple[tuple, list[Array]]:
    A = rng.normal(size=(3, 3))
    info = A @ A.T + 3.0 * np.eye(3)
    Rp = so3.exp(rng.normal(size=3))
    return (Rp, np.linalg.cholesky(info).T), [Rp @ so3.exp(0.3 * rng.normal(size=3))]


def _prior_gtsam(data: tuple, keys: list[int]):  # noqa: ANN202 - a gtsam factor
    import gtsam

    Rp, Lt = data
    return gtsam.PriorFactorRot3(keys[0], gtsam.Rot3(Rp), gtsam.noiseModel.Gaussian.SqrtInformation(Lt))


register(FactorSpec(name="rotation_prior", dims=(3,), kinds=("rot3",), residual=_prior_residual,
                    gtsam_factor=_prior_gtsam, example=_prior_example))
