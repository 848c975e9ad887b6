"""The command line: outputs, RMSE printing, exit code 2 with one line for user errors."""

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from imujoint import Recording, Truth, io
from imujoint import quat as Q
from imujoint_cli.main import main


def _npz(tmp_path):
    n = 300
    t = np.arange(n) * 0.01
    j = np.array([0.0, 1.0, 0.0])
    q1 = Q.from_axis_angle([1.0, 0, 0], 0.6 * np.sin(t))  # tilts the hinge axis
    alpha = 0.7 * np.sin(3 * t)
    q2 = Q.mul(Q.rot_z(np.full(n, 0.4)), Q.mul(q1, Q.from_axis_angle(j, alpha)))
    p = tmp_path / "rec.npz"
    io.save(p, Recording(t=t, quat1=q1, quat2=q2, axis1=j, axis2=j, truth=Truth(angle=alpha)))
    return p


def test_estimate_writes_csv_and_plot_and_prints_rmse(tmp_path, capsys):
    out, png = tmp_path / "o.csv", tmp_path / "o.png"
    assert main(["estimate", str(_npz(tmp_path)), "--method", "filter", "-o", str(out), "--plot", str(png)]) == 0
    text = capsys.readouterr().out
    assert "joint-angle RMSE vs reference as stored: 0.00 deg" in text
    rows = list(csv.reader(open(out)))
    assert rows[0][:3] == ["t", "angle_deg", "delta_deg"]
    assert len(rows) == 301
    np.testing.assert_allclose([float(r[2]) for r in rows[1:]], np.degrees(0.4), atol=1e-9)
    assert png.stat().st_size > 10_000


def test_uncorrected_rmse_matches_direct_computation(tmp_path, capsys):
    from eval.metrics import rmse_deg
    from imujoint.angles import joint_angle

    p = _npz(tmp_path)
    rec = io.load(p)
    expect = rmse_deg(joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2), rec.truth.angle)
    assert expect > 1.0
    main(["estimate", str(p), "--method", "none", "-o", str(tmp_path / "o.csv")])
    line = [s for s in capsys.readouterr().out.splitlines() if "RMSE" in s][0]
    assert line.startswith(f"joint-angle RMSE vs reference as stored: {expect:.2f} deg")


@pytest.mark.parametrize("args, msg", [
    (["--method", "nope"], 'invalid method "nope" (valid: none, filter'),
    (["--orientation", "given", "--axis1", "0,1"], "imujoint: error: --axis1: expected 3 comma-separated numbers, "
                                                   "got '0,1'\n"),
    (["--axis1", "1,0"], "imujoint: error: --axis1: expected 3 comma-separated numbers, got '1,0'\n"),
    (["--axis2", "0,1,x"], "imujoint: error: --axis2: expected 3 comma-separated numbers, got '0,1,x'\n"),
    (["--axis2", "0,0,0"], "imujoint: error: --axis2: expected a finite non-zero axis, got '0,0,0'\n"),
])
def test_user_errors_exit_2_with_one_line(tmp_path, capsys, args, msg):
    rc = main(["estimate", str(_npz(tmp_path)), "-o", str(tmp_path / "o.csv"), *args])
    err = capsys.readouterr().err
    assert rc == 2 and msg in err and err.count("\n") == 1 and "Traceback" not in err


def test_axis_option_named_for_rig_mat(tmp_path, capsys):
    """The rig .mat path used to fail inside the quaternion code without naming the option."""
    rc = main(["estimate", str(FIXTURE), "-o", str(tmp_path / "o.csv"), "--axis1", "1,0"])
    err = capsys.readouterr().err
    assert rc == 2 and err == "imujoint: error: --axis1: expected 3 comma-separated numbers, got '1,0'\n"
    assert not (tmp_path / "o.csv").exists()


def test_axis_options_accept_commas_and_spaces(tmp_path):
    out = tmp_path / "o.csv"
    assert main(["estimate", str(_npz(tmp_path)), "-o", str(out), "--axis1", "0, 1, 0", "--axis2", "0 1 0"]) == 0
    assert out.exists()


