"""Where the rig's hinge-angle error comes from, and what heading correction can reach there.

A heading correction changes the hinge angle only through the vertical
component of the joint axis: turning sensor 2 by ``d delta`` about the vertical
turns the relative orientation by ``d delta * j_z`` about the joint axis. So the
heading offset matters where the axis is steep, and there the hinge constraint
says least about it. This module measures, on the aligned rig trials:

- the offset-removed joint-angle error in bins of joint-axis inclination for
  the batch smoother, qmt and the oracle (the reference's own heading offset);
- **interpolation bounds**: the reference heading offset given exactly wherever
  the axis is more than ``thr`` degrees from vertical and interpolated linearly
  in between, the best any estimator can do that learns the offset only there
  (on 6D orientations the gyroscope odometry of :mod:`factors.odometry` is zero,
  so linear interpolation is what the drift model does);
- the error of the hinge constraint's own heading measurement (eq. 8) against
  the reference offset, per inclination bin: bias and spread;
- the relative tilt error of the two orientations (horizontal part of the
  difference of their errors against the reference), which biases eq. (8) on an
  inclined axis by about ``tilt * j_z / |h|`` and which no heading estimate removes.

Run ``python -m eval.rig_bounds [--shared PATH] [--out docs/rig_bounds.md]
[--plot docs/img/rig_error_by_inclination.png]``.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from estimators.registry import make
from eval.alignment import AlignmentParams
from eval.metrics import angle_error, rmse_deg
from eval.plots import save_figure
from eval.plots_heading import binned_rms
from eval.rig import ORIENTATION, MethodUnavailable, cli_trial_paths, prepare_trial, qmt_delta, reference_delta
from factors.drift import Q_DELTA_ODOMETRY
from imujoint import Recording
from imujoint import quat as Q
from imujoint.angles import axes_in_earth, heading_offset, joint_angle
from imujoint.io import atomic_write_text
from imujoint.orientation import heading_difference

__all__ = ["INCLINATION_BINS_DEG", "BOUND_THRESHOLDS_DEG", "oriented_trial", "inclination_bias_fit",
           "heading_estimates", "with_reference_tilt", "interpolated_reference_delta", "raw_hinge_error",
           "relative_tilt_rms", "trial_bounds", "format_bounds", "plot_bounds", "main"]

Array = NDArray[np.float64]

#: Bins of the joint-axis inclination, deg from vertical (0: axis vertical).
INCLINATION_BINS_DEG: tuple[float, ...] = (0.0, 30.0, 45.0, 60.0, 75.0, 90.01)
#: Interpolation bounds: the reference offset is known where the axis is more than this far from vertical, deg.
BOUND_THRESHOLDS_DEG: tuple[float, ...] = (75.0, 60.0, 45.0, 30.0)


def oriented_trial(path: str | Path, params: AlignmentParams | None = None) -> tuple[Recording, NDArray[np.bool_]]:
    """A rig trial with the aligned reference and vqf 6D orientations, and the mask of scored samples (N,).

    The same steps as :func:`eval.rig.evaluate_trial` (:func:`eval.rig.prepare_trial`).
    """
    _, _, oriented, mask = prepare_trial(path, ORIENTATION, params)
    return oriented, mask


def _tilt_regressor(rec: Recording) -> tuple[Array, Array]:
    """``|h|`` and ``s = |j_z| / |h|`` (N,) of sensor 1's joint axis in E1 (``|h|`` floored at 1e-3 in ``s``)."""
    j1e = Q.rotate(rec.quat1, rec.axis1)
    h = np.hypot(j1e[:, 0], j1e[:, 1])
    return h, np.abs(j1e[:, 2]) / np.maximum(h, 1e-3)


def inclination_bias_fit(rec: Recording, mask: NDArray[np.bool_]) -> tuple[float, float]:
    """Least-squares fit ``c0 + c1 s`` (rad) of the error of eq. (8) against the reference offset.

    ``s = |j_z| / |h|`` of sensor 1's axis (the tilt-induced bias grows like it), fitted
    over the scored samples with ``|h| > 0.5``. A fit *to the reference*: an upper bound
    for what modelling this bias could give, not an estimator.
    """
    j1e, j2e = axes_in_earth(rec.quat1, rec.quat2, rec.axis1, rec.axis2)
    h, s = _tilt_regressor(rec)
    e = Q.wrap_to_pi(heading_offset(j1e, j2e) - reference_delta(rec))
    m = mask & (h > 0.5) & np.isfinite(e)
    c, *_ = np.linalg.lstsq(np.column_stack([np.ones(m.sum()), s[m]]), e[m], rcond=None)
    return float(c[0]), float(c[1])


