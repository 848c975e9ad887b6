"""Sensor dropouts and the offline orientation stage: vqf's offline variant against the online one.

vqf's offline variant (``vqf.offlineVQF``) needs a contiguous record, so :func:`imujoint.orientation.fuse`
fuses each dropout-free run on its own; the question is what heading each run after a dropout gets. This
module scores, in simulation, the batch smoothers on recordings with dropouts of the raw signals with

- the online fusion (``vqf6d`` / ``vqf9d``, state held across the gap),
- the offline fusion with the heading carried across each dropout (``dropout_heading="carry"``),
- the offline fusion with each run's own heading (``dropout_heading="restart"``),

and, for reference, the offline and online fusion of the same recording without dropouts.

Run ``python -m eval.orientation_dropouts [--seeds 4] [--out docs/orientation_dropouts.md]
[--plot docs/img/orientation_dropouts.png]``.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from imujoint.io import atomic_write_text

__all__ = ["CASES", "FAMILIES", "dropout", "orient_variant", "score_case", "dropout_table", "format_dropout_table",
           "plot_case", "main"]

_RAW = ("gyr1", "gyr2", "acc1", "acc2", "mag1", "mag2")
_S1 = ("gyr1", "acc1", "mag1")
_S2 = ("gyr2", "acc2", "mag2")

#: Dropout cases: name -> (raw fields set to NaN, list of (start, stop) samples at 100 Hz). The first two are the
#: dropout cases of the tests (tests/test_dropout_bridging.py: 4 s of everything; tests/test_orientation.py: 0.5 s
#: of one gyroscope).
CASES: dict[str, tuple[tuple[str, ...], tuple[tuple[int, int], ...]]] = {
    "both sensors, 4 s": (_RAW, ((900, 1300),)),
    "gyroscope 1, 0.5 s": (("gyr1",), ((1000, 1050),)),
    "sensor 2, 2 x 1 s": (_S2, ((500, 600), (1500, 1600))),
    "sensor 1, 3 x 0.2 s": (_S1, ((400, 420), (1000, 1020), (1700, 1720))),
}
#: Simulation families: name -> keyword arguments of :func:`sim.simulate`.
FAMILIES: dict[str, dict[str, Any]] = {
    "finger, homogeneous": dict(scenario="finger", disturbance=None),
    "finger, recorded disturbance": dict(scenario="finger", disturbance="recorded"),
    "knee, dipoles": dict(scenario="knee", disturbance="dipoles"),
}
VARIANTS = ("online", "carry", "restart")


def dropout(rec, fields: Sequence[str], spans: Sequence[tuple[int, int]]):
    """``rec`` with ``fields`` NaN over the sample spans ``[start, stop)``."""
    kw = {}
    for f in fields:
        a = np.array(getattr(rec, f), dtype=float)
        for a0, b0 in spans:
            a[a0:b0] = np.nan
        kw[f] = a
    return rec.replace(**kw)


def orient_variant(rec, dim: str, variant: str):
    """``rec`` with orientations of vqf ``dim`` ("6d", "9d"): ``variant`` "online", or offline with
    ``dropout_heading`` = ``variant``."""
    from imujoint.orientation import fuse, uniform_sample_time

    ts = uniform_sample_time(rec.t)
    q = []
    for i in (1, 2):
        mag = getattr(rec, f"mag{i}") if dim == "9d" else None
        kw = {} if variant == "online" else dict(offline=True, dropout_heading=variant)
        q.append(fuse(getattr(rec, f"gyr{i}"), getattr(rec, f"acc{i}"), mag, ts, return_bias=True, **kw))
    return rec.replace(quat1=q[0][0], quat2=q[1][0], bias1=q[0][1], bias2=q[1][1])


def score_case(family: str, seed: int, case: str, methods: Sequence[str] = ("smoother", "smoother_rel")
               ) -> list[dict[str, Any]]:
    """Hinge-angle RMSE (deg, against the simulation's truth, dropout rows excluded) of ``methods`` for every
    fusion variant, 6D and 9D, with and without the dropouts of ``case``; one row per (method, dim)."""
    import sim
    from estimators.registry import make
    from eval.metrics import rmse_deg

    full = sim.simulate(orientation=None, seed=seed, **FAMILIES[family])
    fields, spans = CASES[case]
    rec = dropout(full, fields, spans)
    rows = []
    for dim in ("6d", "9d"):
        oriented = {v: orient_variant(rec, dim, v) for v in VARIANTS}
        clean = {v: orient_variant(full, dim, v) for v in ("online", "carry")}
        for m in methods:
            row = {"family": family, "seed": seed, "case": case, "dim": dim, "method": m}
            for v, r in oriented.items():
                row[v] = rmse_deg(make(m).run(r).angle, full.truth.angle)
            for v, r in clean.items():
                row[f"{v}_no_dropout"] = rmse_deg(make(m).run(r).angle, full.truth.angle)
            rows.append(row)
    return rows


def dropout_table(seeds: int = 4, progress: bool = True) -> list[dict[str, Any]]:
    """:func:`score_case` rows for every family, seed ``0..seeds-1`` and case."""
    from tqdm import tqdm

    jobs = [(f, s, c) for f in FAMILIES for s in range(seeds) for c in CASES]
    return [r for f, s, c in tqdm(jobs, disable=not progress, desc="dropout cases") for r in score_case(f, s, c)]


def format_dropout_table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown: per case, fusion and method, the mean RMSE (deg) of each variant over families and seeds, the
    worst loss of the offline fusion against the online one, and on how many runs it lost more than 0.02 deg."""
    lines = ["| case | fusion | method | online | offline, heading carried | offline, heading restarted | "
             "no dropouts: online / offline | worst (offline - online), carried / restarted | "
             "runs losing > 0.02 deg, carried / restarted |", "|---|---|---|---|---|---|---|---|---|"]
    keys = sorted({(r["case"], r["dim"], r["method"]) for r in rows}, key=lambda k: (list(CASES).index(k[0]), k[1:]))
    for case, dim, m in keys:
        g = [r for r in rows if (r["case"], r["dim"], r["method"]) == (case, dim, m)]
        mean = {k: float(np.mean([r[k] for r in g])) for k in (*VARIANTS, "online_no_dropout", "carry_no_dropout")}
        worst = {v: max(r[v] - r["online"] for r in g) for v in ("carry", "restart")}
        lose = {v: sum(r[v] - r["online"] > 0.02 for r in g) for v in ("carry", "restart")}
        default = "carry"
        cells = {v: f"{mean[v]:.2f}" for v in VARIANTS}
        cells[default] = f"**{cells[default]}**"
        lines.append(f"| {case} | {dim.upper()} | {m} | {cells['online']} | {cells['carry']} | {cells['restart']} | "
                     f"{mean['online_no_dropout']:.2f} / {mean['carry_no_dropout']:.2f} | "
                     f"{worst['carry']:+.2f} / {worst['restart']:+.2f} | {lose['carry']} / {lose['restart']} of "
                     f"{len(g)} |")
    n = len({(r["family"], r["seed"]) for r in rows})
    lines.append(f"\nMeans over {n} runs ({len(FAMILIES)} simulation families x {n // len(FAMILIES)} seeds: "
                 f"{', '.join(FAMILIES)}); hinge-angle RMSE, deg, against the truth, dropout rows excluded. Bold: "
                 "the default of `imujoint.orient` (carried).")
    return "\n".join(lines) + "\n"


def plot_case(path: str | Path, family: str = "finger, homogeneous", seed: int = 1,
              case: str = "sensor 2, 2 x 1 s", method: str = "smoother") -> Path:
    """PNG of one run: the hinge-angle error (deg) over time of ``method`` on the online fusion and on the offline
    fusion with the heading carried and restarted (6D), the dropouts shaded; its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import sim
    from estimators.registry import make
    from eval.metrics import angle_error
    from eval.plots import save_figure

    full = sim.simulate(orientation=None, seed=seed, **FAMILIES[family])
    fields, spans = CASES[case]
    rec = dropout(full, fields, spans)
    fig, ax = plt.subplots(figsize=(9, 3.5), layout="constrained")
    for v, label in (("online", "online vqf6d"), ("carry", "offline, heading carried (default)"),
                     ("restart", "offline, heading restarted per run")):
        err = np.degrees(angle_error(make(method).run(orient_variant(rec, "6d", v)).angle, full.truth.angle))
        ax.plot(full.t, err, lw=1, label=label)
    for a, b in spans:
        ax.axvspan(full.t[a], full.t[b - 1], color="0.85", lw=0)
    ax.set(xlabel="time (s)", ylabel="hinge-angle error (deg)",
           title=f"{method}, {case} (shaded), {family}, seed {seed}")
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: print the table; with ``--out`` also write it into a markdown file."""
    ap = argparse.ArgumentParser(prog="python -m eval.orientation_dropouts", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4, help="seeds per simulation family (default 4)")
    ap.add_argument("--out", default=None, help="markdown file to write (e.g. docs/orientation_dropouts.md)")
    ap.add_argument("--plot", default=None, help="PNG of one run to write (e.g. docs/img/orientation_dropouts.png)")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        print(f"error: --seeds: expected at least 1, got {args.seeds}", file=sys.stderr)
        return 2
    table = format_dropout_table(dropout_table(args.seeds))
    print(table)
    img = ""
    if args.plot:
        png = plot_case(args.plot)
        print(f"wrote {png}", file=sys.stderr)
        if args.out:
            rel = os.path.relpath(png, Path(args.out).resolve().parent)
            img = f"![hinge-angle error across two dropouts of sensor 2]({rel})\n\n"
    if args.out:
        cmd = "python -m eval.orientation_dropouts" + (f" --seeds {args.seeds}" if args.seeds != 4 else "") + \
            f" --out {args.out}" + (f" --plot {args.plot}" if args.plot else "")
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, _DOC.format(command=cmd) + img + table)
        print(f"wrote {out}", file=sys.stderr)
    return 0


