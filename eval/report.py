"""Reports of stored studies: summary tables per cell and method, figures of the error against the study's factors.

:func:`load_results` reads a study folder (one or more ``NAME.parquet`` datasets,
:mod:`eval.store`); :func:`summary` gives mean, std, median and 95th percentile of
a metric per cell and method; :func:`write_report` prints/writes the tables and
the figures ``error_vs_es_ej.png``, ``error_vs_inclination.png`` and
``heading_offset_run<i>.png`` (one run simulated again from its stored parameters).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from imujoint import InputError
from imujoint.io import atomic_write, atomic_write_text

from .metrics import INCLINATION_BINS_DEG
from .plots import save_figure
from .store import MANIFEST, PART_PREFIX, ResultStore, StoreProblem, code_identity
from .study import ORACLE

__all__ = ["StudyResults", "load_results", "cell_columns", "summary", "summary_markdown", "plot_error_vs_es_ej",
           "plot_error_vs_inclination_pooled", "plot_run", "write_report", "METRICS"]

#: Score columns of a stored row (deg).
METRICS = ("rmse", "rmse_near", "rmse_other", "delta_rmse")
_BOOKKEEPING = {"key", "code", "study", "run_index", "method_index", "method", "estimator", "params_json",
                "near_fraction",
                "incl_sse", "incl_n", "method_s", "run_s", *METRICS}


@dataclass
class StudyResults:
    """The rows of one stored study and what was found on the way.

    Attributes
    ----------
    name : str
    path : Path
        The dataset folder.
    rows : list of dict
        Rows of the study's runs (its manifest's keys; all parts if there is no manifest), in study order.
    expected : int
        Runs in the study (its manifest), or the runs found.
    stale : int
        Parts of runs that are not in the manifest (older code or another version of the study): not used.
    problems : list of StoreProblem
        Unusable parts, by name: not used.
    code : str
        Code identity of the manifest.
    """

    name: str
    path: Path
    rows: list[dict[str, Any]] = field(default_factory=list)
    expected: int = 0
    stale: int = 0
    problems: list[StoreProblem] = field(default_factory=list)
    code: str = ""

    @property
    def runs(self) -> int:
        return len({r["key"] for r in self.rows})


def _datasets(folder: Path) -> list[Path]:
    if (folder / MANIFEST).exists() or any(folder.glob(f"{PART_PREFIX}*.parquet")):
        return [folder]
    return sorted(p for p in folder.glob("*.parquet") if p.is_dir())


def load_results(folder: str | Path) -> list[StudyResults]:
    """Every stored study under ``folder`` (a dataset folder itself, or a folder of ``*.parquet`` datasets).

    ValueError naming the folder if it holds none.
    """
    f = Path(folder)
    if not f.is_dir():
        raise FileNotFoundError(f"{f}: no such folder (expected a study output folder)")
    sets = _datasets(f)
    if not sets:
        raise InputError(f"{f}: expected a study output folder with NAME.parquet datasets, found none")
    out = []
    for d in sets:
        store = ResultStore(d)
        man = store.manifest()
        parts, problems = store.scan()
        keys = man["keys"] if man else list(parts)
        order = {k: i for i, k in enumerate(keys)}
        rows = [r for k in keys if k in parts for r in parts[k].to_pylist()]
        for r in rows:
            r["run_index"] = order[r["key"]]
        rows.sort(key=lambda r: (r["run_index"], r["method_index"]))
        out.append(StudyResults(name=man["name"] if man else d.stem, path=d, rows=rows, expected=len(keys),
                                stale=len(set(parts) - set(keys)), problems=problems,
                                code=man.get("code", "") if man else ""))
    return out


def cell_columns(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The columns that tell cells apart: tags and ``sim_*`` arguments with more than one value (not the seed).

    Of columns that group the rows identically (a tag that names a ``sim_*`` value), the first is kept.
    """
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols and k not in _BOOKKEEPING and k != "sim_seed"]
    chosen: list[str] = []
    seen: set[tuple] = set()
    for c in cols:
        vals = [json.dumps(r.get(c), default=str) for r in rows]
        if len(set(vals)) < 2:
            continue
        first: dict[str, int] = {}
        part = tuple(first.setdefault(v, len(first)) for v in vals)  # the grouping this column makes
        if part not in seen:  # a column that groups exactly as an earlier one (a tag naming a value) adds nothing
            seen.add(part)
            chosen.append(c)
    return chosen