def heading_estimates(rec: Recording, mask: NDArray[np.bool_]) -> dict[str, Array]:
    """Heading offsets (N,) rad of the methods compared per bin.

    ``smoother`` (registered defaults), ``smoother_debiased`` (the same smoother, odometry off, on
    sensor-2 orientations turned by ``-c1 s`` so that eq. (8) loses the bias of
    :func:`inclination_bias_fit`; its offset then corrects the original orientations),
    ``qmt`` (if installed) and ``oracle`` (:func:`eval.rig.reference_delta`).
    """
    out = {"smoother": make("smoother").run(rec).delta}
    _, c1 = inclination_bias_fit(rec, mask)
    _, s = _tilt_regressor(rec)
    turned = rec.replace(quat2=Q.mul(Q.rot_z(-c1 * np.nan_to_num(s)), rec.quat2))
    # odometry off, as the turn is not a motion the gyroscopes saw, with the drift noise of the default (which
    # uses odometry; on 6D orientations the odometry is ~0, so this is the default smoother on other inputs)
    out["smoother_debiased"] = make("smoother", gyro_odometry="off", q_delta=Q_DELTA_ODOMETRY).run(turned).delta
    try:
        out["qmt"] = qmt_delta(rec)
    except MethodUnavailable:
        pass
    out["oracle"] = reference_delta(rec)
    return out


def interpolated_reference_delta(rec: Recording, known: NDArray[np.bool_]) -> Array:
    """The reference heading offset (N,) rad where ``known``, linear interpolation in time elsewhere.

    Interpolates the unwrapped offset (constant beyond the first/last known sample);
    raises ValueError if no sample is known.
    """
    d = reference_delta(rec)
    k = np.asarray(known, dtype=bool) & np.isfinite(d)
    if not k.any():
        raise ValueError("interpolated_reference_delta: expected at least one known sample with a reference, got none")
    du = np.unwrap(d[k])
    return Q.wrap_to_pi(np.interp(rec.t, rec.t[k], du))


def raw_hinge_error(rec: Recording, mask: NDArray[np.bool_],
                    bins_deg: Sequence[float] = INCLINATION_BINS_DEG) -> list[dict[str, float]]:
    """Error of eq. (8) (heading offset of the projected joint axes) against the reference offset, per bin.

    Returns one dict per bin: ``lo``, ``hi`` (deg from vertical), ``fraction`` of the
    scored samples, ``mean`` and ``std`` of the wrapped error, deg.
    """
    j1e, j2e = axes_in_earth(rec.quat1, rec.quat2, rec.axis1, rec.axis2)
    e = np.degrees(Q.wrap_to_pi(heading_offset(j1e, j2e) - reference_delta(rec)))
    inc = np.degrees(rec.truth.axis_inclination)
    out = []
    for lo, hi in zip(bins_deg[:-1], bins_deg[1:]):
        m = mask & (inc >= lo) & (inc < hi) & np.isfinite(e)
        out.append({"lo": float(lo), "hi": float(hi), "fraction": float(m.sum() / max(mask.sum(), 1)),
                    "mean": float(np.mean(e[m])) if m.any() else math.nan,
                    "std": float(np.std(e[m])) if m.any() else math.nan})
    return out


def relative_tilt_rms(rec: Recording, mask: NDArray[np.bool_]) -> float:
    """RMS (deg) of the relative tilt error of the two orientations against the reference, its mean removed.

    ``e_i`` = rotation vector of ``quat_i * truth.quat_i^-1`` (the error of orientation i
    in its earth frame); the horizontal part of ``e_2 - e_1`` is the relative tilt error.
    """
    tr = rec.truth
    ok = mask & np.isfinite(tr.quat1).all(axis=1) & np.isfinite(tr.quat2).all(axis=1)
    e1 = Q.to_rotvec(Q.mul(rec.quat1[ok], Q.conj(tr.quat1[ok])))
    e2 = Q.to_rotvec(Q.mul(rec.quat2[ok], Q.conj(tr.quat2[ok])))
    rel = (e2 - e1)[:, :2]
    rel = rel - rel.mean(axis=0)
    return float(np.degrees(np.sqrt(np.mean(np.sum(rel * rel, axis=1)))))


def with_reference_tilt(rec: Recording, mask: NDArray[np.bool_]) -> Recording:
    """``rec`` with each orientation replaced by the reference turned by the orientation's heading error.

    ``quat_i = Rz(psi_i) truth.quat_i`` with ``psi_i`` the twist about the vertical of
    ``quat_i * truth.quat_i^-1``: the estimate's heading (so the same heading offset to
    find) with the reference's tilt. Rows outside ``mask`` or without a reference are
    dropouts (NaN); the gyroscope fields are dropped (they do not belong to these
    orientations).
    """
    tr = rec.truth
    ok = mask & np.isfinite(tr.quat1).all(axis=1) & np.isfinite(tr.quat2).all(axis=1)
    out = {}
    for name, q, r in (("quat1", rec.quat1, tr.quat1), ("quat2", rec.quat2, tr.quat2)):
        qq = np.full((rec.n, 4), np.nan)
        qq[ok] = Q.mul(Q.rot_z(heading_difference(q[ok], r[ok])), r[ok])
        out[name] = qq
    return rec.replace(**out, gyr1=None, gyr2=None, bias1=None, bias2=None)


