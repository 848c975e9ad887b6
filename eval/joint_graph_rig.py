"""The raw-IMU joint graph on the five rig 1-DOF trials: timing, gyroscope scale, lever arms, gyroscope bias.

Four studies, each a markdown table (reference alignment of :mod:`eval.alignment`, online fusion
``vqf6d`` as initial values, hinge-angle RMSE in deg with the offset removed):

- timing: the reference's lag in 30 s windows (a constant lag per window, :func:`eval.alignment.estimate_alignment`
  with ``fit_drift=False``) at the start and end of each trial, the clock drift fitted over the whole
  trial, the graph scored against the reference aligned with a constant lag and with the drift, and the
  inter-sensor time offset from the gyroscopes alone (:func:`inter_sensor_offset`);
- gyroscope scale: the graph with both gyroscopes scaled by 0.99-1.005 (the rig's reference rates are
  0.4-0.9 % below the gyroscopes'), scored against the reference, and the scale that minimises the graph's
  own cost (densities fixed; a parabola through the four costs): what the IMU data alone say;
- lever arms withheld: the graph with the rig's lever arms, with lever arms identified from the raw
  signals (:func:`estimators.joint_centre.estimate_joint_centre`, ``joint_centre="estimate"``) and without
  the joint-centre factor; the distance of the identified joint centre (and of dfjimu's
  ``estimate_lever_arms``, the peer, run live) from the rig's lever arms, up to the free shift along the
  hinge axis (:func:`estimators.joint_centre.centre_shift_error`);
- gyroscope bias constant or slowly varying: the graph run on consecutive segments of ``--segment``
  seconds (a piecewise-constant bias, every segment its own constant bias), each segment's bias estimate
  against the whole trial's, in units of the segments' own bias std, and the angle RMSE of the
  segment-wise solution against the whole-trial one.

Run ``python -m eval.joint_graph_rig [--shared PATH] [--segment 30] [--out docs/joint_graph_rig.md]``.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from estimators import JointGraphSmoother
from estimators.joint_centre import centre_shift_error, estimate_joint_centre
from eval.metrics import angle_error, rmse_deg
from eval.rig import cli_trial_paths, prepare_trial
from imujoint.io import atomic_write_text

__all__ = ["inter_sensor_offset", "timing_row", "scale_row", "lever_row", "bias_row", "main"]

#: Gyroscope scales of the scale study
SCALES = (0.99, 0.995, 1.0, 1.005)


def inter_sensor_offset(rec: Any, max_shift: float = 0.02, step: float = 5e-4) -> float:
    """Time offset (s) of sensor 2's gyroscope against sensor 1's from the gyroscopes alone.

    For a hinge the rate components perpendicular to the axis have equal norms at every instant,
    ``|j1 x w1(t)| = |j2 x w2(t + tau)|`` (Seel et al. 2012); ``tau`` minimises the mean squared difference
    over a grid of shifts (sensor 2 linearly interpolated), refined by a parabola. Positive: sensor 2's
    samples show the motion ``tau`` later than sensor 1's.
    """
    t = np.asarray(rec.t, dtype=float)
    a = np.linalg.norm(np.cross(rec.gyr1, rec.axis1), axis=1)
    taus = np.arange(-max_shift, max_shift + 0.5 * step, step)
    cost = []
    for tau in taus:
        g2 = np.stack([np.interp(t + tau, t, rec.gyr2[:, k]) for k in range(3)], axis=1)
        b = np.linalg.norm(np.cross(g2, rec.axis2), axis=1)
        m = (t + tau > t[0]) & (t + tau < t[-1]) & np.isfinite(a) & np.isfinite(b)
        cost.append(float(np.mean((a[m] - b[m]) ** 2)))
    c = np.array(cost)
    i = int(np.clip(np.argmin(c), 1, c.size - 2))
    den = c[i - 1] - 2 * c[i] + c[i + 1]
    return float(taus[i] + (0.5 * step * (c[i - 1] - c[i + 1]) / den if den > 0 else 0.0))


def timing_row(path: str | Path) -> dict[str, Any]:
    """Timing study of one trial."""
    import dataclasses

    import imujoint
    from eval.alignment import AlignmentParams, align_reference, aligned_recording

    raw = imujoint.io.load(Path(path))
    win = int(round(30.0 / float(np.median(np.diff(raw.t)))))
    lags = [1e3 * align_reference(raw.slice(a, a + win), AlignmentParams(fit_drift=False))[1].lag
            for a in range(0, raw.n - win + 1, win)]
    rec, al, o, ok = prepare_trial(path)
    est = JointGraphSmoother().run(o)
    const = align_reference(raw, AlignmentParams(fit_drift=False))[1]
    tr_const = aligned_recording(raw, dataclasses.replace(al, lag=const.lag, drift=0.0)).truth
    def big(ref: np.ndarray) -> float:  # percent of scored samples with an offset-removed error above 2 deg
        e = np.degrees(angle_error(est.angle, ref))
        m = ok & np.isfinite(e)
        return 100.0 * float(np.mean(np.abs(e[m] - np.mean(e[m])) > 2.0))

    return {"trial": Path(path).stem, "lag_first": lags[0], "lag_last": lags[-1], "windows": len(lags),
            "drift_ppm": 1e6 * al.drift, "rmse_const": rmse_deg(est.angle, tr_const.angle, mask=ok, remove_mean=True),
            "rmse_drift": rmse_deg(est.angle, o.truth.angle, mask=ok, remove_mean=True),
            "big_const": big(tr_const.angle), "big_drift": big(o.truth.angle),
            "offset_ms": 1e3 * inter_sensor_offset(rec)}


def scale_row(path: str | Path) -> dict[str, Any]:
    """Gyroscope-scale study of one trial."""
    _, _, o, ok = prepare_trial(path)
    base = JointGraphSmoother().run(o)
    kw = {"hinge_density": base.info["hinge_density"], "density_rounds": 0}
    if "centre_density" in base.info:
        kw["centre_density"] = base.info["centre_density"]
    row: dict[str, Any] = {"trial": Path(path).stem}
    costs = []
    for sc in SCALES:
        est = JointGraphSmoother(**kw).run(o.replace(gyr1=o.gyr1 * sc, gyr2=o.gyr2 * sc))
        row[sc] = rmse_deg(est.angle, o.truth.angle, mask=ok, remove_mean=True)
        costs.append(est.info["cost"])
    a = np.polyfit(np.array(SCALES), np.array(costs), 2)
    row["cost_min"] = float(-a[1] / (2 * a[0])) if a[0] > 0 else float("nan")
    return row


def lever_row(path: str | Path) -> dict[str, Any]:
    """Lever-arm study of one trial: RMSE (deg) per variant, joint-centre errors (m)."""
    rec, _, o, ok = prepare_trial(path)
    ref = (np.asarray(rec.meta["r_12"], dtype=float), np.asarray(rec.meta["r_21"], dtype=float))
    ax = (np.asarray(rec.axis1), np.asarray(rec.axis2))
    row: dict[str, Any] = {"trial": Path(path).stem}
    for name, kw in (("given", {}), ("estimate", {"joint_centre": "estimate"}), ("off", {"joint_centre": "off"}),
                     ("acc", {"acc_bias": "off"})):
        est = JointGraphSmoother(**kw).run(o)
        row[name] = rmse_deg(est.angle, o.truth.angle, mask=ok, remove_mean=True)
    r1, r2, info = estimate_joint_centre(rec)
    row["err"] = centre_shift_error((r1, r2), ref, ax)
    row["unc"] = float(np.max(info["uncertainty"]))
    try:
        import dfjimu

        # dfjimu's lever arms point from the joint centre to the sensor (the source repository passes -r_12)
        rate = 1.0 / float(np.median(np.diff(rec.t)))
        d1, d2 = dfjimu.estimate_lever_arms(rec.gyr1, rec.gyr2, rec.acc1, rec.acc2, rate)
        row["err_dfjimu"] = centre_shift_error((-np.asarray(d1), -np.asarray(d2)), ref, ax)
    except ImportError:
        row["err_dfjimu"] = float("nan")
    return row


def bias_row(path: str | Path, segment: float) -> dict[str, Any]:
    """Bias study of one trial: segment biases against the whole trial's, and the segment-wise RMSE."""
    _, _, o, ok = prepare_trial(path)
    whole = JointGraphSmoother().run(o)
    b_all = np.r_[whole.info["bias1"], whole.info["bias2"]]
    n_seg = max(int(round((o.t[-1] - o.t[0]) / segment)), 1)
    edges = np.linspace(0, o.n, n_seg + 1).astype(int)
    angle = np.full(o.n, np.nan)
    z, spread = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        est = JointGraphSmoother().run(o.slice(int(a), int(b)))
        bb = np.r_[est.info["bias1"], est.info["bias2"]]
        z.append(np.abs(bb - b_all) / est.info["bias_std"])
        spread.append(bb)
        # each segment's own hinge-angle offset is removed, as a separate recording's would be
        seg = est.angle - o.truth.angle[a:b]
        m = ok[a:b] & np.isfinite(seg)
        angle[a:b] = est.angle - np.mean(seg[m]) + np.mean((whole.angle - o.truth.angle)[ok])
    zz = np.array(z)
    sp = np.array(spread)
    return {"trial": Path(path).stem, "segments": n_seg, "std_all": float(np.max(whole.info["bias_std"])),
            "range": float(np.max(np.ptp(sp, axis=0))) if n_seg > 1 else 0.0, "z_median": float(np.median(zz)),
            "z_max": float(np.max(zz)), "whole": rmse_deg(whole.angle, o.truth.angle, mask=ok, remove_mean=True),
            "segmented": rmse_deg(angle, o.truth.angle, mask=ok & np.isfinite(angle), remove_mean=True)}


