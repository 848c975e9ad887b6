"""Heading-offset error against joint-axis inclination for filter, fixed-lag, batch smoother and oracle.

Run ``python -m eval.plots_heading [--seeds 5] [--out docs/img/heading_error_vs_inclination.png]``:
simulated finger motion with the recorded disturbance (``sim.simulate``), the
absolute error of ``delta`` (deg) binned by the inclination of the joint axis
(deg from vertical), and the joint-angle error in the same bins; it also prints
the RMSE table (overall and near vertical) of docs/smoothers.md. The rig-data
table is ``python -m eval.rig``.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from eval.metrics import INCLINATION_BINS_DEG, NEAR_VERTICAL_DEG, binned_sse_deg, rmse_deg
from eval.plots import save_figure

__all__ = ["binned_rms", "plot_error_vs_inclination", "main"]

#: Default inclination bin edges, deg from vertical.
BINS_DEG = INCLINATION_BINS_DEG


def binned_rms(err: ArrayLike, inclination: ArrayLike, bins_deg: Sequence[float] = BINS_DEG) -> np.ndarray:
    """RMS of ``err`` (rad, wrapped) in inclination bins (``inclination`` rad), deg; NaN for empty bins.

    Bins are ``[lo, hi)``, the last one ``[lo, hi]`` (:func:`eval.metrics.binned_sse_deg`).
    """
    sse, n = binned_sse_deg(err, inclination, tuple(bins_deg))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.sqrt(sse / np.maximum(n, 1)), np.nan)


def plot_error_vs_inclination(delta_err: Mapping[str, ArrayLike], angle_err: Mapping[str, ArrayLike],
                              inclination: ArrayLike, path: str | Path,
                              bins_deg: Sequence[float] = BINS_DEG, title: str = "") -> Path:
    """Binned RMS heading-offset error (left) and joint-angle error (right) vs axis inclination, saved as PNG.

    ``delta_err``/``angle_err`` map a method label to errors (N,) rad over the same
    samples as ``inclination`` (N,) rad (0 = joint axis vertical).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    centers = 0.5 * (np.asarray(bins_deg[:-1]) + np.asarray(bins_deg[1:]))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for ax, errs, lab in ((axes[0], delta_err, "heading offset error (deg, RMS)"),
                          (axes[1], angle_err, "joint angle error (deg, RMS)")):
        for name, e in errs.items():
            ax.plot(centers, binned_rms(e, inclination, bins_deg), "o-", label=name)
        ax.set_yscale("log")
        ax.set_xlabel("joint axis inclination (deg from vertical)")
        ax.set_ylabel(lab)
        ax.axvspan(0, 10, color="orange", alpha=0.2, lw=0)
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes:
        ax.legend()
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def main(argv: Sequence[str] | None = None) -> int:
    import sim
    from estimators.registry import make

    from .study import oracle

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--out", default="docs/img/heading_error_vs_inclination.png")
    a = ap.parse_args(argv)
    names = {"filter": "paper filter", "mhe_ori": "fixed-lag 1 s, orientations only",
             "smoother_ori": "batch, orientations only", "mhe": "fixed-lag 1 s", "smoother": "batch",
             "smoother_rel": "batch, heading + relative tilt"}
    de: dict[str, list[np.ndarray]] = {k: [] for k in (*names.values(), "oracle")}
    ae: dict[str, list[np.ndarray]] = {k: [] for k in de}
    inc = []
    for s in range(a.seeds):
        rec = sim.simulate(scenario="finger", disturbance="recorded", seed=s)
        tr = rec.truth
        ests = {label: make(name).run(rec) for name, label in names.items()}
        ests["oracle"] = oracle(rec)
        for k, e in ests.items():
            de[k].append(e.delta - tr.delta)
            ae[k].append(e.angle - tr.angle)
        inc.append(tr.axis_inclination)
    incc = np.concatenate(inc)
    print(f"| method | all | near vertical (< {NEAR_VERTICAL_DEG:g} deg) | heading offset |  "
          "(deg, mean over seeds of the per-seed RMSE)")
    print("|---|---|---|---|")
    for k in ae:
        alls = [rmse_deg(e, 0.0) for e in ae[k]]
        nv = [rmse_deg(e, 0.0, mask=np.degrees(i) < NEAR_VERTICAL_DEG) for e, i in zip(ae[k], inc)]
        dl = [rmse_deg(e, 0.0) for e in de[k]]
        print(f"| {k} | {np.mean(alls):.3f} | {np.mean(nv):.3f} | {np.mean(dl):.3f} |")
    dcat = {k: np.concatenate(v) for k, v in de.items() if k != "oracle"}
    acat = {k: np.concatenate(v) for k, v in ae.items()}
    p = plot_error_vs_inclination(dcat, acat, incc, a.out,
                                  title=f"simulated finger, recorded disturbance, {a.seeds} seeds")
    print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
