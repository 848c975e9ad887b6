"""Edge cases of the core numerics and of the plot helpers: wrap at +-pi, NaN rows, closed last bin."""

from __future__ import annotations

import numpy as np

from eval.plots import _unwrap_nan
from eval.plots_heading import binned_rms
from imujoint import quat as Q
from imujoint.angles import heading_offset, hinge_angle_eq11


def test_wrap_to_pi_is_half_open_at_minus_pi():
    x = np.array([np.nextafter(np.pi, 4), np.pi, -np.pi, 3 * np.pi, -3 * np.pi, 0.0])
    w = Q.wrap_to_pi(x)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    assert w[0] == np.pi and w[2] == np.pi
    # the offset is pi + 3e-16: wrapped into (-pi, pi] it is -pi + 3e-16 (correctly rounded) or pi, never -pi
    v = float(heading_offset([1, -3e-16, 0], [-1, 0, 0]))
    assert -np.pi < v <= np.pi and abs(abs(v) - np.pi) <= 4.5e-16


def test_nan_inputs_give_all_nan_quaternion_rows():
    assert np.isnan(Q.rot_z(np.nan)).all()
    assert np.isnan(Q.from_axis_angle([np.nan] * 3, 0.1)).all()
    assert np.isnan(Q.from_axis_angle([0, 0, 1.0], np.nan)).all()
    q = Q.rot_z(np.array([0.3, np.nan]))
    assert np.isfinite(q[0]).all() and np.isnan(q[1]).all()


def test_eq11_is_wrapped_like_eq13():
    assert hinge_angle_eq11([0, 0, 0, -1]) == np.pi


def test_last_inclination_bin_is_closed():
    r = binned_rms([np.radians(2.0)], [np.pi / 2])
    assert r[-1] == np.float64(2.0) or abs(r[-1] - 2.0) < 1e-12
    assert np.isnan(r[:-1]).all()


def test_plot_unwrapping_keeps_gaps_and_the_reference_branch():
    d = Q.wrap_to_pi(np.pi - 0.1 + 0.002 * np.arange(200))
    ref = _unwrap_nan(d)
    est = np.array(d)
    est[50] = np.nan
    u = _unwrap_nan(est, ref)
    assert np.isnan(u[50]) and np.nanmax(np.abs(u - ref)) < 1e-12
    # an estimate on another 2 pi branch is brought next to the reference
    assert np.nanmax(np.abs(_unwrap_nan(est + 2 * np.pi, ref) - ref)) < 1e-12
    assert np.isnan(_unwrap_nan(np.full(3, np.nan))).all()


def test_from_two_vectors_accurate_near_antiparallel():
    for eps in (1e-6, 1e-9, 1e-11):
        b = Q.normalize(np.array([eps, 0.0, -1.0]))
        r = Q.rotate(Q.from_two_vectors([0, 0, 1.0], b), [0, 0, 1.0])
        assert np.linalg.norm(r - b) < 1e-12
    r = Q.rotate(Q.from_two_vectors([0, 0, 1.0], [0, 0, -1.0]), [0, 0, 1.0])
    np.testing.assert_allclose(r, [0, 0, -1.0], atol=1e-15)
