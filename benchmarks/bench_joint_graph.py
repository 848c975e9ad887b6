"""Speed and memory of the raw-IMU joint graph (JointGraphSmoother), against dfjimu's MAP-acc in one run.

Run: ``python benchmarks/bench_joint_graph.py [--quick] [--repeat R] [--threads T] [--shared PATH] [--out FILE]``.
With ``--out`` the tables replace the part of FILE between ``<!-- bench-joint-graph:begin -->`` and
``<!-- bench-joint-graph:end -->`` (``bench-joint-graph-one-core`` with ``--threads 1``). Prints

- on the five rig trials (``data_1D_*``, raw signals, orientations from vqf6d included in the time):
  samples/s of ``JointGraphSmoother`` (defaults, joint-centre factor with the rig's lever arms) and
  of ``dfjimu.map_acc`` (covariances of its demo, run to convergence, as in ``eval.rig``), and
  their ratio, both timed here in the same process; also their CPU times (``time.process_time``, which
  a loaded machine does not inflate as it does wall times; the one-core ratio with ``OMP_NUM_THREADS=1``),
  the graph's set-up and solve times, and the CPU time of its axis identification
  (``estimators.estimate_hinge_axes``) run alone, and the graph's CPU samples/s without it;
- on synthetic raw recordings at 100 Hz (hinge motion, gyroscope bias and noise, accelerometer
  noise; orientations from vqf6d included): time at 10k, 100k and 360k samples (1 hour), the growth
  exponent of the time with N, and the peak resident memory of each run (child process; the time
  after one 500-sample run that loads the compiled kernels from numba's cache, 1-2 s);
- the load average before and after (``os.getloadavg``). dfjimu's MAP-acc runs its Gauss-Newton loop
  on OpenMP threads (all cores by default): on a loaded machine those threads wait for each other and
  its speed drops by up to 25x, so ratios are only comparable at a low load; ``OMP_NUM_THREADS=1``
  runs it on one core, and ``--threads 1`` the graph (its default is 2: ``JointGraphParams.threads``);
- with ``--fixed-lag``: ``JointGraphFixedLag`` (defaults) at 10k, 100k and 360k samples (child processes: time,
  samples/s, peak memory) against dfjimu's MEKF-acc (the online raw-IMU peer) on the same recordings;
- with ``--profile N``: where the time of one run on N synthetic samples goes, per stage (cProfile,
  cumulative time of the stage's functions; compiled kernels are one call each, so the profiler's
  overhead stays on the Python side).
"""

from __future__ import annotations

import argparse
import cProfile
import math
import os
import pstats
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from synthetic import hinge_recording  # noqa: E402

from estimators.joint_graph import JointGraphSmoother  # noqa: E402
from imujoint import Recording  # noqa: E402
from imujoint import quat as Q  # noqa: E402

RATE = 100.0


def raw_recording(n: int, seed: int = 0) -> Recording:
    """``n`` samples at 100 Hz of the benchmark hinge motion as raw signals: gyroscopes with the strapdown
    convention (sample k over (t_k-1, t_k]), bias 0.01 rad/s and noise, accelerometers of the pure rotation
    (no translation) with noise; no orientations (the estimator computes them)."""
    base = hinge_recording(n, RATE, seed)
    rng = np.random.default_rng(seed + 1)
    q = [base.truth.quat1, base.truth.quat2]
    out = {}
    for i, qi in enumerate(q, start=1):
        w = np.zeros((n, 3))
        w[1:] = Q.to_rotvec(Q.mul(Q.conj(qi[:-1]), qi[1:])) * RATE
        w[0] = w[1]
        out[f"gyr{i}"] = w + 0.01 * rng.standard_normal(3) + 1e-3 * rng.standard_normal((n, 3))
        out[f"acc{i}"] = Q.rotate(Q.conj(qi), np.array([0.0, 0.0, 9.81])) + 0.02 * rng.standard_normal((n, 3))
    return Recording(t=base.t, axis1=base.axis1, axis2=base.axis2, **out)


def _memory_child(n: int, threads: int) -> None:
    JointGraphSmoother(threads=threads).run(raw_recording(500))  # load the compiled kernels from numba's cache first
    rec = raw_recording(n)
    t0 = time.perf_counter()
    JointGraphSmoother(threads=threads).run(rec)
    dt = time.perf_counter() - t0
    print(f"{dt} {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}")


