"""The generalisation table and the lag curve: one real run through each, the rules' bookkeeping."""

from __future__ import annotations

import pytest

from eval import generalisation as G
from eval import lag_curve as L


def _row(fam: str, seed: object, best: float, err_auto: float) -> dict:
    err = {f"H {m:g}": 1.0 + abs(m - 1.0) for m in G.H_GRID}
    err.update({f"R {g:g}": 1.0 + abs(g - best) for g in G.R_GRID})
    err.update({"H auto": err_auto, "R auto": err_auto})
    return {"family": fam, "seed": seed, "err": err, "t_H": 1.0, "t_R": 1.0, "t_Ha": 3.0, "t_Ra": 4.0,
            "H_values": {"sigma": 0.1}, "R_values": {"tilt_q": 0.01}, "R_model": "tilt"}


def test_rules_choose_on_their_data_and_leave_one_trial_out_on_the_rig() -> None:
    # rig: trial a prefers tilt_q 0.03, trials b and c 0.001; finger prefers 0.003
    rig = [_row(G.RIG, "a", 0.03, 0.5), _row(G.RIG, "b", 0.001, 0.5), _row(G.RIG, "c", 0.001, 0.5)]
    data = {G.RIG: rig, "finger": [_row("finger", 0, 0.003, 0.7)]}
    r = G.rules(data)["RelativeSmoother"]
    assert r["tuned on the rig"][G.RIG][2] == "0.001"  # every held-out trial: the others prefer 0.001
    assert r["tuned on the rig"]["finger"][2] == "0.001"
    assert r["tuned on simulation"][G.RIG][2] == "0.003"
    assert r["defaults"]["finger"][2] == "0.01"
    assert r["auto"]["finger"][0] == pytest.approx(0.7)
    text = G.format_doc(data, 1, "python -m eval.generalisation --runs 1")
    assert "#### Targets" in text and "HeadingSmoother 3.0x, RelativeSmoother 4.0x" in text


def test_one_simulated_run_scores_every_rule_and_the_lag_curve() -> None:
    row = G.score("finger", 0)
    assert set(row["err"]) == {f"H {m:g}" for m in G.H_GRID} | {f"R {g:g}" for g in G.R_GRID} | {"H auto", "R auto"}
    # measured 0.15-0.34 deg for every method on this run; bound 1 deg
    assert all(0.0 < e < 1.0 for e in row["err"].values()), row["err"]
    rec = G.family_recording("strong disturbance", 0)
    assert rec.gyr1 is None and rec.meta["orientation"] == "vqf9d_norej"
    text = L.format_table({"finger": [{**{f"{x:g}": 0.3 for x in L.LAGS}, "batch": 0.2}]}, 1, "cmd")
    assert "lag 0.25 s" in text and "| finger | 0.300" in text


def test_command_line_errors() -> None:
    with pytest.raises(SystemExit):
        G.main(["--runs", "0"])
    with pytest.raises(SystemExit):
        G.main(["--families", "moon"])
