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

Run ``python -m eval.axes [--shared PATH] [--seeds N] --out docs/axes.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import sys
import time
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

__all__ = [
    "remount",
    "random_mounting",
    "reference_axes",
    "axis_error_deg",
    "qmt_axes",
    "remounted_trial",
    "rig_trial",
    "sim_axes",
    "sim_tables",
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


def _timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def remounted_trial(path: str | Path, seed: int) -> tuple[Recording, Array, Array, NDArray[np.bool_]]:
    """A rig trial aligned to its reference, remounted by :func:`random_mounting` ``(seed)``, without axes; its
    reference axes (:func:`reference_axes`) and the mask of scored samples (no reference glitch)."""
    rec = imujoint.io.load(Path(path))
    aligned, al = align_reference(rec)
    moved = remount(aligned, *random_mounting(seed))
    ref1, ref2 = reference_axes(moved)
    return moved.replace(axis1=None, axis2=None), ref1, ref2, al.mask


def rig_trial(path: str | Path, seed: int) -> dict[str, Any]:
    """One remounted rig trial: axis errors (deg) of ``gyro``, ``orientation`` and the peer, their times (s),
    the predicted uncertainty, and the HeadingSmoother hinge-angle RMSE (deg, offset removed) with the estimated
    and with the reference axes."""
    from estimators import HeadingSmoother

    moved, ref1, ref2, scored = remounted_trial(path, seed)
    oriented = imujoint.orient(moved, "vqf6d")
    assert oriented.truth is not None and oriented.truth.quat1 is not None and oriented.truth.quat2 is not None
    true_angle = joint_angle(oriented.truth.quat1, oriented.truth.quat2, ref1, ref2)
    mask = scored & np.isfinite(true_angle)
    row: dict[str, Any] = {"trial": Path(path).stem, "seed": seed, "duration_s": float(moved.t[-1] - moved.t[0])}
    (g1, g2, ginfo), row["time_gyro"] = _timed(lambda: estimate_hinge_axes(oriented, "gyro"))
    (o1, o2, oinfo), row["time_orientation"] = _timed(lambda: estimate_hinge_axes(oriented, "orientation"))
    row["gyro"] = (axis_error_deg(g1, ref1, True), axis_error_deg(g2, ref2, True))
    row["orientation"] = (axis_error_deg(o1, ref1, True), axis_error_deg(o2, ref2, True))
    row["uncertainty_gyro"] = ginfo["uncertainty_deg"]
    row["warnings"] = ginfo["warnings"]
    try:
        (p1, p2), row["time_qmt"] = _timed(lambda: qmt_axes(oriented))
        row["qmt"] = (axis_error_deg(p1, ref1), axis_error_deg(p2, ref2))
    except MethodUnavailable:
        row["qmt"], row["time_qmt"] = (math.nan, math.nan), math.nan
    hs = HeadingSmoother()
    for name, (a1, a2) in (("reference", (ref1, ref2)), ("gyro", (g1, g2)), ("orientation", (o1, o2))):
        ang = hs.run(oriented.replace(axis1=a1, axis2=a2)).angle
        row[f"rmse_{name}"] = rmse_deg(ang, true_angle, mask=mask, remove_mean=True)
    return row


def sim_axes(duration: float, richness: float, seed: int, *, peer: bool = True) -> dict[str, Any]:
    """One remounted simulation (finger, paper noise, no orientation fusion): axis errors (deg) and uncertainty."""
    mp = sim.MotionParams(rotation_scale=richness, jitter=0.3)
    rec = sim.simulate(seed=seed, orientation=None, disturbance=None, duration=duration, warmup=0.0, motion=mp)
    moved = remount(rec, *random_mounting(seed))
    t1, t2 = sign_convention(moved.axis1, moved.axis2)
    moved = moved.replace(axis1=None, axis2=None)
    (a1, a2, info), el = _timed(lambda: estimate_hinge_axes(moved, "gyro"))
    out = {"gyro": (axis_error_deg(a1, t1, True), axis_error_deg(a2, t2, True)),
           "uncertainty": info["uncertainty_deg"], "warnings": info["warnings"], "time_gyro": el}
    if peer:
        try:
            (p1, p2), out["time_qmt"] = _timed(lambda: qmt_axes(moved))
            out["qmt"] = (axis_error_deg(p1, t1), axis_error_deg(p2, t2))
        except MethodUnavailable:
            out["qmt"], out["time_qmt"] = (math.nan, math.nan), math.nan
    return out


def _stats(rows: Sequence[dict[str, Any]], key: str) -> tuple[float, float]:
    v = np.array([r[key] for r in rows], dtype=float).reshape(-1)
    return float(np.nanmean(v)), float(np.nanmax(v))


def sim_tables(seeds: int = 10, progress: bool = False) -> str:
    """Markdown tables: axis error vs recording length (richness 1) and vs richness (22 s), ``seeds`` runs each."""
    lines = []
    head = ("| {what} | mean error (deg) | max error (deg) | RMS error (deg) | RMS predicted uncertainty (deg) | "
            "qmt mean (deg) | qmt max (deg) | runs with a warning |\n|---|---|---|---|---|---|---|---|")
    for what, cells in (("length (s)", [(d, 1.0) for d in LENGTHS_S]), ("richness", [(22.0, s) for s in RICHNESS])):
        lines.append(head.format(what=what))
        for dur, rich in cells:
            if progress:
                print(f"simulation: {dur:g} s, richness {rich:g} ...", file=sys.stderr, flush=True)
            rows = [sim_axes(dur, rich, seed) for seed in range(seeds)]
            err = np.array([r["gyro"] for r in rows]).reshape(-1)
            unc = np.array([r["uncertainty"] for r in rows]).reshape(-1)
            qm, qx = _stats(rows, "qmt")
            warned = sum(1 for r in rows if r["warnings"])
            label = f"{dur:g}" if what.startswith("length") else f"{rich:g}"
            lines.append(f"| {label} | {err.mean():.3f} | {err.max():.3f} | {np.sqrt(np.mean(err**2)):.3f} | "
                         f"{np.sqrt(np.mean(unc**2)):.3f} | {qm:.3f} | {qx:.3f} | {warned}/{seeds} |")
        lines.append("")
    return "\n".join(lines)


def rig_table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown table of :func:`rig_trial` rows with a mean and a max row."""
    out = ["| trial | gyro axis1 | gyro axis2 | uncertainty axis1 / axis2 | orientation axis1 | orientation axis2 | "
           "qmt axis1 | qmt axis2 | time gyro (s) | time qmt (s) | RMSE reference axes | RMSE gyro axes | "
           "RMSE orientation axes |", "|---|" + "---|" * 13]
    for r in rows:
        out.append(f"| {r['trial']} | {r['gyro'][0]:.2f} | {r['gyro'][1]:.2f} | {r['uncertainty_gyro'][0]:.2f} / "
                   f"{r['uncertainty_gyro'][1]:.2f} | {r['orientation'][0]:.2f} | {r['orientation'][1]:.2f} | "
                   f"{r['qmt'][0]:.2f} | {r['qmt'][1]:.2f} | {r['time_gyro']:.3f} | {r['time_qmt']:.3f} | "
                   f"{r['rmse_reference']:.3f} | {r['rmse_gyro']:.3f} | {r['rmse_orientation']:.3f} |")
    for agg, fn in (("mean", np.nanmean), ("max", np.nanmax)):
        def c(key: str, i: int | None = None) -> float:
            return float(fn([r[key] if i is None else r[key][i] for r in rows]))

        out.append(f"| **{agg}** | {c('gyro', 0):.2f} | {c('gyro', 1):.2f} | {c('uncertainty_gyro', 0):.2f} / "
                   f"{c('uncertainty_gyro', 1):.2f} | {c('orientation', 0):.2f} | {c('orientation', 1):.2f} | "
                   f"{c('qmt', 0):.2f} | {c('qmt', 1):.2f} | {c('time_gyro'):.3f} | {c('time_qmt'):.3f} | "
                   f"{c('rmse_reference'):.3f} | {c('rmse_gyro'):.3f} | {c('rmse_orientation'):.3f} |")
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: print the tables; with ``--out`` also write the document."""
    ap = argparse.ArgumentParser(prog="python -m eval.axes", description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=None, help="shared directory (default: $IMUJOINT_SHARED or <repo>/../shared)")
    ap.add_argument("--seeds", type=int, default=10, help="simulation runs per table cell (default 10)")
    ap.add_argument("--out", default=None, help="markdown file to write (e.g. docs/axes.md)")
    args = ap.parse_args(argv)
    paths = cli_trial_paths(args.shared)
    if not paths:
        return 2
    rows = []
    for k, p in enumerate(paths):
        print(f"rig: {p.name} ...", file=sys.stderr, flush=True)
        rows.append(rig_trial(p, seed=k))
    rig = rig_table(rows)
    simt = sim_tables(args.seeds, progress=True)
    print(rig + "\n\n" + simt)
    if args.out:
        cmd = "python -m eval.axes" + (f" --shared {args.shared}" if args.shared else "") + (
            f" --seeds {args.seeds}" if args.seeds != 10 else "") + f" --out {args.out}"
        from eval._axes_doc import DOC

        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(DOC.format(command=cmd, rig=rig, sim=simt, seeds=args.seeds))
        print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