def _fixed_lag_child(n: int) -> None:
    """One ``JointGraphFixedLag().run`` (defaults, lag 2 s) and one dfjimu MEKF-acc (its defaults, lever arms
    estimated by it) on the same ``n``-sample recording: the two times (s) and the peak resident memory (MiB)."""
    import dfjimu

    from estimators import JointGraphFixedLag

    warm = raw_recording(500)
    JointGraphFixedLag().run(warm)  # load the compiled kernels from numba's cache first
    rec = raw_recording(n)
    t0 = time.perf_counter()
    JointGraphFixedLag().run(rec)
    dt = time.perf_counter() - t0
    mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    sig = [np.ascontiguousarray(a) for a in (warm.gyr1, warm.gyr2, warm.acc1, warm.acc2)]
    dfjimu.mekf_acc(*sig, None, None, RATE, q0)
    sig = [np.ascontiguousarray(a) for a in (rec.gyr1, rec.gyr2, rec.acc1, rec.acc2)]
    t0 = time.perf_counter()
    dfjimu.mekf_acc(*sig, None, None, RATE, q0)
    print(f"{dt} {mib} {time.perf_counter() - t0}")


#: stages of a run: (label, functions as (file suffix, function name)); cumulative times, so nested entries
#: (the heading smoother calls nothing below) are listed disjointly
STAGES = [
    ("vqf6d orientations (initial values)", [("imujoint/orientation.py", "orient")]),
    ("axis identification (estimators.axes)", [("estimators/axes.py", "estimate_hinge_axes")]),
    ("heading smoother (initial heading)", [("estimators/heading_smoother.py", "run")]),
    ("densities (residual scale and correlation)", [("factors/joint.py", "residual_density")]),
    ("preintegration", [("factors/imu.py", "preintegrate")]),
    ("gyroscope factors (kernel)", [("estimators/joint_graph_factors.py", "gyro_kernel")]),
    ("gravity factors (kernel)", [("estimators/joint_graph_factors.py", "gravity_kernel")]),
    ("hinge and joint-centre factors (kernel)", [("estimators/joint_graph_factors.py", "agreement_kernel")]),
    ("priors (rows through NormalEquations.add), batch wrappers", [("estimators/joint_graph_factors.py", "evaluate"),
                                                                   ("estimators/graph/normal_equations.py", "add")]),
    ("block solve (graph core)", [("estimators/graph/blocks.py", "block_solve")]),
    ("retract and model change", [("estimators/joint_graph_factors.py", "retract_rotations"),
                                  ("estimators/graph/blocks.py", "quadratic_form")]),
    ("marginals and the Estimate", [("estimators/joint_graph.py", "_estimate")]),
]


def profile(n: int) -> None:
    """Per-stage times of one run on ``n`` synthetic samples (printed)."""
    rec = raw_recording(n)
    pr = cProfile.Profile()
    t0 = time.perf_counter()
    pr.enable()
    est = JointGraphSmoother().run(rec)
    pr.disable()
    total = time.perf_counter() - t0
    stats = pstats.Stats(pr).stats  # (file, line, name) -> (cc, nc, tt, ct, callers)
    calls = {name: nc for (fname, _, name), (_, nc, _, _, _) in stats.items()
             if fname.endswith("estimators/joint_graph.py") and name in ("evaluate", "cost_only")}
    n_eval, n_cost = calls.get("evaluate", 0), calls.get("cost_only", 0)
    print(f"profile, N={n:,}: {total:.2f} s, {est.info['iterations']} iterations after the density rounds "
          f"({est.info['reason']}); {n_eval} graph evaluations, {n_eval - n_cost} with the normal equations, "
          f"{n_cost} cost only")
    print("| stage | s | share |\n|---|---|---|")
    rest = total
    for label, funcs in STAGES:
        t = 0.0
        for (fname, _, name), (_, _, tt, ct, _) in stats.items():
            if name in {f for suffix, f in funcs if fname.endswith(suffix)}:
                t += tt if name == "evaluate" else ct  # evaluate: own time (its kernels are listed apart)
        rest -= t
        print(f"| {label} | {t:.2f} | {100 * t / total:.0f} % |")
    print(f"| other (numpy glue, checks) | {rest:.2f} | {100 * rest / total:.0f} % |")


Row = tuple[str, int, float, float, float, float, float]


