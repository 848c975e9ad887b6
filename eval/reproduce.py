"""Reproduction of the paper's study: Table I, Fig. 6, Fig. 7, finger vs knee scale.

Table I, Fig. 7 and the knee comparison are the study files shipped in
``eval/studies/`` (``table1.toml``, ``fig7.toml``, ``knee.toml``); each function here
runs its study (seeded: run ``k`` uses seed ``k``) into the resumable results store
``out/NAME.parquet`` (:mod:`eval.store`), writes a markdown table and a CSV (and a PNG
where there is a figure) beside it and returns the markdown. The command line calls
them as ``imujoint reproduce NAME``; an interrupted reproduction resumes where it stopped.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from imujoint.checks import is_integer
from imujoint.io import atomic_write, atomic_write_text

from .plots import save_figure
from .runner import run_stored
from .store import ResultStore
from .study import ORACLE, summarize
from .studyfile import builtin_study

__all__ = ["table1", "fig6", "fig7", "fig7_outputs", "knee", "horizontal", "PAPER", "default_methods"]

#: The paper's figures (deg): Table I and the sensitivity results.
PAPER = {
    ("homogeneous", "none"): "about 1",
    ("homogeneous", "filter"): "about 1 (marginally more)",
    ("disturbed", "none"): "26.0",
    ("disturbed", "filter"): "2.6",
    "es5": "4.5",
    "ej5": "3.8",
    "knee": "2.9",
}

_FIELDS = {"homogeneous": None, "disturbed": "recorded", "dipoles": "dipoles"}
_LABEL = {"none": "correction off", "filter": "paper filter", "mhe": "fixed-lag 1 s", "smoother": "batch smoother",
          "mhe_ori": "fixed-lag 1 s, orientations only", "smoother_ori": "batch, orientations only",
          "smoother_rel": "batch, heading + relative tilt", ORACLE: "oracle (true delta)"}


def default_methods() -> tuple[str, ...]:
    """Every registered estimator but the slow references, then the oracle."""
    from estimators.registry import METHODS, REFERENCE_ONLY

    return (*(m for m in METHODS if m not in REFERENCE_ONLY), ORACLE)


def _prepare(who: str, out: str | Path, methods: Sequence[str] | None, runs: int | None = None,
             drop: Sequence[str] = ()) -> tuple[Path, tuple[str, ...]]:
    """The output folder (created now, before any run) and the checked method names of a reproduction."""
    from estimators.registry import METHODS

    if runs is not None and (not is_integer(runs) or runs < 1):
        raise ValueError(f"{who}: expected runs as an integer >= 1, got {runs!r}")
    names = tuple(methods) if methods else default_methods()
    valid = (*METHODS, ORACLE)
    bad = [m for m in names if m not in valid]
    if bad:
        raise ValueError(f'{who}: invalid method "{bad[0]}" (valid: {", ".join(valid)})')
    kept = tuple(m for m in names if m not in drop)
    if not kept:
        raise ValueError(f"{who}: expected at least one method other than {', '.join(drop)}, got {list(names)}")
    outd = Path(out)
    try:
        outd.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OSError(f"{who}: cannot create the output folder {outd}: {e.strerror or e}") from e
    return outd, kept


def _write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """Rows as CSV: every scalar column but wall times (the per-bin lists and the bookkeeping stay in the store)."""
    skip = ("key", "code", "study", "run_index", "method_index", "params_json", "method_s", "run_s")
    rows = [{k: v for k, v in r.items() if not isinstance(v, list) and k not in skip} for r in rows]
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with atomic_write(path, newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def _fmt(s: dict[str, Any]) -> str:
    return f"{s['mean']:.2f} ± {s['std']:.2f}"


def _method_table(title: str, first: str, rows: Sequence[tuple[str, dict[str, Any]]], summ: Any,
                  methods: Sequence[str]) -> list[str]:
    """The lines of a markdown table: ``title``, then one row per ``(label, key)`` of ``rows`` with each method's
    ``mean ± std`` of the summary entry matching ``key`` (the first column headed ``first``)."""
    lines = [title, "", f"| {first} | " + " | ".join(_LABEL.get(m, m) for m in methods) + " |",
             "|---|" + "---|" * len(methods)]
    for label, key in rows:
        lines.append(f"| {label} | " + " | ".join(_fmt(_lookup(summ, **key, method=m)) for m in methods) + " |")
    return lines


def _lookup(summary, **key) -> dict[str, Any]:
    for s in summary:
        if all(s.get(k) == v for k, v in key.items()):
            return s
    return {"mean": float("nan"), "std": float("nan"), "n": 0}


def table1(runs: int = 100, *, out: str | Path = "docs/reproduction", workers: int | None = None,
           orientations: Sequence[str] = ("vqf9d_norej", "vqf9d", "vqf6d"), methods: Sequence[str] | None = None,
           scenario: str = "finger", progress: bool = True, client: Any = None) -> str:
    """Table I: homogeneous / disturbed field x correction off / on (+ every estimator, oracle), mean ± std.

    ``client``: a ``dask.distributed.Client`` to run on (default: the local pool of ``workers``).
    """
    outd, methods = _prepare("table1", out, methods, runs)
    rows = _run_builtin("table1", outd, runs, methods, workers, progress, client,
                        orientation=list(orientations), scenario=scenario)
    for r in rows:
        r["orientation"] = r["sim_orientation"]
    _write_csv(outd / "table1.csv", rows)
    lines = [f"Joint-angle RMSE (deg), mean ± std over {runs} runs, scenario {scenario}; in brackets: samples "
             f"with the joint axis < 10 deg from vertical.", "",
             "| orientation | field | " + " | ".join(_LABEL.get(m, m) for m in methods) + " | paper off / on |",
             "|---|---|" + "---|" * len(methods) + "---|"]
    for metric in ("rmse",):
        summ = summarize(rows, ("orientation", "field", "method"), metric)
        near = summarize(rows, ("orientation", "field", "method"), "rmse_near")
        for o in orientations:
            for f in ("homogeneous", "disturbed"):
                cells = [f"{_fmt(_lookup(summ, orientation=o, field=f, method=m))} "
                         f"({_lookup(near, orientation=o, field=f, method=m)['mean']:.2f})" for m in methods]
                paper = f"{PAPER[(f, 'none')]} / {PAPER[(f, 'filter')]}"
                lines.append(f"| {o} | {f} | " + " | ".join(cells) + f" | {paper} |")
    md = "\n".join(lines) + "\n"
    atomic_write_text(outd / "table1.md", md)
    return md


def _run_builtin(name: str, outd: Path, runs: int, methods: Sequence[str], workers: int | None, progress: bool,
                 client: Any = None, **overrides: Any) -> list[dict[str, Any]]:
    """Run the shipped study ``name`` into ``outd/NAME.parquet`` (resuming); its rows in study order."""
    study = builtin_study(name, seeds=runs, methods=methods, overrides=overrides)
    res = run_stored(study.specs, ResultStore(outd / f"{name}.parquet"), name=name, workers=workers, client=client,
                     progress=progress, source=Path(study.source).read_text())
    if res.failed:
        i, msg = res.failed[0]
        raise RuntimeError(f"{name}: {len(res.failed)} runs failed (run {i}: {msg}); run again to resume")
    return res.rows


def fig7(runs: int = 100, *, out: str | Path = "docs/reproduction", workers: int | None = None,
         values: Sequence[float] = (0, 1, 2, 3, 4, 5, 6), methods: Sequence[str] | None = None,
         orientation: str = "vqf9d_norej", progress: bool = True, client: Any = None) -> str:
    """Fig. 7: corrected RMSE vs sensor-to-segment error ES and vs joint-constraint violation EJ (0..6 deg)."""
    outd, methods = _prepare("fig7", out, methods, runs, drop=("none",))
    vals = [float(v) for v in values]
    rows = _run_builtin("fig7", outd, runs, methods, workers, progress, client, es_deg=vals, ej_deg=vals,
                        orientation=orientation)
    for r in rows:
        r["value_deg"] = r[f"sim_{r['kind']}_deg"]
    _write_csv(outd / "fig7.csv", rows)
    return fig7_outputs(rows, outd, methods=methods, values=values, runs=runs, orientation=orientation)


def fig7_outputs(rows: Sequence[dict[str, Any]], out: str | Path, *, methods: Sequence[str],
                 values: Sequence[float], runs: int, orientation: str) -> str:
    """Figure (``fig7.png``) and table (``fig7.md``) of :func:`fig7` from its result rows; returns the markdown.

    Rows read back from ``fig7.csv`` (``csv.DictReader``) work too: values are converted here.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [{**r, "value_deg": float(r["value_deg"]), "rmse": float(r["rmse"])} for r in rows]
    outd = Path(out)
    summ = summarize(rows, ("kind", "value_deg", "method"))
    ncol = min(3, len(methods))
    nrow = -(-len(methods) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.4 * ncol, 3.4 * nrow), sharey=True, squeeze=False,
                             constrained_layout=True)
    for ax in axes.flat[len(methods):]:
        ax.set_visible(False)
    for ax, m in zip(axes.flat, methods):
        for kind, color, label in (("es", "C0", "ES (sensor-to-segment error)"), ("ej", "C3", "EJ (no pure hinge)")):
            mu = np.array([_lookup(summ, kind=kind, value_deg=float(v), method=m)["mean"] for v in values])
            sd = np.array([_lookup(summ, kind=kind, value_deg=float(v), method=m)["std"] for v in values])
            ax.plot(values, mu, "-o", color=color, label=label, ms=3)
            ax.plot(values, mu + sd, "--", color=color, lw=0.8)
        ax.set_title(_LABEL.get(m, m), fontsize=10)
        ax.set_xlabel("ES, EJ [deg]")
        ax.grid(alpha=0.3)
    for r in range(nrow):
        axes[r][0].set_ylabel("joint-angle RMSE [deg]")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"Sensitivity, strong disturbance, {runs} runs per point (dashed: mean + std)", fontsize=10)
    save_figure(fig, outd / "fig7.png", dpi=110)
    lines = [f"RMSE (deg), mean ± std over {runs} runs, strong disturbance, orientation {orientation}.", "",
             "| error | value (deg) | " + " | ".join(_LABEL.get(m, m) for m in methods) + " |",
             "|---|---|" + "---|" * len(methods)]
    for kind in ("es", "ej"):
        for v in values:
            lines.append(f"| {kind.upper()} | {v:g} | " + " | ".join(
                _fmt(_lookup(summ, kind=kind, value_deg=float(v), method=m)) for m in methods) + " |")
    lines.append(f"\nPaper (filter): ES = 5 deg -> {PAPER['es5']} deg, EJ = 5 deg -> {PAPER['ej5']} deg "
                 f"(from 2.6 deg at 0).")
    md = "\n".join(lines) + "\n"
    atomic_write_text(outd / "fig7.md", md)
    return md


