"""Study files, the Parquet results store and its resume, Dask vs pool, reports."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from eval.report import cell_columns, load_results, summary, write_report
from eval.runner import run_stored
from eval.store import ResultStore, code_identity, run_key
from eval.study import RunSpec, run_one
from eval.studyfile import builtin_study, load_study, parse_study
from imujoint_cli.main import main

REPO = Path(__file__).resolve().parents[1]
TIMING = ("method_s", "run_s")

SMALL = """
[study]
name = "small"
seeds = {seeds}
methods = ["none", "filter", "oracle"]

[sim]
duration = 3.0
warmup = 2.0

[[grid]]
disturbance = "none"
tags = {{ field = "homogeneous" }}

[[grid]]
disturbance = "recorded"
es_deg = [0, 4]
tags = {{ field = "disturbed" }}
"""


def _study_file(tmp_path, seeds=2):
    p = tmp_path / "small.toml"
    p.write_text(SMALL.format(seeds=seeds))
    return p


def _plain(rows):
    """Rows without the wall-clock columns (the only ones that differ between two runs of the same study)."""
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The small study run once, uninterrupted, in this process."""
    d = tmp_path_factory.mktemp("ref")
    st = load_study(_study_file(d))
    res = run_stored(st.specs, ResultStore(d / "small.parquet"), name=st.name, workers=1, progress=False)
    return d, st, res


def test_study_file_expands_the_grid(tmp_path):
    st = load_study(_study_file(tmp_path, seeds=3))
    assert st.name == "small" and len(st.specs) == (1 + 2) * 3
    sims = [s.sim for s in st.specs]
    assert sims[0] == {"duration": 3.0, "warmup": 2.0, "disturbance": None, "seed": 0}
    assert sims[3] == {"duration": 3.0, "warmup": 2.0, "disturbance": "recorded", "es_deg": 0.0, "seed": 0}
    assert sims[-1]["es_deg"] == 4.0 and sims[-1]["seed"] == 2
    assert {s.tags["field"] for s in st.specs[3:]} == {"disturbed"}


@pytest.mark.parametrize("text, msg", [
    ('[study]\nseeds = 0', "seeds: expected seeds as an integer >= 1"),
    ('[study]\nmethods = ["filter", "kalman"]', 'invalid method "kalman"'),
    ('[sim]\nscenario = "fingr"', 'invalid scenario="fingr"'),
    ('[sim]\nes_deg = "3"', "expected es_deg as a number"),
    ('[sim]\nspeed = 3', 'unknown key "speed"'),
    ('[params.filter]\ntauu = 1.0', r"\[params.filter\]"),
    ('[[grid]]\nej_deg = []', "expected at least one value"),
])
def test_study_file_errors_name_the_key(text, msg):
    with pytest.raises(ValueError, match=msg):
        parse_study(__import__("tomllib").loads(text), source="bad.toml")


def test_shipped_studies_are_the_paper_design():
    t1 = builtin_study("table1", seeds=2)
    assert len(t1.specs) == 3 * 2 * 2  # fusions x fields x runs
    assert {(s.sim["orientation"], s.sim["disturbance"], s.tags["field"]) for s in t1.specs} == {
        (o, d, f) for o in ("vqf9d_norej", "vqf9d", "vqf6d") for d, f in ((None, "homogeneous"),
                                                                         ("recorded", "disturbed"))}
    f7 = builtin_study("fig7", seeds=1)
    assert "none" not in f7.specs[0].methods and "oracle" in f7.specs[0].methods
    es = [s for s in f7.specs if s.tags["kind"] == "es"]
    assert [s.sim["es_deg"] for s in es] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert all("ej_deg" not in s.sim for s in es)
    f7o = builtin_study("fig7", seeds=1, overrides={"es_deg": [0.0, 2.0], "ej_deg": [1.0]})
    assert [(s.tags["kind"], s.sim.get("es_deg"), s.sim.get("ej_deg")) for s in f7o.specs] == [
        ("es", 0.0, None), ("es", 2.0, None), ("ej", None, 1.0)]