def trial_bounds(path: str | Path, *, bins_deg: Sequence[float] = INCLINATION_BINS_DEG,
                 thresholds_deg: Sequence[float] = BOUND_THRESHOLDS_DEG,
                 params: AlignmentParams | None = None) -> dict[str, Any]:
    """Everything this module measures on one trial.

    Returns a dict: ``trial`` (file stem); ``rmse`` {method: offset-removed RMSE, deg};
    ``binned`` {method: (n_bins,) RMSE of the same errors per inclination bin, deg}
    (methods: those of :func:`heading_estimates` and ``smoother_rel``, the relative smoother)
    and ``fraction`` (n_bins,) of the scored samples per bin; ``bound``
    {threshold_deg: offset-removed RMSE of :func:`interpolated_reference_delta` with the
    offset known where the axis is more than the threshold from vertical, deg};
    ``raw`` (:func:`raw_hinge_error`); ``tilt_rms`` (:func:`relative_tilt_rms`, deg);
    ``reference_tilt_smoother``: offset-removed RMSE (deg) of the batch smoother on
    :func:`with_reference_tilt` (the heading problem alone).
    """
    rec, mask = oriented_trial(path, params)
    tr = rec.truth
    inc = tr.axis_inclination

    def err(delta: Array) -> Array:
        ang = joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2, delta=delta)
        return angle_error(ang, tr.angle, mask=mask, remove_mean=True)

    errs = {name: err(d) for name, d in heading_estimates(rec, mask).items()}
    # the relative smoother corrects more than heading: score its own angle
    errs["smoother_rel"] = angle_error(make("smoother_rel").run(rec).angle, tr.angle, mask=mask, remove_mean=True)
    # the same smoother (odometry off, its default drift noise) on orientations with the reference's tilt
    rt = with_reference_tilt(rec, mask)
    d_rt = make("smoother", gyro_odometry="off", q_delta=Q_DELTA_ODOMETRY).run(rt).delta
    e_rt = angle_error(joint_angle(rt.quat1, rt.quat2, rt.axis1, rt.axis2, delta=d_rt), tr.angle, mask=mask,
                       remove_mean=True)
    inc_deg = np.degrees(inc[mask])
    fraction = np.histogram(inc_deg, bins=np.asarray(bins_deg))[0] / max(inc_deg.size, 1)
    bound = {}
    for thr in thresholds_deg:
        known = mask & (np.degrees(inc) > thr)
        bound[float(thr)] = rmse_deg(err(interpolated_reference_delta(rec, known)), 0.0)
    return {
        "trial": Path(path).stem,
        "rmse": {k: rmse_deg(e, 0.0) for k, e in errs.items()},
        "binned": {k: binned_rms(e, inc, bins_deg) for k, e in errs.items()},
        "fraction": fraction,
        "bins_deg": tuple(float(b) for b in bins_deg),
        "bound": bound,
        "raw": raw_hinge_error(rec, mask, bins_deg),
        "tilt_rms": relative_tilt_rms(rec, mask),
        "reference_tilt_smoother": rmse_deg(e_rt, 0.0),
    }


def _bin_label(lo: float, hi: float) -> str:
    return f"{lo:g}-{min(hi, 90.0):g}"


