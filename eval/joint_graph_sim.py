"""The raw-IMU joint graph where heading correction cannot help: the "horizontal" simulation scenario.

Knee-scale motion with the joint axis kept 80 deg from vertical and the rotations twice as fast
(:data:`sim.motion.HORIZONTAL`), homogeneous field, vqf 6D orientations: a heading error barely moves the
hinge angle, the two fusions' inclination errors (from the accelerations) dominate. Scored: hinge-angle
RMSE (deg, offset removed) of no correction, the heading oracle (orientations corrected with the true
heading offset), ``HeadingSmoother``, ``RelativeSmoother`` and ``JointGraphSmoother``, for a true hinge and
for a joint that violates it by EJ = 5 deg.

Run ``python -m eval.joint_graph_sim [--runs 5] [--out docs/joint_graph_sim.md] [--plot PNG]``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from estimators import HeadingSmoother, JointGraphSmoother, RelativeSmoother
from eval.metrics import rmse_deg
from eval.plots import save_figure
from imujoint.angles import joint_angle
from imujoint.io import atomic_write_text

__all__ = ["run_case", "table", "main"]

METHODS = ("none", "oracle", "smoother", "smoother_rel", "graph")
LABELS = {"none": "no correction", "oracle": "heading oracle", "smoother": "HeadingSmoother",
          "smoother_rel": "RelativeSmoother", "graph": "JointGraphSmoother"}


def run_case(seed: int, ej_deg: float) -> tuple[dict[str, float], dict[str, np.ndarray], np.ndarray]:
    """RMSE (deg) per method for one simulated run, the angle errors (deg) per method, and the times."""
    from sim.scenario import simulate

    rec = simulate("horizontal", disturbance=None, orientation="vqf6d", seed=seed, ej_deg=ej_deg)
    tr = rec.truth
    ang = {
        "none": joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2),
        "oracle": joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2, delta=tr.delta),
        "smoother": HeadingSmoother().run(rec).angle,
        "smoother_rel": RelativeSmoother().run(rec).angle,
        "graph": JointGraphSmoother().run(rec).angle,
    }
    err = {m: np.degrees(np.angle(np.exp(1j * (a - tr.angle)))) for m, a in ang.items()}
    return {m: rmse_deg(a, tr.angle, remove_mean=True) for m, a in ang.items()}, err, rec.t


def table(runs: int) -> tuple[str, dict[str, np.ndarray], np.ndarray]:
    """Markdown table of the mean RMSE over ``runs`` seeds for EJ 0 and 5 deg, and the errors of seed 0, EJ 0."""
    lines = ["| joint | " + " | ".join(LABELS[m] for m in METHODS) + " |", "|---|" + "---|" * len(METHODS)]
    first: tuple[dict[str, np.ndarray], np.ndarray] | None = None
    for ej in (0.0, 5.0):
        rows = []
        for seed in range(runs):
            print(f"EJ {ej:g} deg, seed {seed} ...", file=sys.stderr, flush=True)
            r, err, t = run_case(seed, ej)
            rows.append([r[m] for m in METHODS])
            if first is None:
                first = (err, t)
        mean = np.mean(rows, axis=0)
        name = "hinge" if ej == 0 else f"EJ = {ej:g} deg"
        lines.append(f"| {name} | " + " | ".join(f"{x:.3f}" for x in mean) + " |")
    assert first is not None
    return "\n".join(lines) + "\n", first[0], first[1]


def plot(err: dict[str, np.ndarray], t: np.ndarray, path: str | Path) -> None:
    """Hinge-angle error against time of one run, per method (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 3.6))
    for m in ("none", "oracle", "smoother_rel", "graph"):
        e = err[m] - np.mean(err[m])
        ax.plot(t, e, lw=0.9, label=f"{LABELS[m]} ({np.sqrt(np.mean(e ** 2)):.3f} deg RMS)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("hinge-angle error (deg, offset removed)")
    ax.set_title('simulation "horizontal" (axis 80 deg from vertical, fast motion), vqf 6D, seed 0')
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.joint_graph_sim", description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="seeds per case (default 5)")
    ap.add_argument("--out", default=None, help="markdown file to write")
    ap.add_argument("--plot", default=None, help="PNG of the errors of seed 0 with a true hinge")
    args = ap.parse_args(argv)
    if args.runs < 1:
        print(f"error: expected --runs >= 1, got {args.runs}", file=sys.stderr)
        return 2
    md, err, t = table(args.runs)
    print(md)
    if args.plot:
        plot(err, t, args.plot)
    if args.out:
        cmd = f"python -m eval.joint_graph_sim --runs {args.runs} --out {args.out}" + (
            f" --plot {args.plot}" if args.plot else "")
        atomic_write_text(args.out,
            "# The joint graph where heading correction cannot help (simulation)\n\n"
            f"Generated by `{cmd}`; do not edit by hand.\n\n"
            + __doc__.split("\n\n")[1].replace("\n", " ").replace("``", "`").replace(":data:", "")
            + f"\n\nMean hinge-angle RMSE (deg, offset removed) over {args.runs} seeds:\n\n" + md
            + ("\n![errors of one run](img/" + Path(args.plot).name + ")\n" if args.plot else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