def _mean(rows: list[dict[str, Any]], keys: Sequence[str]) -> dict[str, Any]:
    return {"trial": "**mean**", **{k: float(np.mean([r[k] for r in rows])) for k in keys}}


def timing_table(paths: Sequence[Path]) -> str:
    rows = []
    for p in paths:
        print(f"timing: {p.name} ...", file=sys.stderr, flush=True)
        rows.append(timing_row(p))
    rows.append(_mean(rows, ("rmse_const", "rmse_drift", "big_const", "big_drift")))
    out = ["| trial | reference lag, first / last 30 s window (ms) | clock drift fitted (ppm) | graph, constant lag | "
           "graph, lag with drift | samples with error > 2 deg, constant lag / drift (%) | "
           "inter-sensor offset from the gyroscopes (ms) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["trial"] == "**mean**":
            out.append(f"| **mean** | | | {r['rmse_const']:.3f} | {r['rmse_drift']:.3f} | "
                       f"{r['big_const']:.2f} / {r['big_drift']:.2f} | |")
        else:
            out.append(f"| {r['trial']} | {r['lag_first']:+.1f} / {r['lag_last']:+.1f} ({r['windows']} windows) | "
                       f"{r['drift_ppm']:.0f} | {r['rmse_const']:.3f} | {r['rmse_drift']:.3f} | "
                       f"{r['big_const']:.2f} / {r['big_drift']:.2f} | {r['offset_ms']:+.2f} |")
    return "\n".join(out) + "\n"


def scale_table(paths: Sequence[Path]) -> str:
    rows = []
    for p in paths:
        print(f"gyroscope scale: {p.name} ...", file=sys.stderr, flush=True)
        rows.append(scale_row(p))
    rows.append(_mean(rows, (*SCALES, "cost_min")))
    out = ["| trial | " + " | ".join(f"gyroscopes x {s:g}" for s in SCALES) + " | scale of least graph cost |",
           "|---|" + "---|" * (len(SCALES) + 1)]
    for r in rows:
        out.append(f"| {r['trial']} | " + " | ".join(f"{r[s]:.3f}" for s in SCALES) + f" | {r['cost_min']:.4f} |")
    return "\n".join(out) + "\n"


def lever_table(paths: Sequence[Path]) -> str:
    rows = []
    for p in paths:
        print(f"lever arms: {p.name} ...", file=sys.stderr, flush=True)
        rows.append(lever_row(p))
    rows.append(_mean(rows, ("given", "estimate", "off", "acc", "err", "unc", "err_dfjimu")))
    out = ["| trial | graph, rig lever arms | graph, identified lever arms | graph, no joint-centre factor | "
           "graph, rig lever arms, no accelerometer biases (`acc_bias=\"off\"`) | "
           "identified centre - rig's (mm) | its uncertainty (mm) | dfjimu `estimate_lever_arms` - rig's (mm) |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['trial']} | {r['given']:.3f} | {r['estimate']:.3f} | {r['off']:.3f} | {r['acc']:.3f} | "
                   f"{1e3 * r['err']:.1f} | "
                   f"{1e3 * r['unc']:.1f} | {1e3 * r['err_dfjimu']:.1f} |")
    return "\n".join(out) + "\n"


def bias_table(paths: Sequence[Path], segment: float) -> str:
    rows = []
    for p in paths:
        print(f"bias segments: {p.name} ...", file=sys.stderr, flush=True)
        rows.append(bias_row(p, segment))
    out = ["| trial | segments | bias std, whole trial (deg/s) | largest spread of the segment biases (deg/s) | "
           "segment - whole, median / max (in segment std) | RMSE whole trial | RMSE segment-wise |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['trial']} | {r['segments']} | {np.degrees(r['std_all']):.4f} | "
                   f"{np.degrees(r['range']):.3f} | "
                   f"{r['z_median']:.1f} / {r['z_max']:.1f} | {r['whole']:.3f} | {r['segmented']:.3f} |")
    m = _mean(rows, ("whole", "segmented"))
    out.append(f"| **mean** | | | | | {m['whole']:.3f} | {m['segmented']:.3f} |")
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.joint_graph_rig", description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=None, help="shared directory (default: $IMUJOINT_SHARED or ../shared)")
    ap.add_argument("--segment", type=float, default=30.0, help="segment length of the bias study, s (default 30)")
    ap.add_argument("--out", default=None, help="markdown file to write")
    args = ap.parse_args(argv)
    if not args.segment > 0:
        print(f"error: expected --segment > 0 s, got {args.segment}", file=sys.stderr)
        return 2
    paths = cli_trial_paths(args.shared)
    if not paths:
        return 2
    timing = timing_table(paths)
    scale = scale_table(paths)
    lev = lever_table(paths)
    bias = bias_table(paths, args.segment)
    print(timing + "\n" + scale + "\n" + lev + "\n" + bias)
    if args.out:
        cmd = "python -m eval.joint_graph_rig" + (f" --shared {args.shared}" if args.shared else "") + (
            f" --segment {args.segment:g}" if args.segment != 30.0 else "") + f" --out {args.out}"
        atomic_write_text(args.out,
            "# The joint graph on the rig: timing, gyroscope scale, lever arms, bias\n\n"
            f"Generated by `{cmd}`; do not edit by hand.\n\n"
            + re.sub(r":\w+:`", "`", "\n\n".join(__doc__.split("\n\n")[1:3]).replace("``", "`")) + "\n\n"
            "## Timing: the reference's clock and the two IMUs\n\nHinge-angle RMSE (deg, offset removed) of the "
            "graph against the reference aligned with one constant lag and with the lag growing linearly (the "
            "default of `eval.alignment`):\n\n" + timing
            + "\n## Gyroscope scale\n\nHinge-angle RMSE (deg, offset removed) with both gyroscopes scaled:\n\n"
            + scale + "\n## Lever arms withheld\n\nHinge-angle RMSE (deg, offset removed); joint-centre distance up to "
            "the "
            "shift along the axis:\n\n" + lev
            + f"\n## Gyroscope bias: one constant per trial or per {args.segment:g} s segment\n\n"
            "Segment-wise: every segment solved as its own recording (its own constant biases and hinge offset); "
            "`segment - whole`: the difference of the bias estimates per component in units of the segment's bias "
            "std from the marginals.\n\n" + bias)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