def test_variants_run_an_estimator_with_other_parameters(tmp_path):
    import tomllib

    doc = tomllib.loads("""
[study]
methods = ["filter", "filter_slow"]
[sim]
duration = 3.0
warmup = 2.0
[variants.filter_slow]
method = "filter"
tau = 0.5
""")
    st = parse_study(doc, source="v.toml")
    assert st.specs[0].variants == {"filter_slow": "filter"} and st.specs[0].params == {"filter_slow": {"tau": 0.5}}
    res = run_stored(st.specs, ResultStore(tmp_path / "v.parquet"), name="v", workers=1, progress=False)
    import sim
    from estimators import HeadingFilter
    from eval.metrics import rmse_deg

    rec = sim.simulate(**st.specs[0].sim)
    by = {r["method"]: r for r in res.rows}
    assert by["filter_slow"]["estimator"] == "filter" and by["filter_slow"]["params_json"] == '{"tau": 0.5}'
    assert by["filter_slow"]["rmse"] == rmse_deg(HeadingFilter(tau=0.5).run(rec).angle, rec.truth.angle)
    assert by["filter"]["rmse"] == rmse_deg(HeadingFilter().run(rec).angle, rec.truth.angle)
    assert by["filter"]["rmse"] != by["filter_slow"]["rmse"]
    with pytest.raises(ValueError, match=r"\[variants.filter_slow\]"):
        parse_study({**doc, "variants": {"filter_slow": {"method": "filter", "tau": -1.0}}}, source="v.toml")
    with pytest.raises(ValueError, match='got the estimator name "smoother"'):
        parse_study({**doc, "variants": {"smoother": {"method": "filter"}}}, source="v.toml")


def test_key_changes_with_parameters_and_code():
    a = RunSpec(sim={"seed": 0}, methods=("filter",))
    assert run_key(a) == run_key(RunSpec(sim={"seed": 0}, methods=("filter",)))
    assert run_key(a) != run_key(RunSpec(sim={"seed": 1}, methods=("filter",)))
    assert run_key(a) != run_key(RunSpec(sim={"seed": 0}, methods=("filter",), params={"filter": {"tau": 1.0}}))
    assert run_key(a) != run_key(a, code="0.0.0+0000")
    assert code_identity().startswith("0.") and len(code_identity().split("+")[1]) == 16


def test_rows_equal_the_in_memory_runner(reference):
    _, st, res = reference
    assert res.ran == len(st.specs) and res.skipped == 0 and not res.failed
    direct = [r for s in st.specs for r in run_one(s)]
    assert [(r["method"], r["rmse"], r["delta_rmse"]) for r in res.rows] == \
        [(r["method"], r["rmse"], r["delta_rmse"]) for r in direct]
    assert all(r["incl_n"] and sum(r["incl_n"]) == 300 for r in res.rows)  # 3 s at 100 Hz, every sample binned


def test_resume_skips_finished_runs(reference, tmp_path):
    d, st, res = reference
    again = run_stored(st.specs, ResultStore(d / "small.parquet"), name=st.name, workers=1, progress=False)
    assert again.ran == 0 and again.skipped == len(st.specs)
    assert again.rows == res.rows


def test_sigkill_mid_study_then_resume_loses_and_duplicates_nothing(reference, tmp_path):
    """A real subprocess killed with SIGKILL (pool workers too) while it runs; the resumed table equals the
    uninterrupted one."""
    _, st_ref, ref = reference
    f = _study_file(tmp_path, seeds=12)  # 36 runs: long enough to kill in the middle
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "imujoint_cli.main", "study", str(f), "--out", str(out), "--workers", "2",
           "--no-progress", "--no-report"]
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    parts = out / "small.parquet"
    deadline = time.monotonic() + 120
    while len(list(parts.glob("part-*.parquet"))) < 3 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.01)
    assert proc.poll() is None, "the study finished before it could be killed: make it longer"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    st = load_study(f)
    stored = ResultStore(parts).keys()
    assert 3 <= len(stored) < len(st.specs)
    res = run_stored(st.specs, ResultStore(parts), name=st.name, workers=2, progress=False)
    assert res.ran == len(st.specs) - len(stored) and res.skipped == len(stored) and not res.failed
    keys = [r["key"] for r in res.rows]
    assert len(keys) == 3 * len(st.specs) and len(set(keys)) == len(st.specs)  # 3 methods per run, none twice
    uninterrupted = run_stored(st.specs, ResultStore(tmp_path / "u.parquet"), name=st.name, workers=1,
                               progress=False)
    assert _plain(res.rows) == _plain(uninterrupted.rows)
    # the first runs are the reference study's runs (same seeds): the same numbers
    ref_rmse = {(r["key"], r["method"]): r["rmse"] for r in ref.rows}
    assert all(ref_rmse.get((r["key"], r["method"]), r["rmse"]) == r["rmse"] for r in res.rows)


