"""The compiled scalar helpers of the estimator kernels against numpy/libm."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from imujoint.scalar import atan2, atan2_select, half_angle, wrap, wrap_near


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


@numba.njit(cache=True)
def _select_all(y, x, o_atan2, o_select, o_wrap, o_near):  # pragma: no cover - compiled
    for i in range(y.size):
        o_atan2[i] = atan2(y[i], x[i])
        o_select[i] = atan2_select(y[i], x[i])
        o_wrap[i] = wrap(3.0 * y[i])
        o_near[i] = wrap_near(3.0 * y[i])


def _special_pairs() -> tuple[np.ndarray, np.ndarray]:
    v = np.array([0.0, -0.0, 1.0, -1.0, 1e-300, -1e-300, 2.5, -2.5, np.inf, -np.inf, np.nan, 0.66,
                  2.41421356237309504880])  # the reduction bounds 0.66 and tan(3 pi / 8) too
    yy, xx = np.meshgrid(v, v)
    keep = ~((yy == 0) & np.isnan(xx))  # atan2(+-0, NaN) divides NaN by zero: raises under numba's error model
    return yy[keep], xx[keep]


@pytest.mark.parametrize("scale", [1e-300, 1.0, 1e300, 0])
def test_branch_free_forms_bitwise_equal(scale: float) -> None:
    """atan2_select == atan2 and wrap_near == wrap (-3 pi < x <= 3 pi) to the last bit, the sign of zero included,
    on random pairs over all quadrants and ratios (both atan reductions) and on special values."""
    if scale:
        rng = np.random.default_rng(3)
        y = rng.normal(size=100_000) * scale
        x = rng.normal(size=100_000) * scale * np.exp(rng.uniform(-14, 14, 100_000))
        if scale == 1.0:  # wrap_near's range: 3 y in [-3 pi, 3 pi], the bounds +-pi, +-3 pi included
            y = np.concatenate([np.clip(y, -np.pi, np.pi), np.pi / 3 * np.array([1.0, -1.0, 3.0, -3.0])])
            x = np.concatenate([x, np.ones(4)])
    else:
        y, x = _special_pairs()
    out = [np.empty_like(y) for _ in range(4)]
    _select_all(y, x, *out)
    np.testing.assert_array_equal(out[1], out[0])
    assert np.array_equal(np.signbit(out[1]), np.signbit(out[0]))
    inside = (3.0 * y > -3 * np.pi) & (3.0 * y <= 3 * np.pi)  # wrap_near's range
    if scale in (1.0, 0):
        np.testing.assert_array_equal(out[3][inside], out[2][inside])
        assert np.array_equal(np.signbit(out[3][inside]), np.signbit(out[2][inside]))


def test_log_quat_equals_to_rotvec_and_inverts_exp_quat() -> None:
    """log_quat is imujoint.quat.to_rotvec row by row (both hemispheres, tiny and near-pi angles) and the inverse
    of exp_quat."""
    from imujoint import quat as Q
    from imujoint.scalar import exp_quat, log_quat

    @numba.njit
    def logs(q, out):
        for i in range(q.shape[0]):
            out[i, 0], out[i, 1], out[i, 2] = log_quat(q[i, 0], q[i, 1], q[i, 2], q[i, 3])

    @numba.njit
    def exps(r, out):
        for i in range(r.shape[0]):
            out[i, 0], out[i, 1], out[i, 2], out[i, 3] = exp_quat(r[i, 0], r[i, 1], r[i, 2])

    rng = np.random.default_rng(8)
    q = rng.standard_normal((5000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[::5] *= -1.0  # the w < 0 representative
    q[1::97] = [1.0, 1e-14, -2e-14, 0.0]  # below the series threshold
    q[2::97] = [1e-9, 0.6, 0.8, 0.0]  # angle near pi
    out = np.empty((q.shape[0], 3))
    logs(q, out)
    np.testing.assert_allclose(out, Q.to_rotvec(q), rtol=0, atol=1e-15)
    back = np.empty_like(q)
    exps(out, back)
    np.testing.assert_allclose(np.abs(np.sum(back * q, axis=1)), 1.0, atol=1e-12)