def _stats(v: np.ndarray) -> dict[str, float]:
    v = v[np.isfinite(v)]
    if not v.size:
        return {"n": 0, "mean": np.nan, "std": np.nan, "median": np.nan, "p95": np.nan}
    return {"n": int(v.size), "mean": float(np.mean(v)), "std": float(np.std(v)), "median": float(np.median(v)),
            "p95": float(np.percentile(v, 95))}


def summary(rows: Sequence[dict[str, Any]], by: Sequence[str] | None = None,
            metric: str = "rmse") -> list[dict[str, Any]]:
    """Count, mean, std (population), median, 95th percentile of ``metric`` per cell (``by``) and method.

    Cells and methods in order of first appearance; NaN scores (no samples) are left out of the statistics.
    """
    by = cell_columns(rows) if by is None else list(by)
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        if metric not in r:
            raise InputError(f'summary: unknown metric "{metric}" (valid: {", ".join(m for m in METRICS if m in r)})')
        v = r[metric]
        groups.setdefault((*(r.get(k) for k in by), r["method"]), []).append(np.nan if v is None else float(v))
    return [{**dict(zip(by, k[:-1])), "method": k[-1], **_stats(np.asarray(v))} for k, v in groups.items()]


def summary_markdown(summ: Sequence[dict[str, Any]], by: Sequence[str], metric: str = "rmse") -> str:
    """The summary as a markdown table (deg, two decimals)."""
    head = [*by, "method", "n", f"mean {metric} (deg)", "std", "median", "p95"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in summ:
        cells = [*(str(s[k]) for k in by), s["method"], str(s["n"]),
                 *(f"{s[k]:.2f}" for k in ("mean", "std", "median", "p95"))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _methods(rows: Sequence[dict[str, Any]]) -> list[str]:
    out: list[str] = []
    for r in rows:
        if r["method"] not in out:
            out.append(r["method"])
    return out


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_error_vs_es_ej(rows: Sequence[dict[str, Any]], path: str | Path, metric: str = "rmse") -> Path:
    """Mean (line) and mean + std (dashed) of ``metric`` per method vs ES (left) and EJ (right), saved as PNG.

    Each panel uses the runs where the other error is at its smallest value (0 in the
    paper's Fig. 7 design), so one sweep does not mix into the other.
    """
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True, constrained_layout=True)
    for ax, x, other, label in ((axes[0], "sim_es_deg", "sim_ej_deg", "ES, sensor-to-segment error [deg]"),
                                (axes[1], "sim_ej_deg", "sim_es_deg", "EJ, joint-constraint violation [deg]")):
        xs = np.array([float(r.get(x) or 0.0) for r in rows])
        os_ = np.array([float(r.get(other) or 0.0) for r in rows])
        keep = os_ == os_.min() if os_.size else os_.astype(bool)
        for i, m in enumerate(_methods(rows)):
            sel = keep & np.array([r["method"] == m for r in rows])
            vals = sorted(set(xs[sel]))
            mu = [np.nanmean([float(rows[j][metric]) for j in np.flatnonzero(sel & (xs == v))]) for v in vals]
            sd = [np.nanstd([float(rows[j][metric]) for j in np.flatnonzero(sel & (xs == v))]) for v in vals]
            ax.plot(vals, mu, "-o", ms=3, color=f"C{i % 10}", label=m)
            ax.plot(vals, np.add(mu, sd), "--", lw=0.7, color=f"C{i % 10}")
        if len(set(xs)) < 2:
            ax.set_title(f"not varied in this study (all runs at {xs[0] if xs.size else 0:g} deg)", fontsize=9)
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"joint-angle {metric} [deg]")
    axes[0].legend(fontsize=8)
    return save_figure(fig, path, dpi=110)