def test_dask_local_cluster_equals_pool(reference, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    from eval.runner import connect_dask

    _, st, ref = reference
    client, cluster = connect_dask("local", 2)
    try:
        got = run_stored(st.specs, ResultStore(tmp_path / "d.parquet"), name=st.name, client=client, progress=False)
        # the command line on an existing scheduler (tcp://HOST:PORT)
        f = _study_file(tmp_path)
        assert main(["study", str(f), "--out", str(tmp_path / "tcp"), "--dask", cluster.scheduler_address,
                     "--no-progress", "--no-report"]) == 0
        tcp = ResultStore(tmp_path / "tcp" / "small.parquet").rows()
    finally:
        client.close()
        cluster.close()
    assert _plain(tcp) == _plain(ref.rows)
    assert main(["study", str(f), "--out", str(tmp_path / "x"), "--dask", "udp://nowhere"]) == 2
    pool = run_stored(st.specs, ResultStore(tmp_path / "p.parquet"), name=st.name, workers=2, progress=False)
    assert _plain(got.rows) == _plain(pool.rows) == _plain(ref.rows)
    assert isinstance(distributed.Client, type)


def test_corrupt_and_partial_parts_are_reported_by_name(reference, tmp_path, capsys):
    import shutil

    d, st, ref = reference
    store_dir = tmp_path / "small.parquet"
    shutil.copytree(d / "small.parquet", store_dir)
    parts = sorted(store_dir.glob("part-*.parquet"))
    bad, cut = parts[0], parts[1]
    import pyarrow.parquet as pq

    # a run left intact for the figure (part names are key hashes, so which runs are hit depends on the code)
    intact = int(pq.read_table(parts[2], columns=["run_index"]).column("run_index")[0].as_py())
    bad.write_bytes(b"not parquet at all")
    cut.write_bytes(cut.read_bytes()[: cut.stat().st_size // 2])
    (store_dir / ".tmp-part-x.parquet-1").write_bytes(b"PAR1")  # an interrupted write
    # the report names them and leaves them out
    assert main(["report", str(tmp_path), "--run", str(intact)]) == 0
    text = capsys.readouterr().out
    assert f"{bad.name}: unreadable Parquet" in text and f"{cut.name}: unreadable Parquet" in text
    assert ".tmp-part-x.parquet-1: partial write" in text
    assert f"incomplete: {len(st.specs) - 2} of {len(st.specs)} runs" in text
    # the study names them, sets them aside and runs those two runs again
    lines = []
    res = run_stored(st.specs, ResultStore(store_dir), name=st.name, workers=1, progress=False, log=lines.append)
    assert any(bad.name in s and "unreadable" in s for s in lines) and any(cut.name in s for s in lines)
    assert res.ran == 2 and (store_dir / f"_corrupt-{bad.name}").exists()
    assert _plain(res.rows) == _plain(ref.rows)


def test_report_tables_and_figures(reference, tmp_path, capsys):
    d, st, ref = reference
    rows = load_results(d)[0].rows
    assert cell_columns(rows) == ["field", "sim_es_deg"]  # sim_disturbance groups as field does
    s = {(x["field"], x["sim_es_deg"], x["method"]): x for x in summary(rows)}
    v = np.array([r["rmse"] for r in rows if r["field"] == "disturbed" and r["sim_es_deg"] == 4.0
                  and r["method"] == "filter"])
    cell = s["disturbed", 4.0, "filter"]
    assert cell["n"] == 2 and cell["mean"] == pytest.approx(v.mean()) and cell["p95"] == pytest.approx(
        np.percentile(v, 95)) and cell["median"] == pytest.approx(np.median(v))
    written = write_report(d, out=tmp_path / "rep", run=1, log=lambda s: None)
    pngs = [p for p in written if p.suffix == ".png"]
    assert [p.name for p in pngs] == ["small_error_vs_es_ej.png", "small_error_vs_inclination.png",
                                      "small_heading_offset_run1.png"]
    assert all(p.stat().st_size > 20_000 for p in pngs)  # drawn, not blank (a blank figure is ~5 kB)
    assert "| disturbed | 4.0 | oracle |" in (tmp_path / "rep" / "small_summary.md").read_text()


def test_cli_study_reports_and_resumes(tmp_path, capsys):
    f = _study_file(tmp_path, seeds=1)
    assert main(["study", str(f), "--out", str(tmp_path / "o"), "--workers", "1", "--no-progress"]) == 0
    first = capsys.readouterr().out
    assert "small: 3 runs: 3 computed now" in first and "| disturbed | 4.0 | oracle | 1 |" in first
    assert main(["study", str(f), "--out", str(tmp_path / "o"), "--workers", "1", "--no-progress"]) == 0
    assert "0 computed now" in capsys.readouterr().out
    assert main(["study", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "nope.toml: no such study file" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "typo")]) == 2 and not (tmp_path / "typo").exists()
    assert "typo: no such folder" in capsys.readouterr().err
