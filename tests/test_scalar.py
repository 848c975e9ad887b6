"""The compiled scalar helpers of the estimator kernels against numpy/libm."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from estimators._scalar import atan2, half_angle


@numba.njit(cache=True)
def _atan2_all(y, x, out):  # pragma: no cover - compiled
    for i in range(y.size):
        out[i] = atan2(y[i], x[i])


@numba.njit(cache=True)
def _half_all(a, oc, os):  # pragma: no cover - compiled
    for i in range(a.size):
        oc[i], os[i] = half_angle(a[i])


@pytest.mark.parametrize("scale", [1e-300, 1e-8, 1.0, 1e8, 1e300])
def test_atan2_within_two_ulp_of_libm(scale: float) -> None:
    rng = np.random.default_rng(0)
    y = rng.normal(size=200_000) * scale
    x = rng.normal(size=200_000) * scale * np.exp(rng.uniform(-14, 14, 200_000))
    out = np.empty_like(y)
    _atan2_all(y, x, out)
    ref = np.arctan2(y, x)
    # measured: 4.4e-16 abs (one ulp of pi), 2.6e-16 relative; bound two ulp
    assert np.max(np.abs(out - ref)) <= 2 * np.spacing(np.pi)
    assert np.max(np.abs(out - ref) / np.maximum(np.abs(ref), 1e-300)) <= 2 * np.finfo(float).eps


def test_atan2_special_values() -> None:
    y = np.array([0.0, 0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 1.0, 5.0, -5.0])
    x = np.array([0.0, -1.0, -1.0, 0.0, 0.0, 1.0, 1.0, 1.0, np.nan, -5.0, -5.0])
    out = np.empty_like(y)
    _atan2_all(y, x, out)
    expect = np.arctan2(y, x)
    expect[2] = np.pi  # documented: a signed zero with x < 0 gives +pi (libm: -pi)
    np.testing.assert_allclose(out, expect, rtol=0, atol=1e-15)


def test_half_angle_equals_cos_sin() -> None:
    a = np.concatenate([np.linspace(-np.pi, np.pi, 400_001), [0.0, -0.0, 1e-300, -1e-300]])
    oc, os_ = np.empty_like(a), np.empty_like(a)
    _half_all(a, oc, os_)
    # measured: 3.3e-16 for both; bound 4e-16
    assert np.max(np.abs(oc - np.cos(a / 2))) <= 4e-16
    assert np.max(np.abs(os_ - np.sin(a / 2))) <= 4e-16