@pytest.mark.parametrize("where, msg", [
    ({"--plot": "afile/p.png"}, "--plot: expected a writable folder, got '{d}/afile' (not a folder)"),
    ({"-o": "afile/sub/o.csv"}, "-o: expected a writable folder, got '{d}/afile/sub' (not a folder)"),
    ({"--plot": ""}, "--plot: expected a file path, got the folder '{d}'"),
    ({"--plot": "p.foo"}, "--plot: expected an image file such as .png, .pdf or .svg, got '{d}/p.foo'"),
    ({"--plot": "o.png", "-o": "o.png"}, "--plot: expected a path other than the -o file, got '{d}/o.png'"),
    ({"-o": "rec.npz"}, "-o: expected a path other than the input, got '{d}/rec.npz'"),
])
def test_unwritable_outputs_fail_before_anything_is_written(tmp_path, capsys, where, msg):
    """Output paths are checked first: exit 2 with one line and no partial result (no CSV, no plot)."""
    rec = _npz(tmp_path)
    before = rec.read_bytes()
    (tmp_path / "afile").write_text("not a folder")
    paths = {"-o": "o.csv", **where}
    args = [a for k, v in paths.items() for a in (k, str(tmp_path / v))]
    rc = main(["estimate", str(rec), *args])
    err = capsys.readouterr().err
    assert rc == 2 and err == f"imujoint: error: {msg.format(d=tmp_path)}\n"
    assert sorted(f.name for f in tmp_path.iterdir()) == ["afile", "rec.npz"]
    assert rec.read_bytes() == before


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes to read-only folders")
@pytest.mark.parametrize("option", ["-o", "--plot"])
def test_read_only_output_folder_fails_before_anything_is_written(tmp_path, capsys, option):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        paths = {"-o": tmp_path / "o.csv", option: ro / "x.png"}
        rc = main(["estimate", str(_npz(tmp_path)), *[a for k, v in paths.items() for a in (k, str(v))]])
    finally:
        ro.chmod(0o700)
    err = capsys.readouterr().err
    assert rc == 2 and err == f"imujoint: error: {option}: expected a writable folder, got '{ro}' (Permission denied)\n"
    assert not (tmp_path / "o.csv").exists() and not list(ro.iterdir())


def test_unwritable_folder_message_also_as_root(tmp_path, capsys, monkeypatch):
    """As above with the write probe failing as in a read-only folder (root could write there)."""
    import tempfile

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "TemporaryFile", denied)
    rc = main(["estimate", str(_npz(tmp_path)), "-o", str(tmp_path / "o.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and err == f"imujoint: error: -o: expected a writable folder, got '{tmp_path}' (Permission denied)\n"
    assert not (tmp_path / "o.csv").exists()


def test_output_folders_are_created(tmp_path, capsys):
    out, png = tmp_path / "a" / "b" / "o.csv", tmp_path / "c" / "p.png"
    assert main(["estimate", str(_npz(tmp_path)), "-o", str(out), "--plot", str(png)]) == 0
    assert out.stat().st_size > 0 and png.stat().st_size > 10_000


def test_console_script_missing_file_exit_code(tmp_path):
    r = subprocess.run([sys.executable, "-m", "imujoint_cli.main", "estimate", str(tmp_path / "x.npz"), "-o",
                        str(tmp_path / "o.csv")], capture_output=True, text=True)
    assert r.returncode == 2 and "no such file" in r.stderr and "Traceback" not in r.stderr


FIXTURE = Path(__file__).resolve().parent / "data" / "data_1D_01.mat"


@pytest.mark.parametrize("method, bound", [("filter", 1.1), ("smoother", 0.95), ("mhe", 0.95)])
def test_bundled_rig_trial_rmse(tmp_path, capsys, method, bound):
    # measured (offset removed): filter 0.94, smoother 0.80, fixed-lag 0.82 deg
    out = tmp_path / "o.csv"
    assert main(["estimate", str(FIXTURE), "--method", method, "-o", str(out)]) == 0
    line = [s for s in capsys.readouterr().out.splitlines() if "RMSE" in s][0]
    assert "aligned reference" in line and "8 glitch samples excluded" in line
    offset_removed = float(line.split("(")[-1].split()[0])
    assert offset_removed < bound
    header = next(csv.reader(open(out)))
    assert ("delta_std_deg" in header) == (method != "filter")


def test_reproduce_small_table_and_figures(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["reproduce", "table1", "--runs", "2", "--workers", "1", "--methods", "none,filter,oracle",
                 "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "| vqf9d_norej | disturbed |" in text and "26.0 / 2.6" in text
    rows = list(csv.DictReader(open(out / "table1.csv")))
    assert len(rows) == 3 * 2 * 2 * 3  # orientations x fields x runs x methods
    assert main(["reproduce", "fig6", "--methods", "filter,smoother", "--out", str(out)]) == 0
    assert (out / "fig6.png").stat().st_size > 10_000
    assert main(["reproduce", "table1", "--methods", "nope", "--out", str(out)]) == 2
    assert 'invalid method "nope"' in capsys.readouterr().err
