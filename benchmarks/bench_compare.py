"""Speed of the smoothers against an earlier revision of this repository, measured in one run.

Run: ``python benchmarks/bench_compare.py REV [--rounds 3] [--quick]``. The revision is
exported (``git archive``) into a temporary folder; the same measurement (this file's
``--child`` mode, using only the public estimators) runs alternately on that tree and on
the working tree, each in its own process with its own tree first on ``sys.path``, so both
see the same machine load. Prints, per quantity, the best of the rounds for each tree and
the ratio:

- batch ``HeadingSmoother`` throughput on 1 hour at 100 Hz (360,000 samples);
- ``FixedLagSmoother`` (lag 1 s) ``run`` throughput on 60,000 samples;
- ``FixedLagSmoother.step`` time per sample with gyroscopes (5,000 steps);
- ``RelativeSmoother`` throughput on 100,000 samples.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve()
REPO = HERE.parent.parent


def _child(quick: bool) -> None:
    sys.path.insert(0, str(Path.cwd() / "benchmarks"))
    from synthetic import best_time, hinge_recording

    from estimators import FixedLagSmoother, HeadingSmoother, RelativeSmoother

    n_b, n_f, n_s, n_r = (360_000, 60_000, 5_000, 100_000) if not quick else (36_000, 6_000, 1_000, 10_000)
    rec = hinge_recording(n_b, rate=100.0, seed=1)
    HeadingSmoother().run(rec.slice(0, 2000))
    FixedLagSmoother().run(rec.slice(0, 500))
    RelativeSmoother().run(rec.slice(0, 2000))
    out = {"batch_samples_per_s": n_b / best_time(lambda: HeadingSmoother().run(rec), 2)}
    rf = rec.slice(0, n_f)
    out["mhe_run_samples_per_s"] = n_f / best_time(lambda: FixedLagSmoother().run(rf), 1)
    rs = rec.slice(0, n_s)
    fl = FixedLagSmoother()

    def steps(r=rs) -> None:
        fl.reset(r.axis1, r.axis2)
        for t, q1, q2, g1, g2 in zip(r.t, r.quat1, r.quat2, r.gyr1, r.gyr2):
            fl.step(t, q1, q2, g1, g2)

    steps(rs.slice(0, 300))  # compile the step path
    out["mhe_step_us"] = best_time(steps, 2) / n_s * 1e6
    rr = rec.slice(0, n_r)
    out["relative_samples_per_s"] = n_r / best_time(lambda: RelativeSmoother().run(rr), 1)
    print(json.dumps(out))


def _measure(tree: Path, quick: bool) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
               NUMBA_NUM_THREADS="1")
    args = [sys.executable, str(HERE), "--child"] + (["--quick"] if quick else [])
    res = subprocess.run(args, cwd=tree, env=env, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev", nargs="?", help="git revision to compare against (e.g. a commit before a change)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds (best of each is reported)")
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        _child(a.quick)
        return 0
    if not a.rev:
        ap.error("expected a git revision to compare against")
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        base.mkdir()
        archive = subprocess.run(["git", "-C", str(REPO), "archive", a.rev], capture_output=True, check=True).stdout
        tar_path = Path(tmp) / "base.tar"
        tar_path.write_bytes(archive)
        with tarfile.open(tar_path) as tf:
            tf.extractall(base, filter="data")
        rows: dict[str, list[dict[str, float]]] = {"before": [], "after": []}
        for _ in range(a.rounds):
            rows["before"].append(_measure(base, a.quick))
            rows["after"].append(_measure(REPO, a.quick))
    higher = {"batch_samples_per_s", "mhe_run_samples_per_s", "relative_samples_per_s"}
    print(f"before: {a.rev}, after: working tree; best of {a.rounds} alternating rounds, one core each\n")
    print(f"{'quantity':<26} {'before':>14} {'after':>14} {'after/before time':>18}")
    for key in rows["before"][0]:
        pick = max if key in higher else min
        b = pick(r[key] for r in rows["before"])
        n = pick(r[key] for r in rows["after"])
        ratio = b / n if key in higher else n / b
        print(f"{key:<26} {b:>14,.1f} {n:>14,.1f} {ratio:>17.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
