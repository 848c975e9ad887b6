"""The long fuzz run: every property of tests/fuzzing.py with 10,000 examples (docs/reliability.md).

Run: ``python scripts/fuzz.py [--examples 10000] [--gtsam-examples 2000] [--jobs N] [--json out.json]``
(``--jobs``: properties run in that many processes at once).
Prints, per property, the examples run, their outcomes (accepted, rejected with which
documented error, ...), failures (the falsifying example hypothesis shrank to) and the
time taken; ``--json`` also writes them. The examples are derandomised: the same
command gives the same examples.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fuzzing import OUTCOMES, corrupted, estimator_properties, recording_errors, recordings  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402

from estimators.registry import METHODS  # noqa: E402


def _run(name: str, prop, strategy, examples: int) -> dict:
    s = settings(max_examples=examples, deadline=None, derandomize=True, database=None, print_blob=True,
                 suppress_health_check=list(HealthCheck))
    t0 = time.perf_counter()
    failure = None
    try:
        s(given(strategy)(prop))()
    except Exception as e:  # a falsified property: record it and go on with the next
        failure = "".join(traceback.format_exception_only(type(e), e)).strip()[:2000]
    counts = dict(OUTCOMES[name])
    examples = sum(v for k, v in counts.items() if not k.startswith("implausible, unchecked"))
    return {"property": name, "examples": examples, "outcomes": counts, "failure": failure,
            "seconds": round(time.perf_counter() - t0, 1)}


def _property_of(name: str):
    def prop(kw: dict) -> None:
        estimator_properties(name, kw)

    prop.__name__ = f"estimator_properties_{name}"
    return prop


def _job(name: str, examples: int) -> dict:
    if name == "recording_errors":
        return _run(name, recording_errors, corrupted(), examples)
    return _run(name, _property_of(name), recordings(), examples)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=10_000, help="examples per property (default 10000)")
    ap.add_argument("--gtsam-examples", type=int, default=2_000,
                    help="examples for mhe_gtsam, the slow reference (default 2000)")
    ap.add_argument("--methods", default=None, help="comma-separated estimator names (default: all registered)")
    ap.add_argument("--jobs", type=int, default=1, help="processes running properties at once (default 1)")
    ap.add_argument("--json", default=None, help="also write the results as JSON to this file")
    a = ap.parse_args(argv)
    names = ["recording_errors", *(a.methods.split(",") if a.methods else list(METHODS))]
    todo = {name: a.gtsam_examples if name == "mhe_gtsam" else a.examples for name in names}
    done: dict[str, dict] = {}

    def record(r: dict) -> None:  # each result as it comes, so that an interrupted run keeps what it has
        done[r["property"]] = r
        print(json.dumps(r), flush=True)
        if a.json:
            from imujoint.io import atomic_write_text

            atomic_write_text(a.json, json.dumps([done[k] for k in names if k in done], indent=1))

    if a.jobs > 1:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=a.jobs) as pool:
            order = sorted(todo, key=lambda k: k != "mhe_gtsam")  # the slow reference first, not alone at the end
            for f in as_completed([pool.submit(_job, name, todo[name]) for name in order]):
                record(f.result())
    else:
        for name, n in todo.items():
            record(_job(name, n))
    results = [done[k] for k in names]
    print("\n| property | examples | outcomes | failures | time (s) |\n|---|---|---|---|---|")
    for r in results:
        out = ", ".join(f"{k} {v}" for k, v in sorted(r["outcomes"].items(), key=lambda kv: -kv[1]))
        print(f"| {r['property']} | {r['examples']} | {out} | {r['failure'] or 'none'} | {r['seconds']} |")
    return 1 if any(r["failure"] for r in results) else 0


if __name__ == "__main__":
    raise SystemExit(main())