def knee(runs: int = 100, *, out: str | Path = "docs/reproduction", workers: int | None = None,
         methods: Sequence[str] | None = None, orientation: str = "vqf9d_norej", progress: bool = True,
         client: Any = None) -> str:
    """Finger vs knee scale (segments 4 cm vs 40 cm), strong disturbance."""
    outd, methods = _prepare("knee", out, methods, runs)
    rows = _run_builtin("knee", outd, runs, methods, workers, progress, client, orientation=orientation)
    for r in rows:
        r["scenario"] = r["sim_scenario"]
    _write_csv(outd / "knee.csv", rows)
    summ = summarize(rows, ("scenario", "method"))
    lines = _method_table(f"RMSE (deg), mean ± std over {runs} runs, strong disturbance, orientation {orientation}.",
                          "scale", [(sc, {"scenario": sc}) for sc in ("finger", "knee")], summ, methods)
    lines.append(f"\nPaper (filter): finger 2.6, knee {PAPER['knee']} deg.")
    md = "\n".join(lines) + "\n"
    atomic_write_text(outd / "knee.md", md)
    return md


def horizontal(runs: int = 100, *, out: str | Path = "docs/reproduction", workers: int | None = None,
               methods: Sequence[str] | None = None, orientation: str = "vqf6d", progress: bool = True,
               client: Any = None) -> str:
    """The horizontal-axis scenario (not in the paper): the hinge axis near horizontal, where the relative
    heading is always observable and the fusions' tilt errors dominate; a true hinge and EJ = 5 deg."""
    outd, methods = _prepare("horizontal", out, methods, runs)
    rows = _run_builtin("horizontal", outd, runs, methods, workers, progress, client, orientation=orientation)
    for r in rows:
        r["ej"] = r["sim_ej_deg"]
    _write_csv(outd / "horizontal.csv", rows)
    summ = summarize(rows, ("ej", "method"))
    ejs = sorted({float(r["ej"]) for r in rows})
    lines = _method_table(f"RMSE (deg), mean ± std over {runs} runs, horizontal hinge axis (80 deg from vertical), "
                          f"homogeneous field, orientation {orientation}.", "joint",
                          [("hinge" if ej == 0 else f"EJ = {ej:g} deg", {"ej": ej}) for ej in ejs], summ, methods)
    md = "\n".join(lines) + "\n"
    atomic_write_text(outd / "horizontal.md", md)
    return md


def fig6(seed: int = 0, *, out: str | Path = "docs/reproduction", methods: Sequence[str] | None = None,
         orientation: str = "vqf9d_norej") -> str:
    """Fig. 6: angles and heading offset over time for one strongly disturbed run, near-vertical periods shaded."""
    import sim
    from estimators.registry import make

    from .plots import plot_estimate
    from .study import oracle, score

    outd, methods = _prepare("fig6", out, methods)
    rec = sim.simulate(disturbance="recorded", seed=seed, orientation=orientation)
    ests = {_LABEL.get(m, m): (oracle(rec) if m == ORACLE else make(m).run(rec)) for m in methods}
    plot_estimate(rec, ests, outd / "fig6.png", title=f"finger, strong disturbance, seed {seed}, {orientation}")
    lines = ["| method | RMSE (deg) | near vertical | heading-offset RMSE (deg) |", "|---|---|---|---|"]
    for label, est in ests.items():
        s = score(rec, est)
        lines.append(f"| {label} | {s['rmse']:.2f} | {s.get('rmse_near', float('nan')):.2f} | "
                     f"{s.get('delta_rmse', float('nan')):.2f} |")
    md = "\n".join(lines) + "\n"
    atomic_write_text(outd / "fig6.md", md)
    return md
