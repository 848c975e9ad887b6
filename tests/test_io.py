"""File formats: round trips, the CSV axis comment, errors that name what was expected."""

from pathlib import Path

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


CSV_ERRORS = [
    ("t,quat1_w,quat1_x\n0,1,0\n", r"field quat1 needs columns \['quat1_w', 'quat1_x', 'quat1_y', 'quat1_z'\]"),
    ("t,foo\n0,1\n", r"unknown columns \['foo'\]"),
    ("t,gyr1_x,gyr1_y,gyr1_z\n0,1,a,0\n", "expected numbers in every cell"),
    ("# axis1: 0 1 0\nt,gyr1_x,gyr1_y,gyr1_z\n0,1,2,3\n\n0.01,1,2,3,4\n",
     r"expected 4 cells in every row \(one per column\), got 5 on line 5$"),
    ("t,gyr1_x,gyr1_y,gyr1_z\n0,1,2,3\n0.01,1,2\n", "expected 4 cells in every row .*, got 3 on line 3$"),
    ("t,gyr1_x,gyr1_y,gyr1_z\n0,1,2,3\n0.01,1,b,3\n",
     "expected numbers in every cell, got 'b' in column gyr1_y on line 3$"),
]


@pytest.mark.parametrize("text, msg", CSV_ERRORS)
def test_csv_errors(tmp_path, text, msg):
    """Each malformed file: an InputError naming what was expected, what came, and where."""
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=msg):
        io.load(p)


def test_csv_bad_axis_argument(tmp_path):
    p = tmp_path / "ok.csv"
    p.write_text("t,gyr1_x,gyr1_y,gyr1_z\n0,1,2,0\n")
    with pytest.raises(InputError, match="axis1: expected three numbers like 0,1,0, got 'x'"):
        io.load(p, axis1="x")


def test_unknown_extension_and_missing_file(tmp_path):
    with pytest.raises(InputError, match=r'unknown file type ".txt" \(valid: .npz, .csv, .mat, .sto\)'):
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


def test_csv_duplicated_column_is_rejected(tmp_path):
    p = tmp_path / "dup.csv"
    p.write_text("t,gyr1_x,gyr1_y,gyr1_z,t\n0,1,2,3,5\n0.01,1,2,3,6\n")
    with pytest.raises(InputError, match=r"dup.csv: expected each column once, got duplicated columns \['t'\]"):
        io.load(p)
    p.write_text("t,true_angle,true_angle,true_delta,true_delta\n0,1,2,3,4\n")
    with pytest.raises(InputError, match=r"duplicated columns \['true_angle', 'true_delta'\]"):
        io.load(p)


def test_csv_header_without_data_rows(tmp_path):
    p = tmp_path / "h.csv"
    p.write_text("t,gyr1_x,gyr1_y,gyr1_z\n")
    with pytest.raises(InputError, match="h.csv: expected data rows after the header, got none"):
        io.load(p)


def test_npz_that_is_not_an_archive_names_the_path(tmp_path):
    p = tmp_path / "text.npz"
    p.write_text("t,gyr1_x\n0,1\n")
    with pytest.raises(InputError, match=r"text.npz: not a valid .npz archive") as ei:
        io.load(p)
    assert str(p) in str(ei.value) and "pickled" not in str(ei.value)
    assert isinstance(ei.value.__cause__, ValueError) and "pickled" in str(ei.value.__cause__)
    np.save(tmp_path / "one.npy", np.arange(3.0))
    (tmp_path / "one.npy").rename(tmp_path / "one.npz")
    with pytest.raises(InputError, match="one.npz: not a valid .npz archive .*single .npy array"):
        io.load(tmp_path / "one.npz")
    np.savez(tmp_path / "obj.npz", t=np.array([0.0, None]))
    with pytest.raises(InputError, match="obj.npz: expected numeric arrays, got array 't' that cannot be read") as ei:
        io.load(tmp_path / "obj.npz")
    assert isinstance(ei.value.__cause__, ValueError)


@pytest.mark.parametrize("ext", ["npz", "csv"])
def test_meta_round_trips_as_json(tmp_path, ext):
    rec = io.load(Path(__file__).parent / "data" / "data_1D_01.mat")
    p = tmp_path / f"r.{ext}"
    io.save(p, rec)
    back = io.load(p)
    assert back.meta["format"] == "rig-mat" and back.meta["rate"] == 50.0
    np.testing.assert_array_equal(back.meta["r_12"], rec.meta["r_12"])  # arrays come back as lists
    assert back.meta["source"] == str(p)
    with pytest.raises(InputError, match=r"cannot store meta\['bad'\] \(object\)"):
        io.save(tmp_path / f"s.{ext}", rec.replace(meta={"bad": object()}))


def test_converted_rig_file_is_scored_like_the_original(tmp_path, capsys):
    """A rig .mat saved as .npz keeps its format tag and reference, so the CLI aligns it the same way."""
    from imujoint_cli.main import main

    src = Path(__file__).parent / "data" / "data_1D_01.mat"
    npz = tmp_path / "r.npz"
    io.save(npz, io.load(src))
    outs = []
    for f in (src, npz):
        assert main(["estimate", str(f), "--method", "filter", "-o", str(tmp_path / f"{f.suffix[1:]}.csv")]) == 0
        outs.append([ln for ln in capsys.readouterr().out.splitlines() if "RMSE" in ln])
    assert outs[0] == outs[1] and outs[0]
