"""Every orientation-based estimator at 10 k, 100 k and 360 k samples (1 h at 100 Hz) against qmt, in one run.

Run: ``python benchmarks/bench_all.py [--quick] [--out docs/benchmarks.md] [--plot docs/img/bench_cost_vs_n.png]
[--readme README.md]``.

For each registered estimator (the registry's names; slow references left out) and each size, on the
synthetic hinge recording of :mod:`synthetic` (orientations and gyroscopes, 100 Hz):

- throughput (samples/s, best of ``--repeat`` runs of a fresh estimator, one core, one BLAS thread);
- the ratio to ``qmt.headingCorrection`` (constraint ``1d_corr``) on the same recording in the same run;
- peak memory at the largest size, measured by :func:`bench_memory.measure` (a child process's peak resident
  set while the estimator runs once, over its resident set just before);
- linearity: time per sample at the largest size over that at 100 k samples.

With ``--readme`` the table between the README's ``<!-- bench_all -->`` markers is replaced, so the README
quotes exactly the figures of the last run and nowhere else by hand; ``--out`` likewise replaces only the
marked table of a file that has the markers (other sections of it stay).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_memory  # noqa: E402
from synthetic import best_time, hinge_recording  # noqa: E402

from estimators.registry import METHODS, REFERENCE_ONLY, make  # noqa: E402
from imujoint.io import atomic_write_text, replace_marked  # noqa: E402

RATE = 100.0
MARK_BEGIN, MARK_END = "<!-- bench_all -->", "<!-- /bench_all -->"


def orientation_methods() -> list[str]:
    """Registered estimators that run on orientations (+ gyroscopes): those whose declared ``inputs`` (default
    the orientations) the synthetic recording has; slow references excluded."""
    rec = hinge_recording(2, rate=RATE, seed=1)
    out = []
    for name in METHODS:
        if name in REFERENCE_ONLY:
            continue
        missing = [f for f in getattr(make(name).inner, "inputs", ("quat1", "quat2")) if getattr(rec, f) is None]
        if missing:
            print(f"  {name}: left out (needs {', '.join(missing)})", file=sys.stderr)
            continue
        out.append(name)
    return out


def peak_memory_mib(name: str, rec) -> float:
    """Peak memory (MiB) of one run of ``name`` on ``rec``, measured as :mod:`bench_memory` does (child process)."""
    import tempfile

    import imujoint

    with tempfile.TemporaryDirectory() as d:
        path = str(Path(d) / "rec.npz")
        imujoint.io.save(path, rec.replace(truth=None))
        return bench_memory.measure(name, path)["peak"] / 2**20


CLOCKS = {"wall": time.perf_counter, "thread": time.thread_time}


def qmt_time(rec, repeat: int, clock=time.perf_counter) -> float:
    import qmt

    return best_time(lambda: qmt.headingCorrection(rec.gyr1, rec.gyr2, rec.quat1, rec.quat2, rec.t, rec.axis1, None,
                                                   estSettings={"constraint": "1d_corr"}), repeat, clock)


def table(rows: list[dict], sizes: list[int]) -> str:
    mid = sizes[-2]
    head = ["estimator"] + [f"{n:,} samples/s (x qmt)" for n in sizes] + \
           [f"peak MiB at {sizes[-1]:,}", f"time/sample {sizes[-1]:,} vs {mid:,}"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["name"]]
        for n in sizes:
            sps = n / r["time"][n]
            ratio = f" ({sps / r['qmt_sps'][n]:.1f}x)" if r["qmt_sps"].get(n) else ""
            cells.append(f"{sps:,.0f}{ratio}")
        cells.append(f"{r['mem'][sizes[-1]]:.0f}")
        lin = (r["time"][sizes[-1]] / sizes[-1]) / (r["time"][mid] / mid)
        cells.append(f"{lin:.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="sizes 2 k, 10 k, 36 k (a smoke run)")
    ap.add_argument("--sizes", default=None, help="comma-separated sizes, smallest first (at least 2)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--methods", default=None, help="comma-separated registry names (default: all)")
    ap.add_argument("--out", type=Path, default=None, help="write the results as Markdown")
    ap.add_argument("--plot", type=Path, default=None, help="write the cost-vs-N figure (PNG)")
    ap.add_argument("--readme", type=Path, default=None, help="replace the table between the bench_all markers")
    ap.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                    help="wall clock (default) or this thread's processor time (steadier on a shared machine)")
    a = ap.parse_args(argv)
    clock = CLOCKS[a.clock]
    sizes = [2_000, 10_000, 36_000] if a.quick else [10_000, 100_000, 360_000]
    if a.sizes:
        sizes = [int(x) for x in a.sizes.split(",")]
        if len(sizes) < 2 or sorted(sizes) != sizes or sizes[0] < 500:
            raise SystemExit(f"--sizes: expected at least two increasing sizes >= 500, got {a.sizes}")
    names = a.methods.split(",") if a.methods else orientation_methods()
    recs = {n: hinge_recording(n, rate=RATE, seed=1) for n in sizes}
    started = time.strftime("%Y-%m-%d")
    qmt_sps: dict[int, float] = {}
    try:
        for n in sizes:
            qmt_sps[n] = n / qmt_time(recs[n], 1 if n > 50_000 else 2, clock)
            print(f"qmt.headingCorrection N={n}: {qmt_sps[n]:,.0f} samples/s", flush=True)
    except ImportError:
        print("qmt not installed (pip install -e '.[bench]'): no ratios", file=sys.stderr)
    rows = []
    for name in names:
        make(name).run(recs[sizes[0]].slice(0, 500))  # compile / load kernels
        r = {"name": name, "time": {}, "mem": {}, "qmt_sps": qmt_sps}
        for n in sizes:
            rep = a.repeat if n <= 100_000 else max(1, a.repeat - 1)
            r["time"][n] = best_time(lambda rr=recs[n], nm=name: make(nm).run(rr), rep, clock)
            mem = ""
            if n == sizes[-1]:
                r["mem"][n] = peak_memory_mib(name, recs[n])
                mem = f", peak +{r['mem'][n]:.0f} MiB"
            ratio = f" = {n / r['time'][n] / qmt_sps[n]:.1f}x qmt" if n in qmt_sps else ""
            print(f"{name:>14s} N={n:>7d}: {n / r['time'][n]:>12,.0f} samples/s{ratio}{mem}", flush=True)
        rows.append(r)
    tab = table(rows, sizes)
    print("\n" + tab)
    text = (f"Measured {started} by `python benchmarks/bench_all.py"
            f"{' --quick' if a.quick else ''}{' --clock thread' if a.clock == 'thread' else ''}` on one core"
            f"{' (processor time of the running thread)' if a.clock == 'thread' else ''}, synthetic 100 Hz hinge "
            f"recordings "
            f"(benchmarks/synthetic.py); qmt = `qmt.headingCorrection` (`1d_corr`) on the same recording in the "
            f"same run. Peak MiB: peak resident memory of a child process while the estimator runs, over its "
            f"resident memory just before (the recording already in memory). "
            f"Last column: time per sample at {sizes[-1]:,} over that at {sizes[-2]:,} samples (1.00 = linear).\n\n"
            + tab + "\n")
    if a.out:  # the marked table only: other sections of the file stay; a file without the markers is new
        a.out.parent.mkdir(parents=True, exist_ok=True)
        old = a.out.read_text() if a.out.exists() else ""
        if MARK_BEGIN not in old or MARK_END not in old:
            atomic_write_text(a.out, "# Speed and memory of every estimator\n\n" + MARK_BEGIN + "\n" + MARK_END + "\n")
        replace_marked(a.out, MARK_BEGIN, MARK_END, text)
    if a.readme:
        replace_marked(a.readme, MARK_BEGIN, MARK_END, text)  # InputError naming the markers without them
    if a.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.5, 4.2))
        for r in rows:
            ax.loglog(sizes, [r["time"][n] / n * 1e6 for n in sizes], "o-", label=r["name"])
        if qmt_sps:
            ax.loglog(sizes, [1e6 / qmt_sps[n] for n in sizes], "k--", label="qmt.headingCorrection")
        ax.set_xlabel("samples N (100 Hz)")
        ax.set_ylabel("time per sample (us)")
        ax.set_title("Cost per sample vs recording length (flat = linear in N)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, ncol=2)
        fig.tight_layout()
        a.plot.parent.mkdir(parents=True, exist_ok=True)
        tmp = a.plot.with_name(a.plot.stem + ".tmp.png")
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, a.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