def plot_error_vs_inclination_pooled(rows: Sequence[dict[str, Any]], path: str | Path,
                                     bins_deg: Sequence[float] = INCLINATION_BINS_DEG) -> Path:
    """RMS joint-angle error per joint-axis inclination bin, pooled over every run of each method, saved as PNG.

    Pooled RMS of a bin: sqrt(sum of the runs' squared errors / their sample count) (columns ``incl_sse``, ``incl_n``).
    """
    plt = _plt()
    centers = 0.5 * (np.asarray(bins_deg[:-1], float) + np.asarray(bins_deg[1:], float))
    fig, ax = plt.subplots(figsize=(7, 4.2), constrained_layout=True)
    for i, m in enumerate(_methods(rows)):
        sel = [r for r in rows if r["method"] == m and r.get("incl_sse") is not None]
        if not sel:
            continue
        sse = np.sum([r["incl_sse"] for r in sel], axis=0)
        n = np.sum([r["incl_n"] for r in sel], axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = np.where(n > 0, np.sqrt(sse / np.maximum(n, 1)), np.nan)
        ax.plot(centers, rms, "o-", color=f"C{i % 10}", label=m)
    ax.set_yscale("log")
    ax.axvspan(0, 10, color="orange", alpha=0.2, lw=0)
    ax.set_xlabel("joint axis inclination [deg from vertical]")
    ax.set_ylabel("joint-angle error [deg, RMS]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"pooled over {len({r['key'] for r in rows})} runs", fontsize=9)
    return save_figure(fig, path, dpi=110)


def plot_run(rows: Sequence[dict[str, Any]], run_index: int, path: str | Path) -> Path:
    """Joint angle and heading offset over time of one stored run, simulated again from its stored parameters.

    The simulation is seeded, so with the same code (see the rows' ``code``) it is the run that was scored.
    """
    import sim
    from estimators.registry import make

    from .plots import plot_estimate
    from .study import oracle

    sel = [r for r in rows if r["run_index"] == run_index]
    if not sel:
        have = sorted({r["run_index"] for r in rows})
        raise InputError(f"--run: expected a stored run index ({have[0]}..{have[-1]}), got {run_index}")
    simkw = {k[4:]: v for k, v in sel[0].items() if k.startswith("sim_")}  # a part holds its run's arguments only
    rec = sim.simulate(**simkw)
    ests = {}
    for r in sel:
        m = r["method"]
        name = r.get("estimator") or m
        ests[m] = oracle(rec) if m == ORACLE else make(name, **json.loads(r.get("params_json") or "{}")).run(rec)
    title = ", ".join(f"{k}={v}" for k, v in simkw.items())
    return plot_estimate(rec, ests, path, title=f"run {run_index}: {title}")


def write_report(folder: str | Path, *, out: str | Path | None = None, by: Sequence[str] | None = None,
                 metric: str = "rmse", run: int | None = 0, log: Any = print) -> list[Path]:
    """Print the summary tables of every study under ``folder`` and write them (``NAME_summary.md/.csv``) and the
    figures into ``out`` (default: ``folder``); the paths written.

    ``run``: run index of the heading-offset figure (None: no such figure).
    """
    studies = load_results(folder)  # before anything is created: a mistyped folder is an error, not a new folder
    outd = Path(folder) if out is None else Path(out)
    outd.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for res in studies:
        for p in res.problems:
            log(f"imujoint: warning: {res.path / p.name}: {p.reason}; not used")
        if res.stale:
            log(f"imujoint: warning: {res.path}: {res.stale} parts of runs not in this study "
                f"(older code or another version of it); not used")
        if not res.rows:
            log(f"## {res.name}: no finished runs (0 of {res.expected})")
            continue
        cells = cell_columns(res.rows) if by is None else list(by)
        summ = summary(res.rows, cells, metric)
        note = "" if res.runs == res.expected else f" (incomplete: {res.runs} of {res.expected} runs; resume it)"
        md = (f"## {res.name}: {metric}, {res.runs} runs{note}\n\n"
              f"Joint-angle {metric} (deg) per cell and method: count, mean, std, median, 95th percentile.\n\n"
              + summary_markdown(summ, cells, metric))
        log(md)
        written.append(outd / f"{res.name}_summary.md")
        atomic_write_text(written[-1], md)
        written.append(outd / f"{res.name}_summary.csv")
        with atomic_write(written[-1], newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(summ[0]))
            w.writeheader()
            w.writerows(summ)
        written.append(plot_error_vs_es_ej(res.rows, outd / f"{res.name}_error_vs_es_ej.png", metric))
        written.append(plot_error_vs_inclination_pooled(res.rows, outd / f"{res.name}_error_vs_inclination.png"))
        if run is not None:
            if res.code and res.code != code_identity():
                log(f"imujoint: warning: {res.name}: stored with code {res.code}, figure of run {run} simulated "
                    f"with this code {code_identity()}")
            written.append(plot_run(res.rows, run, outd / f"{res.name}_heading_offset_run{run}.png"))
    for p in written:
        log(f"wrote {p}")
    return written
