"""Hinge-axis identification: the compiled fit against its scipy reference and against qmt, one run.

Two tables:

1. Solver: ``estimate_hinge_axes(rec)`` (``solver="compiled"``, the default) against
   ``estimate_hinge_axes(rec, solver="reference")`` (``scipy.optimize.least_squares``, FFT lag sums) on the
   five rig trials (``eval.rig.prepare_trial(path)[2]``, from ``--shared``; skipped when absent) and the
   bundled ``tests/data/data_1D_01.mat``: best-of-``repeat`` time of each, their ratio, the largest
   angle between their axes (rad), and the run time of the raw-IMU joint graph (``JointGraphSmoother``,
   default ``axes="identify"``, so the identification runs inside it) with the identification's share.
2. Peer: remounted simulations (``sim.simulate``, finger, the paper's noise, ``eval.axes.random_mounting``)
   of 10, 60 and 300 s at 100 Hz, and the bundled rig trial remounted (reference axes from the optical
   relative rotation), ours against ``qmt.jointAxisEstHingeOlsson``. Both methods get the raw gyroscopes
   and accelerometers, no axes.

Run: ``python benchmarks/bench_axes.py [--repeat 5] [--shared PATH] [--clock wall|thread]
[--out docs/axes_speed.md]``. Prints markdown tables; axis errors in deg (ours signed, qmt up to sign).
``--clock thread``: the running thread's processor time, steadier on a shared machine.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy: one core, as every benchmark here
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_all import CLOCKS  # noqa: E402
from synthetic import best_time  # noqa: E402

import sim  # noqa: E402
from estimators import JointGraphSmoother, estimate_hinge_axes  # noqa: E402
from estimators.axes import angle_between_deg, sign_convention  # noqa: E402
from eval.axes import axis_error_deg, qmt_axes, random_mounting, remount, remounted_trial  # noqa: E402
from imujoint.io import atomic_write_text  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def cases() -> list[tuple[str, object, object, object]]:
    """(label, recording without axes, reference axis1, reference axis2)."""
    out = []
    for dur in (10.0, 60.0, 300.0):
        rec = sim.simulate(seed=1, orientation=None, disturbance=None, duration=dur, warmup=0.0,
                           motion=sim.MotionParams(jitter=0.3))
        moved = remount(rec, *random_mounting(1))
        t1, t2 = sign_convention(moved.axis1, moved.axis2)
        out.append((f"simulation {dur:g} s", moved.replace(axis1=None, axis2=None), t1, t2))
    rec, r1, r2, _ = remounted_trial(REPO / "tests" / "data" / "data_1D_01.mat", seed=0)
    out.append(("rig data_1D_01 (60 s, 50 Hz)", rec, r1, r2))
    return out


def solver_rows(shared: str | None, repeat: int, clock=CLOCKS["wall"]) -> list[str]:
    """Table 1 (module docstring): compiled against reference identification, and the graph run around it."""
    from eval.rig import prepare_trial, trial_paths
    from imujoint import io

    recs = [(p.stem, prepare_trial(p)[2]) for p in trial_paths(shared)]
    recs.append(("bundled data_1D_01 (as loaded)", io.load(REPO / "tests" / "data" / "data_1D_01.mat")))
    lines = ["| data | samples | compiled (s) | reference (s) | time ratio reference / compiled | "
             "largest axis difference (rad) | graph run (s) | identification share of the graph run |",
             "|---|---|---|---|---|---|---|---|"]
    for label, rec in recs:
        c1, c2, _ = estimate_hinge_axes(rec)
        r1, r2, _ = estimate_hinge_axes(rec, solver="reference")
        diff = math.radians(max(angle_between_deg(c1, r1), angle_between_deg(c2, r2)))
        t_c = best_time(lambda rec=rec: estimate_hinge_axes(rec), repeat, clock)
        t_r = best_time(lambda rec=rec: estimate_hinge_axes(rec, solver="reference"), repeat, clock)
        graph = JointGraphSmoother()
        t_g = best_time(lambda rec=rec, graph=graph: graph.run(rec), max(1, repeat // 2), clock)
        lines.append(f"| {label} | {rec.n} | {t_c:.4f} | {t_r:.3f} | {t_r / t_c:.1f} | {diff:.1e} | {t_g:.3f} | "
                     f"{100 * t_c / t_g:.1f} % |")
        print(lines[-1], flush=True)
    return lines


def peer_rows(repeat: int, clock=CLOCKS["wall"]) -> list[str]:
    """Table 2 (module docstring): ours against qmt."""
    lines = ["| data | samples | ours (s) | qmt (s) | time ratio ours / qmt | ours axis1 / axis2 error (deg) | "
             "qmt axis1 / axis2 error (deg) |", "|---|---|---|---|---|---|---|"]
    for label, rec, t1, t2 in cases():
        a1, a2, _ = estimate_hinge_axes(rec)
        p1, p2 = qmt_axes(rec)
        t_ours = best_time(lambda rec=rec: estimate_hinge_axes(rec), repeat, clock)
        t_qmt = best_time(lambda rec=rec: qmt_axes(rec), repeat, clock)
        lines.append(f"| {label} | {rec.n} | {t_ours:.4f} | {t_qmt:.3f} | {t_ours / t_qmt:.2f} | "
                     f"{axis_error_deg(a1, t1, True):.3f} / {axis_error_deg(a2, t2, True):.3f} | "
                     f"{axis_error_deg(p1, t1):.3f} / {axis_error_deg(p2, t2):.3f} |")
        print(lines[-1], flush=True)
    return lines


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--shared", default=None, help="shared directory (default: $IMUJOINT_SHARED or ../shared)")
    ap.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                    help="wall clock (default) or this thread's processor time (steadier on a shared machine)")
    ap.add_argument("--out", default=None, help="markdown file to write (e.g. docs/axes_speed.md)")
    a = ap.parse_args(argv)
    clock = CLOCKS[a.clock]
    solver = "\n".join(solver_rows(a.shared, a.repeat, clock))
    peer = "\n".join(peer_rows(a.repeat, clock))
    if a.out:
        cmd = ("python benchmarks/bench_axes.py" + (f" --repeat {a.repeat}" if a.repeat != 5 else "")
               + (f" --shared {a.shared}" if a.shared else "") + (" --clock thread" if a.clock == "thread" else "")
               + f" --out {a.out}")
        timing = "processor time of the running thread" if a.clock == "thread" else "wall times"
        atomic_write_text(Path(a.out),
            "# Joint-axis identification: speed against the reference solver and the peer\n\n"
            f"Generated by `{cmd}` (one run, best of {a.repeat}, {timing}, one thread); do not edit by hand. "
            "Accuracy on more data: [axes.md](axes.md).\n\n"
            "## Compiled fit against the scipy reference\n\n"
            "`estimate_hinge_axes(rec)` (gyro method, `solver=\"compiled\"`: compiled Levenberg-Marquardt, the ten "
            "starts screened on 500 samples) against `estimate_hinge_axes(rec, solver=\"reference\")` "
            "(`scipy.optimize.least_squares` from every start on the multistart subsample, FFT lag sums), the "
            "same recording, the same residual and Jacobian. Rig trials as `eval.rig.prepare_trial` aligns them. "
            "Graph run: `JointGraphSmoother().run(rec)` (default `axes=\"identify\"`, best of "
            f"{max(1, a.repeat // 2)}), which includes the compiled identification.\n\n"
            "Where the time went and what the compiled path does: the reference spends it in Python around "
            "`least_squares` (19 solves, several hundred residual and Jacobian evaluations, each allocating "
            "(n, 4) rows) and in FFTs of the whole residual sequence for the serial-correlation terms of the "
            "covariance (five candidate Huber thresholds and the final one). The compiled solver "
            "(`estimators/axes_kernels.py`) accumulates the 4x4 normal equations of the same residual in one "
            "pass per evaluation without storing rows, screens the ten starts on 500 evenly spread samples "
            "and refines only the distinct solutions on the multistart subsample, warm-starts every Huber round "
            "on all samples from the previous one (3-5 evaluations each), finds the correlation length by direct "
            "lag sums and the Bartlett-weighted lag sum by running sums (O(n) for any window). The axes, "
            "`uncertainty_deg` and the other quality fields of `info` (all but `nfev` and `solve_time`) agree with the "
            "reference (tests/test_axes_solver.py). "
            "The first call in a process also loads the compiled kernels from numba's cache (a few tenths of a "
            "second, not in the table).\n\n"
            + solver + "\n\n## Against the peer\n\n"
            "Ours: `estimate_hinge_axes(rec)` (gyro method, ten starts, Huber refinement, uncertainty and checks). "
            "qmt: `qmt.jointAxisEstHingeOlsson(acc1, acc2, gyr1, gyr2)`, default settings (Gauss-Newton from one "
            "start and its sign flip).\n\n" + peer + "\n")
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
