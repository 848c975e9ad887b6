"""Throughput and memory of the heading, relative and fixed-lag smoothers, with the gtsam routes beside them.

Run: ``python benchmarks/bench_smoother.py [--quick]``. One run on one core prints

- batch smoother (default ``"banded"`` solver) samples/s at 10k, 100k and 360k samples
  (1 h at 100 Hz) and the cost growth exponent between them;
- the ``"gtsam"`` solver (gtsam Gauss-Newton) and ``"gtsam_lm"`` (gtsam LM), both on a
  NonlinearFactorGraph of the same factors (hinge as a CustomFactor around the same
  kernel), on shorter recordings, as ratios to the banded solver;
- the relative smoother (heading and tilt, axes identified) on the 1-hour recording,
  as a ratio to the heading smoother;
- fixed-lag smoother (lag 1 s) ``run`` as a ratio to ``qmt.headingCorrection`` (``1d_corr``) on the same
  recording and to the full window re-solve (``solver="reference"``), ``step`` with the share of its input
  checks, as multiples of real time at 100 Hz, beside gtsam's ``IncrementalFixedLagSmoother`` on the same
  factors;
- peak resident memory of the batch smoother on the 1-hour recording (child process).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from synthetic import best_time, hinge_recording  # noqa: E402

from estimators.base import check_step_time, step_gyr, step_quat  # noqa: E402
from estimators.fixed_lag import FixedLagSmoother  # noqa: E402
from estimators.fixed_lag_gtsam import GtsamFixedLagSmoother  # noqa: E402
from estimators.heading_smoother import HeadingSmoother  # noqa: E402
from estimators.relative_smoother import RelativeSmoother  # noqa: E402

RATE = 100.0


def qmt_heading(rec) -> object:
    """``qmt.headingCorrection`` with the ``1d_corr`` constraint on ``rec`` (the peer of the fixed-lag smoother)."""
    import qmt

    return qmt.headingCorrection(rec.gyr1, rec.gyr2, rec.quat1, rec.quat2, rec.t, rec.axis1, None,
                                 estSettings={"constraint": "1d_corr"})



def _memory_child(n: int) -> None:
    rec = hinge_recording(n, rate=RATE, seed=1)
    import tracemalloc

    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tracemalloc.start()
    HeadingSmoother().run(rec)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(f"{before} {after} {peak}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--fixed-lag", action="store_true", help="the fixed-lag smoother's figures only")
    ap.add_argument("--memory-child", type=int, default=0, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.memory_child:
        _memory_child(a.memory_child)
        return 0
    sizes = [10_000, 100_000, 360_000] if not a.quick else [2_000, 10_000, 36_000]
    recs = {n: hinge_recording(n, rate=RATE, seed=1) for n in sizes}
    HeadingSmoother().run(recs[sizes[0]])  # load compiled kernels
    FixedLagSmoother().run(recs[sizes[0]].slice(0, 500))

    print(f"one core, {RATE:.0f} Hz synthetic hinge recordings (benchmarks/synthetic.py)\n")
    if not a.fixed_lag:
        print("batch HeadingSmoother (solver='banded', constant-velocity drift, Huber)")
        times = {}
        for n in sizes:
            times[n] = best_time(lambda r=recs[n]: HeadingSmoother().run(r), a.repeat)
            it = HeadingSmoother().run(recs[n]).info["iterations"]
            print(f"  N={n:>7d}: {times[n]:8.3f} s  {n / times[n]:>12,.0f} samples/s  ({it} Gauss-Newton iterations)")
        ns = np.array(sizes, float)
        slope = np.polyfit(np.log(ns), np.log([times[n] for n in sizes]), 1)[0]
        print(f"  cost grows as N^{slope:.2f}; 1 h at 100 Hz: {sizes[-1] / times[sizes[-1]] / 100_000:.1f}x the "
              f"100,000 samples/s target")

        n_g = sizes[0]
        tg = best_time(lambda: HeadingSmoother(solver="gtsam").run(recs[n_g]), 1)
        print(f"\nsolver='gtsam' (gtsam Gauss-Newton, CustomFactor hinge), N={n_g}: {tg:.2f} s, "
              f"{n_g / tg:,.0f} samples/s = {tg / times[n_g]:.0f}x the banded time")
        n_l = 2_000
        r_l = recs[sizes[0]].slice(0, n_l)
        tb = best_time(lambda: HeadingSmoother().run(r_l), a.repeat)
        tl = best_time(lambda: HeadingSmoother(solver="gtsam_lm").run(r_l), 1)
        print(f"solver='gtsam_lm' (gtsam LM, CustomFactor hinge), N={n_l}: {tl:.2f} s, {n_l / tl:,.0f} samples/s = "
              f"{tl / tb:.0f}x the banded time")

        n_r = sizes[-1]
        tr = best_time(lambda: RelativeSmoother().run(recs[n_r]), 1)
        n_q = sizes[0]
        tqb = best_time(lambda: RelativeSmoother().run(recs[n_q]), 1)
        tqg = best_time(lambda: RelativeSmoother(solver="gtsam").run(recs[n_q]), 1)
        print(f"\nRelativeSmoother (axes identified, heading smoother x2, tilt solve on the core), N={n_r}: "
              f"{tr:.2f} s, "
              f"{n_r / tr:,.0f} samples/s = {tr / times[n_r]:.1f}x the HeadingSmoother time; with the tilt problem "
              f"optimised by gtsam (solver='gtsam'), N={n_q}: {tqg / tqb:.0f}x the time")

    print("\nFixedLagSmoother (lag 1 s)")
    n_f = 100_000 if not a.quick else 10_000
    r_f = recs[sizes[-1]].slice(0, n_f)
    tf = best_time(lambda: FixedLagSmoother().run(r_f), a.repeat)
    tq = best_time(lambda: qmt_heading(r_f), a.repeat)
    print(f"  run,  N={n_f}: {tf:.2f} s  {n_f / tf:,.0f} samples/s = {n_f / tf / RATE:.0f}x real time = "
          f"{tq / tf:.1f}x qmt.headingCorrection (1d_corr, same recording: {n_f / tq:,.0f} samples/s)")
    n_r = 5_000
    FixedLagSmoother(solver="reference").run(r_f.slice(0, 300))  # load its compiled kernel
    tr_ = best_time(lambda: FixedLagSmoother(solver="reference").run(r_f.slice(0, n_r)), 1)
    ti_ = best_time(lambda: FixedLagSmoother().run(r_f.slice(0, n_r)), a.repeat)
    print(f"  run, solver='reference' (full window re-solve per sample), N={n_r}: {tr_ / n_r * 1e6:.1f} us/sample = "
          f"{tr_ / ti_:.0f}x the incremental window's time")
    n_s = 5_000
    r_s = r_f.slice(0, n_s)
    fl = FixedLagSmoother()
    rows = list(zip(r_s.t, r_s.quat1, r_s.quat2, r_s.gyr1, r_s.gyr2))

    def steps() -> None:
        fl.reset(r_s.axis1, r_s.axis2)
        for t, q1, q2, g1, g2 in rows:
            fl.step(t, q1, q2, g1, g2)

    def checks() -> None:  # the input checks step() makes, alone
        prev = None
        for t, q1, q2, g1, g2 in rows:
            check_step_time("s", t, prev)
            step_quat("s", "quat1", q1), step_quat("s", "quat2", q2)
            step_gyr("s", "gyr1", g1), step_gyr("s", "gyr2", g2)
            prev = t

    steps()
    ts_ = best_time(steps, a.repeat)
    tc_ = best_time(checks, a.repeat)
    print(f"  step, N={n_s}: {ts_ / n_s * 1e6:.1f} us/step = {n_s / ts_ / RATE:.0f}x real time; the input checks "
          f"(time, two quaternions, two gyroscope samples) {tc_ / n_s * 1e6:.1f} us = {tc_ / ts_ * 100:.0f} %")
    n_i = 1_000
    ti = best_time(lambda: GtsamFixedLagSmoother().run(r_f.slice(0, n_i)), 1)
    to = best_time(lambda: FixedLagSmoother().run(r_f.slice(0, n_i)), 1)
    print(f"  GtsamFixedLagSmoother (gtsam IncrementalFixedLagSmoother, same factors, CustomFactor hinge), N={n_i}: "
          f"{ti / n_i * 1e6:.0f} us/sample = {n_i / ti / RATE:.1f}x real time; {ti / to:.0f}x the time of "
          f"FixedLagSmoother.run")

    if a.fixed_lag:
        return 0
    n_m = sizes[-1]
    out = subprocess.run([sys.executable, __file__, "--memory-child", str(n_m)], capture_output=True, text=True,
                         check=True, env=dict(os.environ))
    before, after, peak = (int(x) for x in out.stdout.split())
    print(f"\npeak RSS of the process (data generation + batch smoother), N={n_m}: {after / 1024:.0f} MiB "
          f"(before the smoother: {before / 1024:.0f} MiB; limit 2048 MiB); peak numpy allocations of the "
          f"smoother (tracemalloc): {peak / 2**20:.0f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
