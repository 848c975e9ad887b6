"""Evaluation of hinge-axis identification (:func:`estimators.estimate_hinge_axes`) against truth and a peer.

Realistic case: every sensor is remounted by a seeded random rotation
(:func:`remount`: its raw signals, its reference orientation and its axis turned
into the new sensor frame), so that the sensor axes carry no hint, and the axes are
estimated with none given.

- Rig (1-DOF trials of Weygers & Kok 2020): error of each axis against the reference
  axes, the principal axes of the aligned optical relative rotation
  (:func:`reference_axes`); the peer ``qmt.jointAxisEstHingeOlsson`` on the same
  remounted data; end to end, the hinge-angle RMSE of the ``HeadingSmoother`` with the
  estimated axes against the one with the reference axes.
- Simulation (:func:`sim.simulate`, the paper's noise levels): error against the
  true axes vs recording length and vs motion richness (``MotionParams.rotation_scale``),
  with the predicted uncertainty beside the observed error.

Run ``python -m eval.axes [--shared PATH] [--seeds N] --out docs/axes.md --plot docs/img/axes_simulation.png``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import imujoint
import sim
from estimators.axes import angle_between_deg, estimate_hinge_axes, hinge_axes, sign_convention
from eval.alignment import align_reference
from eval.metrics import rmse_deg
from eval.rig import MethodUnavailable, cli_trial_paths
from imujoint import Recording, Truth
from imujoint import quat as Q
from imujoint.angles import joint_angle
from imujoint.io import atomic_write_text

__all__ = [
    "remount",
    "random_mounting",
    "reference_axes",
    "axis_error_deg",
    "qmt_axes",
    "remounted_trial",
    "rig_trial",
    "sim_axes",
    "sim_study",
    "sim_tables",
    "plot_sim",
    "main",
]

Array = NDArray[np.float64]

#: Recording lengths (s) of the simulation table.
LENGTHS_S = (5.0, 10.0, 30.0, 60.0)
#: Motion richness levels (``MotionParams.rotation_scale``) of the simulation table.
RICHNESS = (1.0, 0.5, 0.2, 0.1, 0.0)


def random_mounting(seed: int) -> tuple[Array, Array]:
    """Two uniformly random rotations (4,), (4,) from ``seed``: the remounting of sensor 1 and sensor 2."""
    r = Q.random(2, np.random.default_rng(np.random.SeedSequence([20261215, int(seed)])))
    return r[0], r[1]


def remount(rec: Recording, r1: ArrayLike, r2: ArrayLike) -> Recording:
    """``rec`` as if sensor i were mounted turned by ``r_i`` (new frame -> old frame), (4,).

    Raw signals and axes become ``conj(r_i) v r_i`` (new coordinates), reference
    orientations ``truth.quat_i * r_i``; fused orientations and bias estimates are
    dropped (orient the result again). ``truth.angle`` is kept (the hinge angle does
    not depend on how a sensor sits on its segment up to a constant; recompute it for
    new axes with :func:`imujoint.angles.joint_angle`).
    """
    kw: dict[str, Any] = {"quat1": None, "quat2": None, "bias1": None, "bias2": None}
    for i, r in ((1, np.asarray(r1, dtype=float)), (2, np.asarray(r2, dtype=float))):
        for f in ("gyr", "acc", "mag"):
            v = getattr(rec, f"{f}{i}")
            if v is not None:
                kw[f"{f}{i}"] = Q.rotate(Q.conj(r), v)
        a = getattr(rec, f"axis{i}")
        kw[f"axis{i}"] = None if a is None else Q.rotate(Q.conj(r), a)
    tr = rec.truth
    if tr is not None:
        kw["truth"] = Truth(angle=tr.angle, delta=None, axis_inclination=tr.axis_inclination,
                            quat1=None if tr.quat1 is None else Q.mul(tr.quat1, r1),
                            quat2=None if tr.quat2 is None else Q.mul(tr.quat2, r2))
    return rec.replace(**kw)


def reference_axes(rec: Recording) -> tuple[Array, Array]:
    """Principal axes of the relative rotation of the reference orientations (``truth.quat1/quat2``), by the
    sign convention of :func:`estimators.axes.sign_convention`."""
    if rec.truth is None or rec.truth.quat1 is None or rec.truth.quat2 is None:
        raise ValueError("reference_axes: expected truth.quat1 and truth.quat2")
    j1, j2, used = hinge_axes(rec.truth.quat1, rec.truth.quat2, [1.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    if used == 0:
        raise ValueError("reference_axes: the reference turns too little to define the axes")
    return sign_convention(j1, j2)


def axis_error_deg(est: ArrayLike, ref: ArrayLike, signed: bool = False) -> float:
    """Angle (deg) between an estimated and a reference axis; up to sign unless ``signed``."""
    e = angle_between_deg(est, ref)
    return e if signed else min(e, 180.0 - e)


def qmt_axes(rec: Recording) -> tuple[Array, Array]:
    """The peer ``qmt.jointAxisEstHingeOlsson(acc1, acc2, gyr1, gyr2)`` (default settings) on ``rec``'s raw
    signals (dropout rows left out); its axes follow no sign convention."""
    try:
        import qmt
    except ImportError as e:
        raise MethodUnavailable(f"qmt is not installed ({e}); pip install qmt to run the peer") from e
    rec.require("gyr1", "gyr2", "acc1", "acc2", who="qmt.jointAxisEstHingeOlsson")
    sig = [np.asarray(getattr(rec, f)) for f in ("acc1", "acc2", "gyr1", "gyr2")]
    ok = np.all([np.isfinite(s).all(axis=1) for s in sig], axis=0)
    with contextlib.redirect_stdout(io.StringIO()):  # qmt prints its Gauss-Newton steps
        j1, j2 = qmt.jointAxisEstHingeOlsson(*[np.ascontiguousarray(s[ok]) for s in sig])
    return np.asarray(j1, dtype=float).reshape(3), np.asarray(j2, dtype=float).reshape(3)


def remounted_trial(path: str | Path, seed: int) -> tuple[Recording, Array, Array, NDArray[np.bool_]]:
    """A rig trial aligned to its reference, remounted by :func:`random_mounting` ``(seed)``, without axes; its
    reference axes (:func:`reference_axes`) and the mask of scored samples (no reference glitch)."""
    rec = imujoint.io.load(Path(path))
    aligned, al = align_reference(rec)
    moved = remount(aligned, *random_mounting(seed))
    ref1, ref2 = reference_axes(moved)
    return moved.replace(axis1=None, axis2=None), ref1, ref2, al.mask


def rig_trial(path: str | Path, seed: int) -> dict[str, Any]:
    """One remounted rig trial: axis errors (deg) of ``gyro``, ``orientation`` and the peer, the predicted
    uncertainty, and the HeadingSmoother hinge-angle RMSE (deg, offset removed) with the estimated
    and with the reference axes."""
    from estimators import HeadingSmoother

    moved, ref1, ref2, scored = remounted_trial(path, seed)
    oriented = imujoint.orient(moved, "vqf6d")
    assert oriented.truth is not None and oriented.truth.quat1 is not None and oriented.truth.quat2 is not None
    true_angle = joint_angle(oriented.truth.quat1, oriented.truth.quat2, ref1, ref2)
    mask = scored & np.isfinite(true_angle)
    row: dict[str, Any] = {"trial": Path(path).stem, "seed": seed, "duration_s": float(moved.t[-1] - moved.t[0])}
    g1, g2, ginfo = estimate_hinge_axes(oriented, "gyro")
    o1, o2, _ = estimate_hinge_axes(oriented, "orientation")
    row["gyro"] = (axis_error_deg(g1, ref1, True), axis_error_deg(g2, ref2, True))
    row["orientation"] = (axis_error_deg(o1, ref1, True), axis_error_deg(o2, ref2, True))
    row["uncertainty_gyro"] = ginfo["uncertainty_deg"]
    row["warnings"] = ginfo["warnings"]
    try:
        p1, p2 = qmt_axes(oriented)
        row["qmt"] = (axis_error_deg(p1, ref1), axis_error_deg(p2, ref2))
    except MethodUnavailable:
        row["qmt"] = (math.nan, math.nan)
    hs = HeadingSmoother()
    for name, (a1, a2) in (("reference", (ref1, ref2)), ("gyro", (g1, g2)), ("orientation", (o1, o2))):
        ang = hs.run(oriented.replace(axis1=a1, axis2=a2)).angle
        row[f"rmse_{name}"] = rmse_deg(ang, true_angle, mask=mask, remove_mean=True)
    return row


def sim_axes(duration: float, richness: float, seed: int, *, peer: bool = True, scenario: str = "finger",
             ej_deg: float = 0.0) -> dict[str, Any]:
    """One remounted simulation (paper noise, no orientation fusion, motion ``jitter=0.3``): axis errors
    (deg, ``gyro`` signed, ``qmt`` up to sign), predicted uncertainty (deg) and warnings. ``ej_deg``: the
    joint-constraint violation of :func:`sim.simulate` (the true axes are then the nominal hinge's)."""
    mp = dataclasses.replace(sim.motion.SCENARIOS[scenario], rotation_scale=richness, jitter=0.3)
    rec = sim.simulate(scenario=scenario, ej_deg=ej_deg, seed=seed, orientation=None, disturbance=None,
                       duration=duration, warmup=0.0, motion=mp)
    moved = remount(rec, *random_mounting(seed))
    t1, t2 = sign_convention(moved.axis1, moved.axis2)
    moved = moved.replace(axis1=None, axis2=None)
    a1, a2, info = estimate_hinge_axes(moved, "gyro")
    out = {"gyro": (axis_error_deg(a1, t1, True), axis_error_deg(a2, t2, True)),
           "uncertainty": info["uncertainty_deg"], "warnings": info["warnings"]}
    if peer:
        try:
            p1, p2 = qmt_axes(moved)
            out["qmt"] = (axis_error_deg(p1, t1), axis_error_deg(p2, t2))
        except MethodUnavailable:
            out["qmt"] = (math.nan, math.nan)
    return out


#: Simulation families of the third table: label -> (scenario, EJ deg), 22 s, richness 1.
FAMILIES = {"finger": ("finger", 0.0), "knee": ("knee", 0.0), "finger, EJ 1 deg": ("finger", 1.0),
            "finger, EJ 2 deg": ("finger", 2.0)}


def sim_study(seeds: int = 10, progress: bool = False) -> dict[str, list[tuple[Any, list[dict[str, Any]]]]]:
    """:func:`sim_axes` rows, ``seeds`` runs per cell: ``{"length": [(s, rows), ...], "richness": [...],
    "family": [(label, rows), ...]}`` (length at richness 1, richness at 22 s, families of :data:`FAMILIES`)."""
    out: dict[str, list[tuple[Any, list[dict[str, Any]]]]] = {"length": [], "richness": [], "family": []}
    cells = [("length", d, (d, 1.0, "finger", 0.0)) for d in LENGTHS_S]
    cells += [("richness", r, (22.0, r, "finger", 0.0)) for r in RICHNESS]
    cells += [("family", label, (22.0, 1.0, sc, ej)) for label, (sc, ej) in FAMILIES.items()]
    for what, x, (dur, rich, sc, ej) in cells:
        if progress:
            print(f"simulation: {what} {x} ...", file=sys.stderr, flush=True)
        out[what].append((x, [sim_axes(dur, rich, seed, scenario=sc, ej_deg=ej) for seed in range(seeds)]))
    return out


def _errors(rows: Sequence[dict[str, Any]], key: str) -> Array:
    return np.array([r[key] for r in rows], dtype=float).reshape(-1)


def sim_tables(study: dict[str, list[tuple[float, list[dict[str, Any]]]]]) -> str:
    """Markdown tables of :func:`sim_study`: axis error vs recording length and vs richness."""
    lines = []
    head = ("| {what} | mean error (deg) | max error (deg) | RMS error (deg) | RMS predicted uncertainty (deg) | "
            "errors > 90 deg | qmt mean (deg) | qmt max (deg) | runs with a warning |\n" + "|---" * 9 + "|")
    for what, cells in study.items():
        lines.append(head.format(what="length (s)" if what == "length" else what))
        for x0, rows in cells:
            x = f"{x0:g}" if isinstance(x0, float) else str(x0)
            err, unc, peer = _errors(rows, "gyro"), _errors(rows, "uncertainty"), _errors(rows, "qmt")
            unc_txt = f"{np.sqrt(np.mean(unc**2)):.3f}" if np.isfinite(unc).all() else "inf (a sensor at rest)"
            warned = sum(1 for r in rows if r["warnings"])
            lines.append(f"| {x} | {err.mean():.3f} | {err.max():.3f} | {np.sqrt(np.mean(err**2)):.3f} | "
                         f"{unc_txt} | {int(np.sum(err > 90.0))}/{err.size} | {np.nanmean(peer):.3f} | "
                         f"{np.nanmax(peer):.3f} | {warned}/{len(rows)} |")
        lines.append("")
    return "\n".join(lines)


def plot_sim(study: dict[str, list[tuple[float, list[dict[str, Any]]]]], path: str | Path) -> Path:
    """Figure of :func:`sim_study`: mean and max axis error (ours, qmt) and the RMS predicted uncertainty
    against recording length and against richness (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eval.plots import save_figure

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, what in zip(axes, ("length", "richness")):
        cells = study[what]
        x = np.array([c[0] for c in cells])
        for key, label, style, color in (("gyro", "estimate_hinge_axes", "o-", "C0"),
                                         ("qmt", "qmt Olsson (up to sign)", "s--", "C1")):
            e = [_errors(rows, key) for _, rows in cells]
            ax.plot(x, [v.mean() for v in e], style, color=color, label=f"{label}, mean")
            ax.plot(x, [v.max() for v in e], style, color=color, alpha=0.4, label=f"{label}, max")
        unc = [np.sqrt(np.mean(_errors(rows, "uncertainty") ** 2)) for _, rows in cells]
        ax.plot(x, unc, "k:", label="predicted uncertainty (RMS)")
        ax.set_yscale("log")
        ax.set_ylim(1e-3, 200)
        ax.set_xlabel("recording length (s)" if what == "length" else "richness (rotation_scale), 22 s")
        ax.set_ylabel("axis error (deg)")
        ax.grid(True, which="both", alpha=0.3)
    axes[1].invert_xaxis()
    axes[0].legend(fontsize=7)
    fig.suptitle("Hinge-axis identification, simulation with every sensor remounted (paper noise levels)")
    fig.tight_layout()
    return save_figure(fig, path)


def rig_table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown table of :func:`rig_trial` rows (errors in deg) with a mean and a max row."""
    out = ["| trial | gyro axis1 | gyro axis2 | predicted uncertainty axis1 / axis2 | orientation axis1 | "
           "orientation axis2 | qmt axis1 | qmt axis2 | RMSE reference axes | RMSE gyro axes | RMSE orientation axes |",
           "|---|" + "---|" * 10]

    def line(label: str, get: Callable[[str, int | None], float]) -> str:
        return (f"| {label} | {get('gyro', 0):.2f} | {get('gyro', 1):.2f} | {get('uncertainty_gyro', 0):.2f} / "
                f"{get('uncertainty_gyro', 1):.2f} | {get('orientation', 0):.2f} | {get('orientation', 1):.2f} | "
                f"{get('qmt', 0):.2f} | {get('qmt', 1):.2f} | {get('rmse_reference', None):.3f} | "
                f"{get('rmse_gyro', None):.3f} | {get('rmse_orientation', None):.3f} |")

    for r in rows:
        out.append(line(r["trial"], lambda k, i, r=r: r[k] if i is None else r[k][i]))
    for agg, fn in (("mean", np.nanmean), ("max", np.nanmax)):
        out.append(line(f"**{agg}**", lambda k, i, fn=fn: float(fn([r[k] if i is None else r[k][i] for r in rows]))))
    return "\n".join(out)


_DOC = """# Joint-axis identification

Generated by `{command}`; do not edit by hand.

`estimators.estimate_hinge_axes(rec, method="auto" | "gyro" | "orientation") -> (axis1, axis2, info)`
identifies the hinge axes in both sensor frames (module `estimators/axes.py`, which states the
mathematics):

- **gyro** (the default of `auto` when both gyroscopes are present): the constraint
  `|j1 x w1| = |j2 x w2|` on the raw gyroscopes, in chord form (exact for delta-angle samples), solved
  by Huber-robust nonlinear least squares on the unit spheres from ten deterministic starts (a linear
  relaxation and the pairs of sensor axes), no guess needed: a compiled Levenberg-Marquardt
  (`estimators/axes_kernels.py`), or with `solver="reference"` the same residual and Jacobian through
  `scipy.optimize.least_squares` (the two agree to 1e-6 rad, tested). The relative
  sign comes from the data (the phase of the perpendicular rates turns at the hinge rate only with
  consistent signs; in planar motion the accelerometers decide), the global sign by convention: the
  component of largest magnitude of `axis1` is positive.
- **orientation**: the principal axis of the relative orientation after a `HeadingSmoother` run with the
  gyro estimate (the method of `RelativeSmoother`).
- `info`: `residual_rms` (rad/s), `excitation` (rad/s), `uncertainty_deg` per axis (a sandwich
  covariance with the robust weights and the residuals' serial correlation), `warnings` (a segment at
  rest, too little joint motion, motion about the axis only / the axis always vertical, a weak or
  contradictory sign decision, a poorly determined axis).

Where it is used: `imujoint estimate ... --axis1 auto --axis2 auto` (also the default when a file has
no axes) prints the axes, their uncertainty and the quality figures, and writes them under `"axes"`
into the sidecar `OUT.json`; every estimator made by `estimators.registry.make` (the command line, the
evaluations, the studies) identifies the axes first when a `Recording` has none
(`estimators.AxesFirst`) and reports them in `Estimate.info["identified_axes"]`.

Peer: `qmt.jointAxisEstHingeOlsson(acc1, acc2, gyr1, gyr2)` (Olsson et al. 2020: the same gyroscope
residual plus an accelerometer residual, Gauss-Newton from one start and its sign flip), default settings,
on the same data. Its axes have no sign convention, so its errors are up to sign; ours are signed (a
wrong relative or global sign would count as an error near 180 deg). Speed: `benchmarks/bench_axes.py`
([axes_speed.md](axes_speed.md): the compiled fit against the scipy reference, its share of a joint-graph
run, and against the peer).

## Rig, every sensor remounted

The five `data_1D_*` trials (Weygers & Kok 2020), reference aligned by `eval.alignment`; then each sensor
remounted by a seeded random rotation (`eval.axes.random_mounting(k)` for trial k: raw signals and
reference orientation turned into the new sensor frame), so that the sensor axes carry no hint; no axes
given. Reference axes: the principal axes of the aligned optical relative rotation
(`eval.axes.reference_axes`). Errors in deg. RMSE: hinge angle of the `HeadingSmoother` (vqf 6D
orientations of the remounted signals) against the optical angle with the reference axes, deg, mean
offset removed (the angle's zero depends on the axes), glitch samples excluded.

{rig}

Targets (issue 10): axis error mean <= 0.7 deg and max <= 2 deg per sensor, better than the peer on
the mean, and a hinge-angle RMSE at most 0.05 deg (mean of trials) above the one with the reference
axes. Read the mean and max rows above against them. The predicted uncertainty is smaller than the
observed error on the rig: the reference axes are themselves estimates, and the rig is not an exact
hinge; in simulation (below) the prediction matches the scatter.

## Simulation

`sim.simulate` (finger scenario, the paper's IMU noise and bias levels, `jitter=0.3` so that every seed
has its own motion), each sensor remounted by `random_mounting(seed)`, {seeds} seeds per row, gyro
method. Errors against the true axes in deg, signed (a sign error counts as up to 180 deg; "errors > 90
deg" counts those and unidentifiable axes); qmt up to sign. Richness: `MotionParams.rotation_scale`, the
amplitude of segment 1's rotation beyond the hinge
(1 the reference; 0: segment 1 does not turn and the axis stays vertical, sensor 1 at rest). Rows
with a warning show how the warnings follow the excitation. Target: <= 0.5 deg at the paper's noise levels.
Families (22 s, richness 1): the knee scale (ten times the accelerations), and the joint-constraint
violation EJ of the paper's sensitivity study (segment 2 also turns about the 2nd and 3rd joint axes by
sinusoids whose amplitudes sum to EJ; the true axes are the nominal hinge's, so part of that error is the
definition of "the" axis of a joint that is not a hinge). The knee has the finger's rotations (only the
translations are ten times larger), so the gyroscope fit is the same there; the peer's accelerometer
residual sees the larger lever-arm accelerations.

{sim}
{figure}
Reading the simulation: with normal noise the data mostly choose the largest thresholds
(`info["huber_k"]` 3 robust stds or plain least squares), and the result is then close to that of the
peer, which minimises the same gyroscope residual; the rig's heavier-tailed
residuals choose the smaller Huber thresholds, where the robust fit beats the peer. The predicted
uncertainty follows the observed RMS error while the motion is rich; with little rotation beyond the
hinge both grow and the warnings fire. With segment 1 at rest (richness 0) its axis is not
identifiable from the gyroscopes: the estimate reports `uncertainty_deg` inf and warns. The peer
keeps about a degree there only because the axis is then vertical and its accelerometer residual
(the specific force along the axis is equal in both sensors) ties axis1 to gravity.
"""


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: print the tables; with ``--out`` also write the document."""
    ap = argparse.ArgumentParser(prog="python -m eval.axes", description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=None, help="shared directory (default: $IMUJOINT_SHARED or <repo>/../shared)")
    ap.add_argument("--seeds", type=int, default=10, help="simulation runs per table cell (default 10)")
    ap.add_argument("--out", default=None, help="markdown file to write (e.g. docs/axes.md)")
    ap.add_argument("--plot", default=None, help="PNG of the simulation tables (e.g. docs/img/axes_simulation.png)")
    args = ap.parse_args(argv)
    paths = cli_trial_paths(args.shared)
    if not paths:
        return 2
    rows = []
    for k, p in enumerate(paths):
        print(f"rig: {p.name} ...", file=sys.stderr, flush=True)
        rows.append(rig_trial(p, seed=k))
    rig = rig_table(rows)
    study = sim_study(args.seeds, progress=True)
    simt = sim_tables(study)
    print(rig + "\n\n" + simt)
    if args.plot:
        print(f"wrote {plot_sim(study, args.plot)}", file=sys.stderr)
    if args.out:
        cmd = "python -m eval.axes" + (f" --shared {args.shared}" if args.shared else "") + (
            f" --seeds {args.seeds}" if args.seeds != 10 else "") + f" --out {args.out}" + (
            f" --plot {args.plot}" if args.plot else "")
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig = ""
        if args.plot:
            rel = Path(os.path.relpath(Path(args.plot).resolve(), out.resolve().parent)).as_posix()
            fig = f"![axis error vs length and richness]({rel})\n"
        atomic_write_text(out, _DOC.format(command=cmd, rig=rig, sim=simt, seeds=args.seeds, figure=fig))
        print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
