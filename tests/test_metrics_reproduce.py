"""Error metrics' edge cases, and the reproduction functions' checks before any run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from eval import reproduce
from eval.metrics import angle_error, rmse_deg, split_rmse_deg


def test_shapes_must_match():
    with pytest.raises(ValueError, match=r"same shape .*got \(5, 1\) and \(5,\)"):
        rmse_deg(np.zeros((5, 1)), np.arange(5) * 0.01)
    with pytest.raises(ValueError, match=r"same shape"):
        rmse_deg(np.zeros(5), np.zeros(1))
    with pytest.raises(ValueError, match=r"mask of shape \(5,\), got \(4,\)"):
        angle_error(np.zeros(5), np.zeros(5), mask=np.ones(4, bool))
    assert rmse_deg(np.full(4, np.radians(2.0)), 0.0) == pytest.approx(2.0)  # a scalar reference is fine


def test_remove_mean_across_the_wrap():
    est = np.array([np.pi - 0.01, -np.pi + 0.01, np.pi - 0.02, -np.pi + 0.02])
    assert rmse_deg(est, 0.0, remove_mean=True) == pytest.approx(np.degrees(np.sqrt(np.mean([1, 1, 4, 4])) * 0.01))


def test_all_nan_gives_nan_without_warnings():
    with np.errstate(all="raise"):
        assert math.isnan(rmse_deg(np.full(3, np.nan), np.zeros(3), remove_mean=True))


def test_split_excludes_unknown_inclination():
    e = np.radians([1.0, 1.0, 3.0, 3.0])
    inc = np.radians([5.0, np.nan, 50.0, np.nan])
    s = split_rmse_deg(e, np.zeros(4), inc)
    assert s["near_vertical"] == pytest.approx(1.0) and s["other"] == pytest.approx(3.0)
    assert s["all"] == pytest.approx(np.sqrt(5.0)) and s["near_fraction"] == pytest.approx(0.5)
    none = split_rmse_deg(np.zeros(3), np.zeros(3), np.full(3, np.nan))
    assert math.isnan(none["near_fraction"]) and math.isnan(none["near_vertical"])


@pytest.fixture
def no_runs(monkeypatch):
    """Any simulation run is a failure: the checks must come first."""
    def fail(*a, **k):
        raise AssertionError("a run started before the inputs were checked")

    monkeypatch.setattr(reproduce, "run_stored", fail)


def test_output_folder_checked_before_runs(tmp_path, no_runs):
    f = tmp_path / "afile"
    f.write_text("")
    for fn in (reproduce.table1, reproduce.fig7, reproduce.knee):
        with pytest.raises(OSError, match="cannot create the output folder"):
            fn(2, out=f / "sub", workers=1, progress=False)


def test_methods_checked_before_runs(tmp_path, no_runs):
    with pytest.raises(ValueError, match='table1: invalid method "nope"'):
        reproduce.table1(2, out=tmp_path, methods=("filter", "nope"))
    with pytest.raises(ValueError, match="fig7: expected at least one method other than none"):
        reproduce.fig7(2, out=tmp_path, methods=("none",))
    with pytest.raises(ValueError, match="expected runs as an integer >= 1, got 0"):
        reproduce.knee(0, out=tmp_path)


def test_fig6_includes_the_oracle(tmp_path):
    md = reproduce.fig6(0, out=tmp_path, methods=("filter", "oracle"))
    assert "| paper filter |" in md and "| oracle (true delta) | " in md
    assert (tmp_path / "fig6.png").stat().st_size > 10_000


def test_horizontal_reproduction_graph_below_half_the_oracle(tmp_path):
    """The horizontal-axis study: its table, and the graph's hinge row against the oracle's (2 runs).

    Measured (100 runs, docs/reproduction.md): graph 0.02, oracle 0.45 deg; 2 runs: 0.02 and 0.37-0.45.
    Bound: half the oracle, the issue's target."""
    md = reproduce.horizontal(2, out=tmp_path, methods=("graph", "oracle"), workers=1, progress=False)
    assert (tmp_path / "horizontal.md").read_text() == md and (tmp_path / "horizontal.csv").exists()
    hinge = next(line for line in md.splitlines() if line.startswith("| hinge"))
    graph, oracle = (float(c.split("±")[0]) for c in hinge.strip("|").split("|")[1:])
    assert graph < 0.5 * oracle
