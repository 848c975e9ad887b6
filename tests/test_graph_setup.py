"""The set-up of the joint graph (JointGraphSmoother.prepare): the compiled and shortened pieces against their
numpy formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import fft

from factors.joint import DENSITY_FLOOR, _chi2_median, joint_centre_vectors, residual_density


def _centre_reference(gyr, acc, lever, t):
    w, r, tt = np.asarray(gyr, float), np.asarray(lever, float), np.asarray(t, float)
    dw = np.gradient(w, tt, axis=0) if w.shape[0] > 1 else np.zeros_like(w)
    return np.asarray(acc, float) + np.cross(w, np.cross(w, r)) + np.cross(dw, r)


@pytest.mark.parametrize("times", ["uniform", "uneven", "one", "two"])
def test_joint_centre_vectors_equal_the_numpy_formula_bitwise(times: str) -> None:
    rng = np.random.default_rng(7)
    n = {"one": 1, "two": 2}.get(times, 500)
    gyr, acc = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) + [0, 0, 9.81]
    if n > 20:
        gyr[10] = np.nan  # a dropout: NaN there and at its neighbours' angular accelerations
    t = np.cumsum(rng.uniform(0.005, 0.015, n)) if times == "uneven" else np.arange(n) * 0.01
    lever = [0.12, -0.05, 0.3]
    out = joint_centre_vectors(gyr, acc, lever, t)
    np.testing.assert_array_equal(out, _centre_reference(gyr, acc, lever, t))
    with pytest.raises(ValueError, match=r"expected gyr, acc \(N, 3\), lever \(3,\), t \(N,\)"):
        joint_centre_vectors(gyr, acc[:, :2], lever, t)


def _density_reference(res, dt, dof=2):
    """The numpy formulas of factors.joint.residual_density (np.median, the row sum)."""
    a = np.asarray(res, dtype=float)
    a = a[np.isfinite(a).all(axis=1)]
    s = math.sqrt(float(np.median(np.sum(a * a, axis=1))) / _chi2_median(dof))
    x = (a - np.median(a, axis=0)).T
    if not np.any(x):
        return DENSITY_FLOOR, s, dt
    n = x.shape[1]
    m = fft.next_fast_len(2 * n, real=True)
    f = fft.rfft(x, n=m, axis=1)
    ac = fft.irfft((f.real * f.real + f.imag * f.imag).sum(axis=0), n=m)[:n]
    ac = ac / ac[0]
    neg = np.flatnonzero(ac <= 0.0)
    stop = int(neg[0]) if neg.size else n
    tau = max(float(np.sum(ac[:stop])) - 0.5, 0.5) * dt
    return max(s * math.sqrt(2.0 * tau), DENSITY_FLOOR), s, tau


@pytest.mark.parametrize("case", ["white", "correlated", "dropouts", "constant"])
def test_residual_density_equals_the_numpy_formulas_bitwise(case: str) -> None:
    rng = np.random.default_rng(8)
    n = 3001
    res = rng.normal(size=(n, 3)) * 0.01
    if case != "white":
        res = np.cumsum(res, axis=0) * 0.05 + res
    if case == "dropouts":
        res[100:140] = np.nan
        res[2000] = np.nan
    if case == "constant":
        res = np.full((n, 3), 0.25)
    for dof in (2, 3):
        assert residual_density(res, 0.01, dof) == _density_reference(res, 0.01, dof)


def test_rotated_difference_equals_imujoint_quat_bitwise() -> None:
    from estimators.joint_graph import _rotated_difference
    from imujoint import quat as Q

    rng = np.random.default_rng(9)
    q1, q2 = Q.random(400, rng), Q.random(400, rng)
    u, v = rng.normal(size=(400, 3)), rng.normal(size=(400, 3))
    np.testing.assert_array_equal(_rotated_difference(q1, u, q2, v), Q.rotate(q1, u) - Q.rotate(q2, v))


def test_prepare_starts_sensor_2_from_the_heading_smoothers_corrected_orientation() -> None:
    """The initial R2 is Rz(-delta) quat2 of the heading stage: its own corrected quat2 (the same numbers as
    correcting again)."""
    from pathlib import Path

    from estimators.base import unchecked
    from estimators.joint_graph import JointGraphSmoother, _fill
    from imujoint import io
    from imujoint import quat as Q
    from imujoint.angles import correct

    rec = io.load(Path(__file__).resolve().parent / "data" / "data_1D_01.mat")
    with unchecked():
        prob, x0, oriented, chosen = JointGraphSmoother().prepare(rec)
    head = chosen["heading_estimate"]
    q2 = _fill(correct(oriented.quat2, np.nan_to_num(head.delta)))
    np.testing.assert_array_equal(x0.R[:, 1], Q.to_matrix(q2[:: prob.s]))


def test_gravity_sigma_equals_the_numpy_formula_bitwise() -> None:
    from factors.imu import gravity_sigma

    rng = np.random.default_rng(10)
    acc = rng.normal(size=(1000, 3)) * 3 + [0, 0, 9.81]
    acc[5] = np.nan
    dt = rng.uniform(0.005, 0.015, 1000)
    s = np.sqrt(0.01**2 / dt + (np.linalg.norm(acc, axis=1) / 9.8 - 1.0) ** 2)
    np.testing.assert_array_equal(gravity_sigma(acc, 9.8, dt, 0.01), np.where(np.isfinite(s), s, np.inf))
