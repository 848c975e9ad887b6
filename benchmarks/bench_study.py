"""Scaling of a stored study: wall time, runs/s, speedup over workers and the runner's overhead, in one run.

Run: ``python benchmarks/bench_study.py [--study table1] [--runs 100] [--workers 1,2] [--dask]``. Runs the
shipped study (default: Table I, every estimator and the oracle) into a fresh results store once per
worker count (and on a Dask LocalCluster of the largest count with ``--dask``), and prints a markdown table:

- wall: time from the first submission to the last part written (pool start-up included);
- run time: the sum of the runs' in-worker times (simulation, every method, scoring);
- storage: time the parent spent writing parts, as % of the run time;
- overhead: ``(workers * wall - run time) / run time``: every worker-second not spent in a run
  (scheduling, storage, start-up, and for more than one worker the idle tail and the parent's share
  of the cores);
- load avg: the machine's 1-minute load average before -> after (other processes share the cores).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from eval.runner import connect_dask, run_stored  # noqa: E402
from eval.store import ResultStore  # noqa: E402
from eval.studyfile import builtin_study  # noqa: E402


def _measure(study, workers: int, client=None) -> dict:
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as d:
        res = run_stored(study.specs, ResultStore(Path(d) / "s.parquet"), name=study.name, workers=workers,
                         client=client, progress=False)
    if res.failed or res.ran != len(study.specs):
        raise SystemExit(f"{len(res.failed)} runs failed: {res.failed[:1]}")
    return {"workers": workers, "wall": res.wall_s, "work": res.work_s, "store": res.store_s,
            "load": (load0, os.getloadavg()[0]), "rows": [(r["key"], r["method"], r["rmse"]) for r in res.rows]}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default="table1")
    ap.add_argument("--runs", type=int, default=None, help="seeds per cell (default: the study's)")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts (default 1,2)")
    ap.add_argument("--dask", action="store_true", help="also on a Dask LocalCluster of the largest count")
    a = ap.parse_args(argv)
    study = builtin_study(a.study, seeds=a.runs)
    counts = [int(w) for w in a.workers.split(",")]
    builtin_study(a.study, seeds=1)  # imports and checks before timing
    results = [_measure(study, w) for w in counts]
    if a.dask:
        client, cluster = connect_dask("local", max(counts))
        try:
            r = _measure(study, max(counts), client)
        finally:
            client.close()
            cluster.close()
        r["label"] = f"Dask LocalCluster, {max(counts)}"
        results.append(r)
    same = all(r["rows"] == results[0]["rows"] for r in results)
    n = len(study.specs)
    print(f"{a.study}: {n} runs x {len(study.specs[0].methods)} methods ({', '.join(study.specs[0].methods)})\n")
    print("| workers | wall (s) | runs/s | speedup vs first | run time (s) | storage | overhead | load avg |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results:
        w = r["workers"]
        print(f"| {r.get('label', w)} | {r['wall']:.1f} | {n / r['wall']:.2f} | {results[0]['wall'] / r['wall']:.2f}x"
              f" | {r['work']:.1f} | {100 * r['store'] / r['work']:.2f} % | "
              f"{100 * (w * r['wall'] - r['work']) / r['work']:.1f} % | {r['load'][0]:.1f} -> {r['load'][1]:.1f} |")
    print(f"\nidentical results in every configuration: {same}")


if __name__ == "__main__":
    main()
