"""``imujoint estimate`` on a folder or a glob of recordings: one output per input, a summary, bad files named."""

import csv

import pytest

import sim
from estimators import HeadingFilter
from eval.metrics import rmse_deg
from imujoint import io
from imujoint_cli.main import main


def _folder(tmp_path):
    d = tmp_path / "recs"
    d.mkdir()
    recs = {f"run{s}": sim.simulate(duration=3.0, warmup=2.0, seed=s) for s in (0, 1)}
    for name, r in recs.items():
        io.save(d / f"{name}.npz", r)
    (d / "broken.npz").write_text("not an archive")
    (d / "notes.txt").write_text("ignored: not a recording")
    return d, recs


def test_folder_with_one_bad_file(tmp_path, capsys):
    d, recs = _folder(tmp_path)
    out = tmp_path / "out"
    assert main(["estimate", str(d), "--method", "filter", "-o", str(out), "--workers", "1"]) == 2
    cap = capsys.readouterr()
    bad = [ln for ln in cap.err.splitlines() if "broken.npz" in ln]
    assert len(bad) == 1 and bad[0].startswith("imujoint: error: ") and "not a valid .npz archive" in bad[0]
    assert sorted(p.name for p in out.iterdir()) == ["run0.csv", "run0.json", "run1.csv", "run1.json", "summary.csv"]
    summary = {r["input"].rsplit("/", 1)[-1]: r for r in csv.DictReader(open(out / "summary.csv"))}
    assert summary["broken.npz"]["status"] == "failed" and "not a valid .npz" in summary["broken.npz"]["error"]
    for name, rec in recs.items():  # the summary's RMSE is the filter's RMSE on that recording
        expect = rmse_deg(HeadingFilter().run(rec).angle, rec.truth.angle)
        assert summary[f"{name}.npz"]["status"] == "ok"
        assert float(summary[f"{name}.npz"]["rmse_deg"]) == pytest.approx(expect, abs=6e-4)  # printed to 3 decimals
    assert "2 of 3 inputs done, 1 failed" in cap.out


def test_glob_all_good_exit_0_on_the_pool(tmp_path, capsys):
    d, _ = _folder(tmp_path)
    out = tmp_path / "g"
    assert main(["estimate", str(d / "run*.npz"), "--method", "filter", "-o", str(out), "--workers", "2"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["run0.csv", "run0.json", "run1.csv", "run1.json", "summary.csv"]
    assert "2 of 2 inputs done, 0 failed" in capsys.readouterr().out


def test_empty_glob_and_file_as_output_folder(tmp_path, capsys):
    d, _ = _folder(tmp_path)
    assert main(["estimate", str(d / "*.mat"), "-o", str(tmp_path / "x")]) == 2
    assert "found none" in capsys.readouterr().err
    f = tmp_path / "afile"
    f.write_text("")
    assert main(["estimate", str(d), "-o", str(f)]) == 2
    assert "expected an output folder" in capsys.readouterr().err
