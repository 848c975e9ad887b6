"""The fixed-lag smoother's accuracy against its lag, beside the batch smoother, on the rig and in simulation.

``FixedLagSmoother`` (defaults, vqf 6D online orientations) at each lag of :data:`LAGS` and the batch
``HeadingSmoother`` on the rig's 1-DOF trials and the simulation families of :mod:`eval.generalisation`
(:data:`FAMILIES`: finger; strong disturbance, orientations only, where the drift density is 50 times
larger and the lag matters most). Error: hinge-angle RMSE (deg, offset removed).

Run ``python -m eval.lag_curve --runs 20 [--jobs 2] [--out docs/parameters.md] [--plot docs/img/lag_curve.png]``.
"""

from __future__ import annotations

import argparse
import warnings
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["LAGS", "FAMILIES", "lag_errors", "format_table", "plot", "main"]

#: Lags (s) on the curve.
LAGS = (0.25, 0.5, 1.0, 2.0, 5.0, 10.0)
#: Simulation families (names of :data:`eval.generalisation.FAMILIES`).
FAMILIES = ("finger", "strong disturbance")
RIG = "rig 1D"
BEGIN, END = "<!-- lag-curve:begin -->", "<!-- lag-curve:end -->"


def lag_errors(rec: Any, mask: Any = None) -> dict[str, float]:
    """RMSE (deg, offset removed) of ``FixedLagSmoother`` at each lag (keys ``"0.25"`` ...) and ``"batch"``."""
    from estimators import FixedLagSmoother, HeadingSmoother
    from eval.metrics import rmse_deg

    assert rec.truth is not None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = {f"{lag:g}": rmse_deg(FixedLagSmoother(lag=lag).run(rec).angle, rec.truth.angle, mask=mask,
                                    remove_mean=True) for lag in LAGS}
        out["batch"] = rmse_deg(HeadingSmoother().run(rec).angle, rec.truth.angle, mask=mask, remove_mean=True)
    return out


def _sim_job(job: tuple[str, int]) -> dict[str, float]:
    from eval.generalisation import family_recording

    return lag_errors(family_recording(*job))


def collect(runs: int, jobs: int, shared: str | None = None) -> dict[str, list[dict[str, float]]]:
    """Errors per family: the rig trials (if present) and ``runs`` seeds of each simulation family."""
    from tqdm import tqdm

    from eval.rig import prepare_trial, trial_paths

    data: dict[str, list[dict[str, float]]] = {}
    paths = trial_paths(shared)
    if paths:
        data[RIG] = []
        for p in tqdm(paths, desc=RIG):
            _, _, rec, ok = prepare_trial(p, "vqf6d")
            data[RIG].append(lag_errors(rec, ok))
    for fam in FAMILIES:
        todo = [(fam, s) for s in range(runs)]
        if jobs <= 1:
            data[fam] = [_sim_job(j) for j in tqdm(todo, desc=fam)]
        else:
            with ProcessPoolExecutor(jobs) as ex:
                data[fam] = list(tqdm(ex.map(_sim_job, todo), total=len(todo), desc=fam))
    return data


def format_table(data: dict[str, list[dict[str, float]]], runs: int, command: str) -> str:
    """Markdown: mean RMSE per family and lag, the batch smoother beside."""
    keys = [f"{lag:g}" for lag in LAGS]
    lines = [f"Measured with `{command}` ({runs} runs per simulation family, seeds 0-{runs - 1}; "
             f"{len(data.get(RIG, []))} rig trials). `FixedLagSmoother` with its defaults, vqf 6D online "
             "orientations; hinge-angle RMSE (deg, offset removed), mean over the runs.", "",
             "| family | " + " | ".join(f"lag {k} s" for k in keys) + " | batch HeadingSmoother |",
             "|---|" + "---|" * (len(keys) + 1)]
    for fam, rows in data.items():
        cells = [f"{np.mean([r[k] for r in rows]):.3f}" for k in keys + ["batch"]]
        lines.append(f"| {fam} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(data: dict[str, list[dict[str, float]]], path: str | Path) -> Path:
    """Mean RMSE against the lag per family (log lag axis), the batch smoother as a dashed line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eval.plots import save_figure

    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    keys = [f"{lag:g}" for lag in LAGS]
    for i, (fam, rows) in enumerate(data.items()):
        c = f"C{i}"
        ax.plot(LAGS, [np.mean([r[k] for r in rows]) for k in keys], "o-", color=c, label=f"{fam}, fixed lag")
        ax.axhline(np.mean([r["batch"] for r in rows]), color=c, ls="--", lw=1, label=f"{fam}, batch")
    ax.set_xscale("log")
    ax.set_xticks(LAGS)
    ax.set_xticklabels([k for k in keys])
    ax.set_xlabel("lag (s)")
    ax.set_ylabel("hinge-angle RMSE (deg)")
    ax.set_title("FixedLagSmoother: accuracy against lag (dashed: batch HeadingSmoother)", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.lag_curve", description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=20, help="runs (seeds 0..runs-1) per simulation family")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes")
    ap.add_argument("--shared", default=None, help="shared data folder (rig trials)")
    ap.add_argument("--out", default=None, help="markdown file whose lag-curve block is replaced")
    ap.add_argument("--plot", default=None, help="PNG of the curve")
    a = ap.parse_args(argv)
    if a.runs < 1:
        ap.error(f"--runs: expected >= 1, got {a.runs}")
    data = collect(a.runs, a.jobs, a.shared)
    cmd = f"python -m eval.lag_curve --runs {a.runs}" + ("" if a.out is None else f" --out {a.out}") + \
        ("" if a.plot is None else f" --plot {a.plot}")
    text = format_table(data, a.runs, cmd)
    print(text)
    if a.plot:
        plot(data, a.plot)
    if a.out:
        from imujoint.io import replace_marked

        replace_marked(a.out, BEGIN, END, text)  # InputError naming the markers when the file lacks them
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
