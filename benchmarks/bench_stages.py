"""Where the time of the batch estimators goes: per-stage time of one run, optionally against another checkout.

Run: ``python benchmarks/bench_stages.py [--sizes 100000,360000] [--base-tree DIR] [--out docs/benchmarks.md]``.

For ``smoother`` (HeadingSmoother), ``smoother_rel`` (RelativeSmoother) and ``filter`` (HeadingFilter) on the
synthetic recording of :mod:`synthetic`, each stage's thread time (ns per sample, the best of three runs of a
fresh estimator; thread time, so that other processes on a shared machine count less) by wrapping the named
functions: input checks (:func:`imujoint.plausibility.check_plausibility` and ``observability``), the
orientation preparation (hinge projections, gyroscope odometry, the initial filter run), factor rows and
their accumulation (separate, or fused in one compiled pass), the block solve, the marginals, the rest of
the Gauss-Newton loop (candidate states, cost bookkeeping, convergence tests: ``optimize`` minus what it
calls), and everything else (output assembly: angles, corrected orientations, info). ``--base-tree DIR``
profiles a second checkout of the package the same way, on the same recording (e.g. an export of an
earlier commit: ``git archive COMMIT | tar -x -C DIR``). With ``--out`` the table replaces the section
between the ``<!-- bench_stages -->`` markers of that file (appended if there is none).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
HERE = Path(__file__).resolve().parent
MARK_BEGIN, MARK_END = "<!-- bench_stages -->", "<!-- /bench_stages -->"

#: stage -> the functions (module.name or module::Class.method) whose time it is; absent ones are skipped
STAGES: dict[str, list[str]] = {
    "input checks": ["imujoint.plausibility::check_plausibility", "imujoint.plausibility::observability"],
    "orientation prep": ["estimators.graph.heading::graph_inputs", "estimators.graph.heading::initial_delta",
                         "estimators.graph.heading::raw_delta_first"],
    "factor rows": ["estimators.graph.heading::chain_rows", "factors.tilt::tilt_rows"],
    "accumulation": ["estimators.graph.blocks::accumulate"],
    "rows + accumulation, fused": ["estimators.graph.heading::heading_normal_equations",
                                   "estimators.graph.relative::tilt_normal_equations"],
    "block solve": ["estimators.graph.normal_equations::NormalEquations.solve"],
    "marginals": ["estimators.graph.normal_equations::NormalEquations.marginals",
                  "estimators.graph.normal_equations::NormalEquations.marginal_variances"],
    "axis identification": ["estimators.axes::hinge_axes"],
    "filter kernel": ["estimators.heading_filter::HeadingFilter._process"],
}
_LOOP = ["estimators.graph.optimize::optimize"]
_NESTED = "(of the prep: the filter kernel)"
METHODS = ("smoother", "smoother_rel", "filter")


def _child(n: int, method: str) -> dict:
    """Profile ``method`` at ``n`` samples in this process (the package on ``sys.path``); ns per sample."""
    import importlib

    sys.path.insert(0, str(HERE))
    from synthetic import hinge_recording

    from estimators.registry import make

    acc: dict[str, float] = {}
    depth = [0]  # inside optimize: the calls' time is also booked as the loop's inner work

    def wrap(f, key):
        loop = key in _LOOP

        def w(*a, **k):
            inside = depth[0] > 0
            depth[0] += loop
            t0 = time.thread_time()
            try:
                return f(*a, **k)
            finally:
                dt = time.thread_time() - t0
                depth[0] -= loop
                acc[key] = acc.get(key, 0.0) + dt
                if inside:
                    acc["in loop"] = acc.get("in loop", 0.0) + dt
        return w

    rec = hinge_recording(n, rate=100.0, seed=1)
    make(method).run(rec.slice(0, 500))  # compile / load kernels before wrapping
    for key in [p for ps in STAGES.values() for p in ps] + _LOOP:
        mod, name = key.split("::")
        try:
            m = importlib.import_module(mod)
        except ImportError:
            continue
        if "." in name:
            cls, meth = name.split(".")
            C = getattr(m, cls, None)
            if C is not None and hasattr(C, meth):
                setattr(C, meth, wrap(getattr(C, meth), key))
            continue
        f = getattr(m, name, None)
        if f is None:
            continue
        w = wrap(f, key)
        for mm in list(sys.modules.values()):  # every module that imported the function by name
            try:
                if getattr(mm, name, None) is f:
                    setattr(mm, name, w)
            except Exception:  # noqa: BLE001 - modules that refuse attribute access
                pass
    best: tuple[float, dict, int] | None = None
    for _ in range(3):
        acc.clear()
        t0 = time.thread_time()
        est = make(method).run(rec)
        total = time.thread_time() - t0
        if best is None or total < best[0]:
            it = est.info.get("iterations", est.info.get("heading_estimate").info["iterations"]
                              if "heading_estimate" in est.info else 0)
            best = (total, dict(acc), int(it or 0))
    total, a, iterations = best
    out = {s: sum(a.get(p, 0.0) for p in ps) for s, ps in STAGES.items()}
    nested = {}
    if method != "filter":  # the smoothers' filter run is part of their orientation prep
        nested[_NESTED] = out.pop("filter kernel")
    loop = sum(a.get(p, 0.0) for p in _LOOP)
    out["Gauss-Newton loop, the rest"] = max(loop - a.get("in loop", 0.0), 0.0)
    out["output assembly and the rest"] = max(total - sum(out.values()), 0.0)
    out.update(nested)
    ns = {k: v * 1e9 / n for k, v in out.items()}
    ns["total"] = total * 1e9 / n
    ns["iterations"] = iterations
    return ns


def profile(tree: Path, n: int, method: str) -> dict:
    """:func:`_child` in a fresh interpreter with ``tree`` first on the path."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    r = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", str(n), method], env=env,
                       cwd=str(tree), capture_output=True, text=True, check=False)
    if r.returncode:
        raise RuntimeError(f"{tree}: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def table(results: dict, labels: list[str]) -> str:
    lines = []
    for (method, n), per in results.items():
        head = ["stage"] + [f"{lab}: ns/sample (share)" for lab in labels]
        lines += [f"**{method}**, {n:,} samples, Gauss-Newton iterations: "
                  + ", ".join(f"{lab} {per[lab]['iterations']}" for lab in labels), "",
                  "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for s in list(STAGES) + ["Gauss-Newton loop, the rest", "output assembly and the rest", _NESTED, "total"]:
            cells = [per[lab].get(s, 0.0) for lab in labels]
            if not any(cells):
                continue
            row = [s] + [f"{c:,.0f} ({100 * c / per[lab]['total']:.0f} %)" if s != "total" else f"**{c:,.0f}**"
                         for c, lab in zip(cells, labels)]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--child", nargs=2, metavar=("N", "METHOD"), help=argparse.SUPPRESS)
    ap.add_argument("--sizes", default="100000,360000", help="comma-separated sizes (default 100000,360000)")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--base-tree", type=Path, default=None, help="a second checkout to profile the same way")
    ap.add_argument("--out", type=Path, default=None, help="replace the bench_stages section of this file")
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(_child(int(a.child[0]), a.child[1])))
        return 0
    trees = {"now": HERE.parent}
    if a.base_tree:
        trees = {"before": a.base_tree.resolve(), **trees}
    results: dict = {}
    for method in a.methods.split(","):
        for n in (int(x) for x in a.sizes.split(",")):
            results[(method, n)] = {lab: profile(tree, n, method) for lab, tree in trees.items()}
            print(f"{method} N={n}: " + ", ".join(f"{lab} {r['total']:,.0f} ns/sample"
                                                 for lab, r in results[(method, n)].items()), flush=True)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cmd = "python benchmarks/bench_stages.py" + (f" --sizes {a.sizes}" if a.sizes != "100000,360000" else "") + \
          (f" --methods {a.methods}" if a.methods != ",".join(METHODS) else "") + \
          (" --base-tree DIR" if a.base_tree else "")
    text = (f"Measured {time.strftime('%Y-%m-%d')} by `{cmd}` (thread time, best of 3 runs of a fresh "
            f"estimator, one core; load average {load:.1f} on the machine's {os.cpu_count()} cores while it ran)."
            + (" `before`: the checkout in DIR." if a.base_tree else "") + "\n\n" + table(results, list(trees)))
    print("\n" + text)
    if a.out:  # the marked block replaced, or appended to a file without it
        from imujoint.io import atomic_write_text, replace_marked

        src = a.out.read_text() if a.out.exists() else ""
        if MARK_BEGIN not in src or MARK_END not in src:
            atomic_write_text(a.out, src.rstrip("\n") + "\n\n" + MARK_BEGIN + "\n" + MARK_END + "\n")
        replace_marked(a.out, MARK_BEGIN, MARK_END, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
