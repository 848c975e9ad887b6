"""File formats: round trips, the CSV axis comment, errors that name what was expected."""

import numpy as np
import pytest

from imujoint import InputError, Recording, Truth, io
from imujoint import quat as Q


def _rec(n=50, nan_row=None):
    rng = np.random.default_rng(0)
    q = Q.random(n, rng)
    g = rng.standard_normal((n, 3))
    if nan_row is not None:
        g[nan_row] = np.nan
    return Recording(t=np.arange(n) * 0.01, quat1=q, quat2=Q.random(n, rng), gyr1=g, acc2=rng.standard_normal((n, 3)),
                     axis1=[0, 1, 0], axis2=[0.6, 0.8, 0], truth=Truth(angle=rng.standard_normal(n),
                                                                      delta=rng.standard_normal(n)))


@pytest.mark.parametrize("ext", [".npz", ".csv"])
def test_roundtrip(tmp_path, ext):
    rec = _rec(nan_row=7)
    p = tmp_path / f"r{ext}"
    io.save(p, rec)
    back = io.load(p)
    for f in ("t", "quat1", "quat2", "gyr1", "acc2", "axis1", "axis2"):
        np.testing.assert_array_equal(getattr(back, f), getattr(rec, f), err_msg=f)
    np.testing.assert_array_equal(back.truth.angle, rec.truth.angle)
    np.testing.assert_array_equal(back.truth.delta, rec.truth.delta)
    assert back.mag1 is None and np.isnan(back.gyr1[7]).all()


def test_csv_axes_from_arguments_override_comment(tmp_path):
    p = tmp_path / "r.csv"
    io.save(p, _rec())
    back = io.load(p, axis1="1,0,0", axis2=[0, 0, 2])
    np.testing.assert_array_equal(back.axis1, [1, 0, 0])
    np.testing.assert_array_equal(back.axis2, [0, 0, 1])


def test_csv_errors(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("t,quat1_w,quat1_x\n0,1,0\n")
    with pytest.raises(InputError, match=r"field quat1 needs columns \['quat1_w', 'quat1_x', 'quat1_y', 'quat1_z'\]"):
        io.load(p)
    p.write_text("t,foo\n0,1\n")
    with pytest.raises(InputError, match=r"unknown columns \['foo'\]"):
        io.load(p)
    p.write_text("t,gyr1_x,gyr1_y,gyr1_z\n0,1,a,0\n")
    with pytest.raises(InputError, match="expected numbers in every cell"):
        io.load(p)
    with pytest.raises(InputError, match="axis1: expected three numbers like 0,1,0, got 'x'"):
        io.load(tmp_path / "bad.csv", axis1="x")


def test_unknown_extension_and_missing_file(tmp_path):
    with pytest.raises(InputError, match=r'unknown file type ".txt" \(valid: .npz, .csv, .mat\)'):
        (tmp_path / "a.txt").write_text("x")
        io.load(tmp_path / "a.txt")
    with pytest.raises(InputError, match="no such file"):
        io.load(tmp_path / "missing.npz")
    with pytest.raises(InputError, match="not a readable MATLAB file"):
        (tmp_path / "a.mat").write_text("not matlab")
        io.load(tmp_path / "a.mat")


def test_npz_unknown_array(tmp_path):
    p = tmp_path / "a.npz"
    np.savez(p, t=np.arange(3.0), bogus=np.zeros(3))
    with pytest.raises(InputError, match=r"unknown arrays \['bogus'\]"):
        io.load(p)
