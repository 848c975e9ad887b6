"""imujoint.resample: only on request, by a named method, checked against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from imujoint import InputError, Recording, Truth
from imujoint import quat as Q
from imujoint.resample import resample


def _irregular(n: int = 200, seed: int = 0) -> Recording:
    rng = np.random.default_rng(seed)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.006, 0.014, n - 1))])
    gyr = np.c_[t, 2 * t, np.full(n, 3.0)]  # linear in t: linear interpolation is exact
    q = Q.from_axis_angle([0.0, 0.0, 1.0], 1.5 * t)  # constant rate about one axis: slerp is exact
    return Recording(t=t, gyr1=gyr, quat1=q, truth=Truth(angle=np.pi - 0.1 + 0.0 * t))


def test_linear_is_exact_on_linear_signals_and_uniform_rotations():
    rec = _irregular()
    out = resample(rec, rate=100.0)
    np.testing.assert_allclose(np.diff(out.t), 0.01, rtol=0, atol=1e-12)
    assert out.t[0] == rec.t[0] and out.t[-1] <= rec.t[-1] < out.t[-1] + 0.01
    np.testing.assert_allclose(out.gyr1, np.c_[out.t, 2 * out.t, np.full(out.n, 3.0)], atol=1e-12)
    ang = Q.angle(Q.mul(Q.conj(Q.from_axis_angle([0.0, 0.0, 1.0], 1.5 * out.t)), out.quat1))
    assert ang.max() < 1e-9
    np.testing.assert_allclose(out.truth.angle, np.pi - 0.1, atol=1e-12)
    assert out.meta["resampled"] == {"method": "linear", "rate": 100.0, "from_samples": rec.n}


def test_angles_take_the_shorter_arc():
    t = np.array([0.0, 1.0])
    rec = Recording(t=t, truth=Truth(angle=np.array([np.pi - 0.1, -np.pi + 0.1])))
    out = resample(rec, rate=2.0)
    np.testing.assert_allclose(np.abs(out.truth.angle), [np.pi - 0.1, np.pi, np.pi - 0.1], atol=1e-12)


def test_dropouts_stay_dropouts_and_nearest_copies():
    rec = _irregular()
    g = np.array(rec.gyr1)
    g[50] = np.nan
    rec = rec.replace(gyr1=g)
    out = resample(rec, rate=100.0)
    near = (out.t > rec.t[49]) & (out.t < rec.t[51])
    assert np.isnan(out.gyr1[near]).all() and np.isfinite(out.gyr1[~near]).all()
    nn = resample(rec, method="nearest")
    j = np.abs(rec.t[None, :] - nn.t[:, None]).argmin(axis=1)
    np.testing.assert_array_equal(nn.gyr1, rec.gyr1[j])


def test_bad_requests():
    rec = _irregular()
    with pytest.raises(ValueError, match='invalid resample method "cubic" \\(valid: linear, nearest\\)'):
        resample(rec, method="cubic")
    with pytest.raises(ValueError, match="invalid rate=0"):
        resample(rec, rate=0)
    with pytest.raises(InputError, match="at least 2 samples"):
        resample(rec.slice(0, 1))