_DOC = """# Dropouts and the offline orientation stage

Generated by `{command}`; do not edit by hand.

vqf's offline variant (`vqf.offlineVQF`, what `--orientation auto` picks for the batch
smoothers) needs a contiguous record, so `imujoint.orientation.fuse` fuses each
dropout-free run of rows on its own. Without the gyroscope in the gap nothing tells how
the sensor turned about the vertical there, and vqf starts each run with a heading of its
own: in 6D the sensor's yaw taken as zero, an arbitrary angle; in 9D the magnetometer's
heading, which a disturbed field at the start of a short run spoils (no field reference
learnt yet). The heading offset between the two sensors then jumps by that arbitrary angle,
far more than the smoothers' drift model lets it move over a short gap (`q_delta_gap`).

The default, `dropout_heading="carry"` (`imujoint.orientation.carry_heading`): each run
after the first is turned about the vertical so that the heading is held across the gap,
as the online filter holds it (its state carried unchanged): the orientation before the
run's first gyroscope step (sample k covers the interval ending at k) gets the last
heading before the gap. One rotation per run: the run's inclination and its heading
changes within the run stay vqf's offline ones. The remaining jump of the heading offset
is the true relative heading change during the gap, which is what the smoothers' gap
model describes; no parameter is involved.

Alternatives measured on the same 12 runs per case (HeadingSmoother / RelativeSmoother,
in exploration): aligning each run to the online fusion's heading across the gap
(the mean heading difference online - offline over 0.5 s on each side made continuous)
gives the same in 6D to 0.003 deg, except 0.02-0.04 deg better with one sensor missing
twice for 1 s, and in 9D is up to 0.98 deg worse on single runs (the online fusion needs
seconds after a gap to reconverge, its inclination frozen during the gap), at the cost of
a window length and a second fusion pass; holding the heading without the first
gyroscope step was 0.01-0.05 deg worse on every case; filling the gap so as to run one
offline filter over the whole record would feed invented samples to vqf's rest and bias
estimation.

Cases: the two dropout cases of the tests (4 s of every signal of both sensors,
tests/test_dropout_bridging.py; 0.5 s of one gyroscope, tests/test_orientation.py) and two
of a single sensor with several gaps, on three simulation families; estimators:
`HeadingSmoother`, `RelativeSmoother` with their defaults. Requirement: with dropouts, the
offline fusion loses at most 0.02 deg against the online one. Carried, it never loses on
any run (worst column below; tests/test_orientation.py asserts it on the test cases).
Restarted, it does better on the two cases of the tests in 6D (there the restarted headings
happen to suit each other), but loses against the online fusion on many runs of the other
cases, by up to tens of degrees in 9D with a disturbed field. The online fusion scores far
worse than either right after a gap: it resumes with the inclination it had before the gap.

"""

if __name__ == "__main__":
    raise SystemExit(main())