def format_bounds(rows: Sequence[Mapping[str, Any]]) -> str:
    """Markdown tables of :func:`trial_bounds` rows (a mean row is added)."""
    if not rows:
        raise ValueError("format_bounds: expected at least one trial, got none")
    methods = list(rows[0]["rmse"])
    thr = list(rows[0]["bound"])
    bins = rows[0]["bins_deg"]
    f3 = lambda x: "n/a" if not math.isfinite(x) else f"{x:.3f}"  # noqa: E731
    head = ["trial", *methods, *[f"oracle known > {t:g} deg" for t in thr], "relative tilt error RMS",
            "smoother on the reference's tilt"]
    lines = ["Offset-removed hinge-angle RMSE (deg); the last columns are the interpolation bounds "
             "and the relative tilt error of the two orientations (RMS of its horizontal 2-vector, deg); the last, "
             "the batch smoother on the orientations' headings with the reference's tilt (the heading problem "
             "alone, deg).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join([r["trial"], *[f3(r["rmse"][m]) for m in methods],
                                        *[f3(r["bound"][t]) for t in thr], f"{r['tilt_rms']:.2f}",
                                        f3(r["reference_tilt_smoother"])]) + " |")
    mean = ["**mean**", *[f3(float(np.mean([r["rmse"][m] for r in rows]))) for m in methods],
            *[f3(float(np.mean([r["bound"][t] for r in rows]))) for t in thr],
            f"{np.mean([r['tilt_rms'] for r in rows]):.2f}",
            f3(float(np.mean([r["reference_tilt_smoother"] for r in rows])))]
    lines.append("| " + " | ".join(mean) + " |")
    labels = [_bin_label(lo, hi) for lo, hi in zip(bins[:-1], bins[1:])]
    lines += ["", "Joint-angle RMSE (deg) per bin of joint-axis inclination (deg from vertical; row `share`: "
              "the fraction of the scored samples in the bin), each method's offset removed over the whole trial:", "",
              "| trial | method | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(labels)]
    for r in rows:
        lines.append(f"| {r['trial']} | share | " + " | ".join(f"{100 * x:.0f} %" for x in r["fraction"]) + " |")
        for m in methods:
            lines.append(f"| | {m} | " + " | ".join(f3(x) for x in r["binned"][m]) + " |")
    lines += ["", "Error of the hinge constraint's heading measurement, eq. (8), against the reference offset "
              "per inclination bin: mean / std (deg):", "",
              "| trial | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for r in rows:
        lines.append(f"| {r['trial']} | " + " | ".join(
            "n/a" if not math.isfinite(b["mean"]) else f"{b['mean']:+.2f} / {b['std']:.2f}" for b in r["raw"]) + " |")
    return "\n".join(lines) + "\n"


def plot_bounds(rows: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """Per-trial joint-angle RMSE against axis inclination for every method, one panel per trial, PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(rows)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.6), sharey=True, constrained_layout=True, squeeze=False)
    for ax, r in zip(axes[0], rows):
        b = np.asarray(r["bins_deg"])
        c = 0.5 * (b[:-1] + np.minimum(b[1:], 90.0))
        for m, v in r["binned"].items():
            ax.plot(c, v, "o-", label=m)
        ax.set_title(r["trial"])
        ax.set_xlabel("axis inclination (deg from vertical)")
        ax.grid(True, alpha=0.3)
    axes[0][0].set_ylabel("hinge angle RMSE (deg)")
    axes[0][0].legend()
    return save_figure(fig, path)


_DOC_HEAD = """# Rig: where the hinge-angle error comes from

Generated by `{command}`; do not edit by hand. Background and conclusions:
[smoothers.md](smoothers.md#why-heading-correction-alone-misses-the-rig-targets). Same trials, alignment and
online orientations (vqf 6D, `vqf6d`) as the `vqf6d` tables of [realdata.md](realdata.md), which also shows
the smoothers on vqf's offline orientations.

Methods: `smoother` the batch `HeadingSmoother` (defaults); `smoother_rel` the batch
`RelativeSmoother` (heading and relative tilt, axes identified); `smoother_debiased` the
same after removing from eq. (8) the inclination-dependent bias `c1 |j_z| / |h|`
fitted to the reference (a cheat, to test whether that bias limits the angle);
`qmt` `qmt.headingCorrection` (1d_corr); `oracle` the reference's own heading
offset. "oracle known > T deg": the reference offset used wherever the joint axis is
more than T deg from vertical, linear interpolation in time in between.

"""


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: print the tables; ``--out`` writes the document, ``--plot`` the figure."""
    ap = argparse.ArgumentParser(prog="python -m eval.rig_bounds", description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=None, help="shared directory or the folder of the .mat files")
    ap.add_argument("--out", default=None, help="markdown file to write (e.g. docs/rig_bounds.md)")
    ap.add_argument("--plot", default=None, help="PNG to write (e.g. docs/img/rig_error_by_inclination.png)")
    args = ap.parse_args(argv)
    paths = cli_trial_paths(args.shared)
    if not paths:
        return 2
    rows = []
    for p in paths:
        print(f"measuring {p.name} ...", file=sys.stderr, flush=True)
        rows.append(trial_bounds(p))
    text = format_bounds(rows)
    print(text)
    if args.plot:
        print(f"wrote {plot_bounds(rows, args.plot)}", file=sys.stderr)
    if args.out:
        cmd = " ".join(["python -m eval.rig_bounds", *(["--shared", args.shared] if args.shared else []),
                        "--out", args.out, *(["--plot", args.plot] if args.plot else [])])
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        img = ""
        if args.plot and Path(args.plot).resolve().is_relative_to(out.parent.resolve()):
            rel = Path(args.plot).resolve().relative_to(out.parent.resolve())
            img = f"![hinge-angle error against axis inclination]({rel.as_posix()})\n\n"
        atomic_write_text(out, _DOC_HEAD.format(command=cmd) + img + text)
        print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
