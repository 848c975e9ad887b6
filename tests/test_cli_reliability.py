"""The command line on plausible-but-wrong input: one error line and exit 2, or warning lines and exit 0."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import sim
from imujoint import Recording, io
from imujoint_cli.main import main


@functools.cache
def _rec() -> Recording:
    return sim.simulate(seed=7, duration=4.0, warmup=2.0)


def _write(tmp_path, rec: Recording, name: str = "rec.npz"):
    p = tmp_path / name
    io.save(p, rec)
    return str(p)


@pytest.mark.parametrize("change, msg", [
    (lambda r: {"quat1": r.quat1[:, [1, 2, 3, 0]]}, "imujoint: error: quat1: implied angular rate against gyr1 "),
    (lambda r: {"gyr2": np.degrees(r.gyr2)}, "imujoint: error: gyr2: reads 5"),
    (lambda r: {"t": r.t * 1000}, "imujoint: error: t: median sample interval 10 s"),
    (lambda r: {"acc1": r.acc2}, "imujoint: error: acc2: identical to acc1 in 100 % of the samples"),
])
def test_errors_are_one_line_exit_2(tmp_path, capsys, change, msg):
    rec = _rec()
    p = _write(tmp_path, rec.replace(**change(rec)))
    out = tmp_path / "o.csv"
    assert main(["estimate", p, "--method", "filter", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(msg) and err.count("\n") == 1, err
    assert not out.exists()


def test_warnings_are_lines_exit_0_and_resample_removes_them(tmp_path, capsys):
    rec = _rec()
    rng = np.random.default_rng(3)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.006, 0.014, rec.n - 1))])
    p = _write(tmp_path, rec.replace(t=t))
    out = tmp_path / "o.csv"
    assert main(["estimate", p, "--method", "smoother", "-o", str(out)]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("imujoint: warning: t: irregular sampling, interval jitter 2")
    assert main(["estimate", p, "--method", "smoother", "--resample", "linear", "-o", str(out)]) == 0
    cap = capsys.readouterr()
    assert cap.err == ""
    assert "resampled 400 samples to " in cap.out and "(method linear: vectors linear, quaternions slerp" in cap.out


def test_unobservable_is_a_warning_line(tmp_path, capsys):
    from fuzzing import vertical_axis

    p = _write(tmp_path, vertical_axis())
    assert main(["estimate", p, "--method", "smoother", "-o", str(tmp_path / "o.csv")]) == 0
    err = capsys.readouterr().err
    assert err.startswith("imujoint: warning: HeadingSmoother: heading offset unobservable") and err.count("\n") == 1


def test_a_library_bug_is_not_reported_as_bad_input(tmp_path, monkeypatch):
    from estimators.heading_filter import HeadingFilter

    def bug(self, rec):
        raise ValueError("operands could not be broadcast together")  # what a bug in the library raises

    monkeypatch.setattr(HeadingFilter, "run", bug)
    with pytest.raises(ValueError, match="broadcast"):
        main(["estimate", _write(tmp_path, _rec()), "--method", "filter", "-o", str(tmp_path / "o.csv")])


def test_reproduce_workers_checked(tmp_path, capsys):
    assert main(["reproduce", "table1", "--runs", "1", "--workers", "0", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == "imujoint: error: --workers: expected at least 1, got 0\n"
