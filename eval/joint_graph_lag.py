"""The fixed-lag joint graph's accuracy against its lag, beside the batch graph and the online peers.

``JointGraphFixedLag`` (defaults, newest-sample estimates: causal) at each lag of :data:`LAGS`, the batch
``JointGraphSmoother``, the heading-only online ``FixedLagSmoother`` (1 s) and dfjimu's MEKF-acc (the
online peer, live) on the five rig 1-DOF trials (reference aligned with the optical clock's drift,
:func:`eval.rig.prepare_trial`; online fusion ``vqf6d`` for the methods that correct orientations) and on
the simulation families of :data:`FAMILIES` (``sim.simulate``, no magnetic disturbance, vqf 6D, 60 s so
that the 30 s calibration window of the fixed-lag graph is inside). Error: hinge-angle RMSE (deg,
offset removed); throughput: samples per second of each method in the same run (wall clock; the rig is
sampled at 50 Hz).

Run ``python -m eval.joint_graph_lag [--runs 3] [--shared PATH] [--out docs/joint_graph.md]``.
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = ["LAGS", "FAMILIES", "method_errors", "collect", "format_table", "main"]

#: Lags (s) on the curve.
LAGS = (0.5, 1.0, 2.0, 4.0)
#: Simulation families: label -> keyword arguments of ``sim.simulate`` (seed and duration added).
FAMILIES: dict[str, dict[str, Any]] = {
    "sim horizontal": {"scenario": "horizontal"},
    "sim knee, EJ = 5 deg, axes 5 deg off": {"scenario": "knee", "ej_deg": 5.0, "es_deg": 5.0},
}
#: Seconds simulated per run.
SIM_DURATION = 60.0
#: Seconds left out at the start in the second score (every method alike): the cold start of the raw-IMU
#: online graph, which starts from the first sample's accelerometers (vqf-based methods start from the
#: simulation's 15 s warm-up)
BURN_IN = 5.0
RIG = "rig 1D"
BEGIN, END = "<!-- graph-lag:begin -->", "<!-- graph-lag:end -->"
#: The comparison methods (columns after the lags): key -> label.
PEERS = {"graph": "batch JointGraphSmoother", "mhe": "FixedLagSmoother (1 s)", "dfjimu_mekf": "dfjimu MEKF-acc"}


def _peer_methods() -> dict[str, Callable[[Any], np.ndarray]]:
    from estimators import FixedLagSmoother, JointGraphSmoother
    from eval.rig import angle_dfjimu_mekf

    return {"graph": lambda rec: JointGraphSmoother().run(rec).angle,
            "mhe": lambda rec: FixedLagSmoother(lag=1.0).run(rec).angle,
            "dfjimu_mekf": angle_dfjimu_mekf}


def method_errors(rec: Any, mask: Any = None) -> dict[str, tuple[float, float, float]]:
    """``(RMSE deg offset removed, the same from BURN_IN s on, samples/s)`` of the fixed-lag graph at each lag
    (keys ``"0.5"`` ...) and of every method of :data:`PEERS` on one recording with truth (a peer that cannot
    run: NaN)."""
    from estimators import JointGraphFixedLag
    from eval.metrics import rmse_deg
    from eval.rig import MethodUnavailable

    assert rec.truth is not None
    methods: dict[str, Callable[[Any], np.ndarray]] = {
        f"{lag:g}": (lambda r, lag=lag: JointGraphFixedLag(lag=lag).run(r).angle) for lag in LAGS}
    methods.update(_peer_methods())
    out: dict[str, tuple[float, float, float]] = {}
    ok = np.ones(rec.n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    late = ok & (rec.t >= rec.t[0] + BURN_IN)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for key, fn in methods.items():
            t0 = time.perf_counter()
            try:
                ang = fn(rec)
            except MethodUnavailable:
                out[key] = (float("nan"), float("nan"), float("nan"))
                continue
            dt = time.perf_counter() - t0
            out[key] = (rmse_deg(ang, rec.truth.angle, mask=ok, remove_mean=True),
                        rmse_deg(ang, rec.truth.angle, mask=late, remove_mean=True), rec.n / dt)
    return out


def collect(runs: int, shared: str | None = None) -> dict[str, list[dict[str, tuple[float, float, float]]]]:
    """Errors per family: the rig trials (if present, key ``"rig 1D"``, one row per trial in order) and
    ``runs`` seeds of each simulation family."""
    from tqdm import tqdm

    from eval.rig import prepare_trial, trial_paths
    from sim.scenario import simulate

    # every method once on a short recording: the compiled kernels loaded outside the timed runs
    method_errors(simulate("horizontal", disturbance=None, orientation="vqf6d", seed=0, duration=8.0))
    data: dict[str, list[dict[str, tuple[float, float, float]]]] = {}
    paths = trial_paths(shared)
    if paths:
        data[RIG] = [method_errors(*prepare_trial(p, "vqf6d")[2:]) for p in tqdm(paths, desc=RIG)]
    for fam, kw in FAMILIES.items():
        data[fam] = [method_errors(simulate(**kw, disturbance=None, orientation="vqf6d", seed=s,
                                            duration=SIM_DURATION))
                     for s in tqdm(range(runs), desc=fam)]
    return data


def _keys() -> list[str]:
    return [f"{lag:g}" for lag in LAGS] + list(PEERS)


def format_table(data: dict[str, list[dict[str, tuple[float, float, float]]]], runs: int, command: str,
                 trial_names: Sequence[str] = ("01", "02", "03", "04", "05")) -> str:
    """Markdown: RMSE per rig trial, the rig mean and each family's mean per lag and method, and samples/s."""
    keys = _keys()
    head = "| | " + " | ".join(f"lag {k} s" for k in keys[:len(LAGS)]) + " | " + \
        " | ".join(PEERS[k] for k in keys[len(LAGS):]) + " |"
    sep = "|---|" + "---|" * len(keys)
    rig = data.get(RIG, [])
    lines = [f"Measured with `{command}` ({len(rig)} rig trials; {runs} runs per simulation family, seeds "
             f"0-{runs - 1}, {SIM_DURATION:g} s each). `JointGraphFixedLag` with its defaults at each lag "
             "(newest-sample estimates: causal), the batch graph and the online peers in the same run; "
             "hinge-angle RMSE (deg, offset removed), means over the runs:", "", head, sep]

    def row(name: str, rows: list[dict[str, tuple[float, float, float]]], col: int = 0) -> str:
        cells = [np.nanmean([r[k][col] for r in rows]) if rows else float("nan") for k in keys]
        return f"| {name} | " + " | ".join(f"{c:.3f}" if np.isfinite(c) else "-" for c in cells) + " |"

    for name, r in zip(trial_names, rig):
        lines.append(row(f"rig {name}", [r]))
    if rig:
        lines.append(row("**rig mean**", rig))
    for fam in FAMILIES:
        if fam in data:
            lines.append(row(f"**{fam}**", data[fam]))
    lines += ["", f"The same from {BURN_IN:g} s on (the cold start left out, every method alike):", "", head, sep]
    if rig:
        lines.append(row("rig mean", rig, 1))
    for fam in FAMILIES:
        if fam in data:
            lines.append(row(fam, data[fam], 1))
    lines += ["", "Throughput (samples/s, harmonic mean over the runs of each family; one process on the "
              "shared 2-core machine, every method run once before the timed runs):", "", head, sep]
    for fam, rows in data.items():
        cells = []
        for k in keys:
            rates = np.array([r[k][2] for r in rows])
            cells.append(f"{1.0 / np.mean(1.0 / rates):,.0f}" if np.isfinite(rates).all() else "-")
        lines.append(f"| {fam} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.joint_graph_lag", description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=3, help="runs (seeds 0..runs-1) per simulation family")
    ap.add_argument("--shared", default=None, help="shared data folder (rig trials)")
    ap.add_argument("--out", default=None, help="markdown file whose graph-lag block is replaced")
    a = ap.parse_args(argv)
    if a.runs < 1:
        ap.error(f"--runs: expected >= 1, got {a.runs}")
    data = collect(a.runs, a.shared)
    cmd = f"python -m eval.joint_graph_lag --runs {a.runs}" + ("" if a.out is None else f" --out {a.out}")
    text = format_table(data, a.runs, cmd)
    print(text)
    if a.out:
        from imujoint.io import replace_marked

        replace_marked(a.out, BEGIN, END, text)  # InputError naming the markers when the file lacks them
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
