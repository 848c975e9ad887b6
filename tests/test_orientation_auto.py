"""--orientation auto: offline fusion for the batch estimators, online for the causal ones; the choice printed, in
``info`` and in the OUT.json sidecar."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

import sim
from estimators.registry import METHODS, is_causal, make
from imujoint import io
from imujoint_cli.main import main
from imujoint_cli.sidecar import clear_sidecar, sidecar_path, update_sidecar

FIXTURE = Path(__file__).resolve().parent / "data" / "data_1D_01.mat"


def test_causality_is_declared_by_the_estimators():
    """Online step() (or a declared ``causal``) makes an estimator causal; the batch smoothers are not."""
    causal = {m for m in METHODS if is_causal(m)}
    assert causal == {"filter", "mhe", "mhe_ori", "mhe_gtsam", "graph_mhe"}
    for m in causal - {"mhe_gtsam"}:
        assert callable(getattr(METHODS[m](), "step", None)), m
    with pytest.raises(ValueError, match='invalid method "nope" \\(valid: none, filter'):
        is_causal("nope")


@pytest.fixture(scope="module")
def raw_npz(tmp_path_factory):
    """A short simulated recording with raw signals (gyr, acc, mag) and no orientations."""
    rec = sim.simulate(disturbance=None, seed=4, orientation=None, duration=6.0)
    p = tmp_path_factory.mktemp("raw") / "raw.npz"
    io.save(p, rec)
    return p


@pytest.mark.parametrize("method, mag, expect", [
    ("smoother", True, "vqf9d_offline"), ("smoother_rel", True, "vqf9d_offline"), ("filter", True, "vqf9d"),
    ("mhe", True, "vqf9d"), ("smoother", False, "vqf6d_offline"), ("filter", False, "vqf6d"),
])
def test_auto_picks_offline_for_smoothers_online_for_causal(raw_npz, tmp_path, capsys, method, mag, expect):
    src = raw_npz
    if not mag:
        src = tmp_path / "nomag.npz"
        io.save(src, io.load(raw_npz).replace(mag1=None, mag2=None))
    out = tmp_path / "o.csv"
    assert main(["estimate", str(src), "--method", method, "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"orientation: {expect} (auto: raw signals with{'' if mag else 'out'} magnetometers, " in printed
    doc = json.loads((tmp_path / "o.json").read_text())
    kind = f"online fusion, {method} is causal" if is_causal(method) else f"offline fusion, {method} is not causal"
    assert doc.pop("parameters") == dataclasses.asdict(make(method).params)  # the estimator's defaults
    assert doc.pop("axes")["source"] == "given"  # the file's axes, beside the orientation choice
    assert doc == {"input": str(src), "output": str(out), "method": method,
                   "orientation": {"requested": "auto", "used": expect,
                                   "why": f"auto: raw signals with{'' if mag else 'out'} magnetometers, {kind}"}}


def test_given_orientations_are_kept_and_explicit_choice_wins(raw_npz, tmp_path, capsys):
    oriented = tmp_path / "oriented.npz"
    import imujoint

    io.save(oriented, imujoint.orient(io.load(raw_npz), "vqf6d"))
    out = tmp_path / "o.csv"
    assert main(["estimate", str(oriented), "--method", "smoother", "-o", str(out)]) == 0
    assert json.loads(sidecar_path(out).read_text())["orientation"] == {
        "requested": "auto", "used": "given", "why": "auto: the input has orientations"}
    assert main(["estimate", str(raw_npz), "--method", "smoother", "--orientation", "vqf6d", "-o", str(out)]) == 0
    assert json.loads(sidecar_path(out).read_text())["orientation"]["used"] == "vqf6d"
    assert "orientation: vqf6d (as asked)" in capsys.readouterr().out


def test_cli_estimate_info_names_the_orientation(monkeypatch, tmp_path):
    """The Estimate the command line writes carries the orientation stage in ``info``."""
    from estimators.heading_smoother import HeadingSmoother

    seen = {}
    run = HeadingSmoother.run

    def spy(self, rec):
        est = run(self, rec)
        seen["est"] = est
        return est

    monkeypatch.setattr(HeadingSmoother, "run", spy)
    assert main(["estimate", str(FIXTURE), "--method", "smoother", "-o", str(tmp_path / "o.csv")]) == 0
    assert seen["est"].info["orientation"] == "vqf6d_offline"


def test_sidecar_merges_keys_atomically(tmp_path):
    out = tmp_path / "run.csv"
    assert sidecar_path(out) == tmp_path / "run.json"
    assert sidecar_path(tmp_path / "run") == tmp_path / "run.json"
    assert sidecar_path(tmp_path / "run.json") == tmp_path / "run.json.json"
    update_sidecar(out, {"orientation": {"used": "vqf6d_offline"}})
    import numpy as np

    p = update_sidecar(out, {"axes": {"axis1": np.array([0.0, 1.0, 0.0]), "score": np.float64(0.5)}})
    assert json.loads(p.read_text()) == {"orientation": {"used": "vqf6d_offline"},
                                         "axes": {"axis1": [0.0, 1.0, 0.0], "score": 0.5}}
    assert sorted(x.name for x in tmp_path.iterdir()) == ["run.json"]  # no temporary file left behind
    p.write_text("[1, 2]")
    with pytest.raises(ValueError, match="run.json: expected a JSON object, got list"):
        update_sidecar(out, {"a": 1})
    p.write_text("{")
    with pytest.raises(ValueError, match="run.json: expected a JSON sidecar, got unreadable JSON"):
        update_sidecar(out, {"a": 1})
    with pytest.raises(TypeError, match="expected JSON-serialisable values, got object"):
        update_sidecar(tmp_path / "other.csv", {"a": object()})
    assert not (tmp_path / "other.json").exists()
    assert sorted(x.name for x in tmp_path.iterdir()) == ["run.json"]
    clear_sidecar(out)
    clear_sidecar(out)  # absent: nothing to do
    assert not p.exists()


def test_a_new_run_replaces_a_stale_sidecar(raw_npz, tmp_path):
    out = tmp_path / "o.csv"
    update_sidecar(out, {"stale": True})
    assert main(["estimate", str(raw_npz), "--method", "filter", "-o", str(out)]) == 0
    assert "stale" not in json.loads(sidecar_path(out).read_text())


def test_study_auto_gives_each_estimator_its_stage_and_baselines_both():
    """RunSpec(sim=dict(orientation="auto")): smoother on vqf9d_offline, filter on vqf9d, none and oracle on both;
    the same seed, so the same raw signals (the online rows equal a study run with orientation="vqf9d")."""
    from eval.study import RunSpec, run_one

    sim_kw = dict(seed=1, duration=4.0, warmup=2.0)
    methods = ("none", "filter", "smoother", "oracle")
    rows = run_one(RunSpec(sim={**sim_kw, "orientation": "auto"}, methods=methods))
    assert [(r["method"], r["orientation_used"]) for r in rows] == [
        ("none", "vqf9d"), ("none", "vqf9d_offline"), ("filter", "vqf9d"), ("smoother", "vqf9d_offline"),
        ("oracle", "vqf9d"), ("oracle", "vqf9d_offline")]
    online = run_one(RunSpec(sim={**sim_kw, "orientation": "vqf9d"}, methods=("none", "filter", "oracle")))
    got = {(r["method"], r["orientation_used"]): r["rmse"] for r in rows}
    for r in online:
        assert got[(r["method"], "vqf9d")] == r["rmse"]