def rig(shared: str | None, repeat: int = 1, threads: int = 2) -> list[Row]:
    """(trial, N, graph s, dfjimu s, graph CPU s, dfjimu CPU s, axis identification CPU s) for each rig trial.

    Each estimator runs ``repeat`` times per trial, alternating, and the fastest run of each counts (wall and
    CPU separately). Also printed: the graph's set-up time (``info["init_time"]``: initial orientations, axis
    identification, heading smoother, densities) and the rest (solves, marginals); the axis identification
    alone, run again. CPU times (``time.process_time``, all threads of the process) do not grow with the load
    as wall times do; with ``OMP_NUM_THREADS=1`` dfjimu runs on one thread.
    """
    from estimators.axes import estimate_hinge_axes
    from eval.rig import dfjimu_angle, trial_paths
    from imujoint.io import load

    rows = []
    for p in trial_paths(shared):
        rec = load(p)
        tg = td = cg = cd = ca = ti = math.inf
        for _ in range(repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            est = JointGraphSmoother(threads=threads).run(rec)
            t, c = time.perf_counter() - t0, time.process_time() - c0
            if t < tg:
                tg, ti = t, est.info["init_time"]
            cg = min(cg, c)
            t0, c0 = time.perf_counter(), time.process_time()
            dfjimu_angle(rec, "map")
            td, cd = min(td, time.perf_counter() - t0), min(cd, time.process_time() - c0)
            c0 = time.process_time()
            estimate_hinge_axes(rec, "gyro")  # the axis identification alone (part of the set-up), timed apart
            ca = min(ca, time.process_time() - c0)
        rows.append((p.stem, rec.n, tg, td, cg, cd, ca))
        print(f"  {p.stem}: N={rec.n}, graph {rec.n / tg:,.0f} samples/s ({tg:.3f} s: set-up {ti:.3f} s, solves "
              f"{tg - ti:.3f} s, {est.info['iterations']} final iterations), dfjimu MAP-acc {rec.n / td:,.0f} "
              f"samples/s, ratio {td / tg:.1f}x; CPU: graph {cg:.3f} s (axis identification alone {ca:.3f} s), "
              f"dfjimu {cd:.3f} s, ratio {cd / cg:.1f}x", flush=True)
    return rows


def rig_table(rows: list[Row]) -> str:
    """Markdown table of :func:`rig`'s rows and their total."""
    out = ["| recording | graph (samples/s) | dfjimu MAP-acc (samples/s) | ratio | CPU ratio |",
           "|---|---|---|---|---|"]
    for name, n, tg, td, cg, cd, _ in rows:
        out.append(f"| {name} ({n:,} samples) | {n / tg:,.0f} | {n / td:,.0f} | {td / tg:.1f}x | {cd / cg:.1f}x |")
    n = sum(r[1] for r in rows)
    tg, td, cg, cd = (sum(r[j] for r in rows) for j in range(2, 6))
    out.append(f"| **all five** ({n:,}) | {n / tg:,.0f} | {n / td:,.0f} | **{td / tg:.1f}x** | {cd / cg:.1f}x |")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the 1-hour recording")
    ap.add_argument("--shared", default=None, help="shared directory (default: $IMUJOINT_SHARED or ../shared)")
    ap.add_argument("--profile", type=int, default=None, metavar="N",
                    help="only the per-stage profile of one run on N synthetic samples")
    ap.add_argument("--fixed-lag", action="store_true",
                    help="only JointGraphFixedLag on the synthetic recordings (10k, 100k and, without --quick, 1 h), "
                         "against dfjimu MEKF-acc (the online raw-IMU peer) on the same recordings")
    ap.add_argument("--threads", type=int, default=2, help="JointGraphSmoother threads (default 2, its default)")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each estimator per rig trial, the fastest counts")
    ap.add_argument("--out", default=None, help="markdown file whose part between <!-- bench-joint-graph:begin --> "
                    "and <!-- bench-joint-graph:end --> (with --threads 1: bench-joint-graph-one-core, "
                    "with --fixed-lag: bench-joint-graph-fixed-lag) receives the tables")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--child-fixed-lag", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        _memory_child(args.child, args.threads)
        return 0
    if args.child_fixed_lag is not None:
        _fixed_lag_child(args.child_fixed_lag)
        return 0
    if args.fixed_lag:
        print(f"load average {os.getloadavg()[0]:.2f}; JointGraphFixedLag (defaults) against dfjimu MEKF-acc, "
              "synthetic raw recordings at 100 Hz, each in a child process (time, peak memory):")
        load0 = os.getloadavg()[0]
        sizes = [10_000, 100_000] + ([] if args.quick else [360_000])
        times = []
        lines = ["| samples | JointGraphFixedLag | peak memory | dfjimu MEKF-acc | ratio |", "|---|---|---|---|---|"]
        for n in sizes:
            res = subprocess.run([sys.executable, __file__, "--child-fixed-lag", str(n)], capture_output=True,
                                 text=True, check=True)
            dt, mib, dd = (float(x) for x in res.stdout.split()[-3:])
            times.append(dt)
            print(f"  N={n:,} ({n / RATE / 60:.1f} min): {dt:.1f} s, {n / dt:,.0f} samples/s, peak {mib:,.0f} MiB; "
                  f"dfjimu MEKF-acc {n / dd:,.0f} samples/s, ratio {dd / dt:.3f}x", flush=True)
            lines.append(f"| {n:,}{' (1 h)' if n == 360_000 else ''} | {n / dt:,.0f} samples/s ({dt:.1f} s) | "
                         f"{mib:,.0f} MiB | {n / dd:,.0f} samples/s | {dd / dt:.3f}x |")
        growth = ""
        if len(times) > 1:
            growth = f"time ~ N^{np.polyfit(np.log(sizes), np.log(times), 1)[0]:.2f}"
            print(f"  growth: {growth}")
        load1 = os.getloadavg()[0]
        print(f"load average {load1:.2f}")
        if args.out:
            from imujoint.io import replace_marked

            cmd = " ".join(["python benchmarks/bench_joint_graph.py"] + (argv if argv is not None else sys.argv[1:]))
            text = (f"Measured {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by `{cmd}`, load average "
                    f"{load0:.2f} before, {load1:.2f} after; synthetic raw recordings at 100 Hz, each in a child "
                    "process, against dfjimu MEKF-acc on the same recordings.\n\n" + "\n".join(lines) + "\n"
                    + (f"\nGrowth: {growth}.\n" if growth else ""))
            replace_marked(args.out, "<!-- bench-joint-graph-fixed-lag:begin -->",
                           "<!-- bench-joint-graph-fixed-lag:end -->", text)
        return 0
    if args.profile is not None:
        JointGraphSmoother().run(raw_recording(500))  # compile the kernels first
        profile(args.profile)
        return 0
    JointGraphSmoother().run(raw_recording(500))  # compile the kernels first
    print(f"load average {os.getloadavg()[0]:.2f}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}")
    if args.repeat < 1:
        print(f"error: expected --repeat >= 1, got {args.repeat}", file=sys.stderr)
        return 2
    load0 = os.getloadavg()[0]
    print("rig trials (raw signals; vqf6d initial orientations included in the time):")
    rows = rig(args.shared, args.repeat, args.threads)
    if rows:
        n = sum(r[1] for r in rows)
        tg, td, cg, cd, ca = (sum(r[j] for r in rows) for j in range(2, 7))
        print(f"  all five: graph {n / tg:,.0f} samples/s, dfjimu MAP-acc {n / td:,.0f} samples/s, "
              f"ratio {td / tg:.1f}x; CPU: graph {n / cg:,.0f} samples/s, dfjimu {n / cd:,.0f} samples/s, "
              f"ratio {cd / cg:.1f}x; the graph without the axis identification {n / (cg - ca):,.0f} samples/s "
              f"CPU, ratio {cd / (cg - ca):.1f}x")
    sizes = [10_000, 100_000] + ([] if args.quick else [360_000])
    print("synthetic raw recordings, 100 Hz (each in a child process: time, peak memory):")
    times = []
    synth = ["| synthetic recording | time (s) | samples/s | peak MiB |", "|---|---|---|---|"]
    for n in sizes:
        res = subprocess.run([sys.executable, __file__, "--child", str(n), "--threads", str(args.threads)],
                             capture_output=True, text=True, check=True)
        dt, mib = (float(x) for x in res.stdout.split()[-2:])
        times.append(dt)
        print(f"  N={n:,} ({n / RATE / 60:.1f} min): {dt:.1f} s, {n / dt:,.0f} samples/s, peak {mib:,.0f} MiB",
              flush=True)
        synth.append(f"| {n:,} samples ({n / RATE / 60:.1f} min at 100 Hz) | {dt:.1f} | {n / dt:,.0f} | {mib:,.0f} |")
    growth = ""
    if len(times) > 1:
        k = np.polyfit(np.log(sizes), np.log(times), 1)[0]
        growth = f"time ~ N^{k:.2f}"
        print(f"  growth: {growth}")
    load1 = os.getloadavg()[0]
    print(f"load average {load1:.2f}")
    if args.out and rows:
        from imujoint.io import replace_marked

        cmd = " ".join(["python benchmarks/bench_joint_graph.py"] + (argv if argv is not None else sys.argv[1:]))
        omp = os.environ.get("OMP_NUM_THREADS")
        mark = "bench-joint-graph" + ("-one-core" if args.threads == 1 else "")
        text = (f"Measured {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by `{cmd}`"
                + (f" with `OMP_NUM_THREADS={omp}`" if omp else "")
                + (" (package defaults: dfjimu on its OpenMP threads, the graph with `threads=2`)" if args.threads == 2
                   and not omp else f" (the graph with `threads={args.threads}`)")
                + f", load average {load0:.2f} before, {load1:.2f} after; fastest of {args.repeat} runs per trial and "
                "estimator; vqf6d initial orientations included in the graph's time. CPU ratio: process CPU time "
                "(all threads).\n\n" + rig_table(rows) + "\n" + "\n".join(synth) + "\n"
                + (f"\nGrowth: {growth}.\n" if growth else ""))
        replace_marked(args.out, f"<!-- {mark}:begin -->", f"<!-- {mark}:end -->", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
