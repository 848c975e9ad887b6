"""eval.orientation_dropouts: the table of docs/orientation_dropouts.md on one run."""

from __future__ import annotations

from eval import orientation_dropouts as od


def test_one_case_scores_every_variant_and_formats():
    rows = od.score_case("finger, homogeneous", 3, "gyroscope 1, 0.5 s", methods=("smoother",))
    assert [(r["dim"], r["method"]) for r in rows] == [("6d", "smoother"), ("9d", "smoother")]
    r6 = rows[0]
    # measured 1.69 (online), 0.75 (carried), 0.62 (restarted), without dropouts 0.43 / 0.18 deg
    assert r6["carry"] < r6["online"] + 0.02 and r6["carry"] < 0.75 + 0.1
    assert r6["carry_no_dropout"] < r6["carry"] and r6["online_no_dropout"] < r6["online"]
    text = od.format_dropout_table(rows)
    assert f"| gyroscope 1, 0.5 s | 6D | smoother | {r6['online']:.2f} | **{r6['carry']:.2f}** |" in text
    assert "0 / 0 of 1 |" in text


def test_main_rejects_no_seeds(capsys):
    assert od.main(["--seeds", "0"]) == 2
    assert "--seeds: expected at least 1, got 0" in capsys.readouterr().err


def test_dropout_marks_the_spans():
    import numpy as np

    import sim

    rec = sim.simulate(disturbance=None, seed=0, orientation=None, duration=2.0)
    r = od.dropout(rec, ("gyr2", "mag1"), ((10, 20), (50, 51)))
    assert np.isnan(r.gyr2[10:20]).all() and np.isnan(r.mag1[50]).all()
    assert np.isfinite(r.gyr2[:10]).all() and np.isfinite(r.gyr1).all()
    assert np.isnan(r.gyr2).any(axis=1).sum() == 11


def test_plot_case_writes_a_png(tmp_path):
    p = od.plot_case(tmp_path / "img" / "d.png", case="gyroscope 1, 0.5 s", seed=3)
    assert p.stat().st_size > 10_000
