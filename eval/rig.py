"""Real-data evaluation on the 1-DOF rig recordings (Weygers & Kok 2020).

Each trial: raw gyroscope/accelerometer of two IMUs across a mechanical hinge
(sensor y axis in both), 50 Hz, no magnetometer. Orientations come from vqf in
6D mode, so the two headings drift apart freely. Every method maps the
oriented :class:`~imujoint.Recording` to a hinge angle (N,) rad; the angles are
scored against the optical reference after the estimator-independent alignment
of :mod:`eval.alignment` (fixed marker-to-IMU rotations, common sub-sample lag with the
clock drift, glitch samples excluded).

Run ``python -m eval.rig [--shared PATH] [--orientation auto|vqf6d|vqf6d_offline] [--out docs/realdata.md]``
to print the tables and write them into the given markdown file. ``auto`` (default) scores every
method with both orientation stages and marks the one ``--orientation auto`` of the command line
picks: vqf's offline variant for the batch smoothers, the online filter for the causal estimators.

Methods are a mapping ``name -> callable(rec) -> angle``; add a row to
:data:`METHODS` (or pass ``methods=``) to evaluate another estimator.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

import imujoint
from eval.alignment import AlignmentParams, ReferenceAlignment, align_reference, aligned_recording
from eval.metrics import NEAR_VERTICAL_DEG, rmse_deg
from imujoint import Recording
from imujoint import quat as Q
from imujoint.angles import joint_angle
from imujoint.io import atomic_write_text
from imujoint.orientation import heading_difference

__all__ = [
    "METHODS",
    "METHOD_LABELS",
    "MethodUnavailable",
    "angle_none",
    "angle_filter",
    "angle_of",
    "angle_oracle",
    "reference_delta",
    "angle_qmt",
    "qmt_delta",
    "dfjimu_angle",
    "angle_dfjimu_map",
    "angle_dfjimu_mekf",
    "shared_dir",
    "rig_dir",
    "trial_paths",
    "cli_trial_paths",
    "prepare_trial",
    "evaluate_trial",
    "rig_table",
    "auto_tables",
    "auto_orientation",
    "format_table",
    "format_fusion_comparison",
    "format_auto_summary",
    "main",
]

Array = NDArray[np.float64]
AngleMethod = Callable[[Recording], Array]

#: Repository root (the parent of ``eval/``).
REPO = Path(__file__).resolve().parent.parent
#: Folder of the rig recordings below the shared directory.
RIG_SUBDIR = Path("data") / "weygers-rig"
#: Online orientation stage (causal): the one of the causal estimators under ``auto``.
ORIENTATION = "vqf6d"
#: Offline orientation stage (vqf's acausal variant): the one of the batch estimators under ``auto``.
OFFLINE_ORIENTATION = "vqf6d_offline"
#: Orientation stages that suit the rig (no magnetometer), with their description in the document.
ORIENTATION_TEXT = {
    "vqf6d": 'vqf in 6D mode, online and causal (`imujoint.orient(rec, "vqf6d")`)',
    "vqf6d_offline": "vqf's acausal offline variant in 6D mode (`imujoint.orient(rec, \"vqf6d_offline\")`, "
                     "`vqf.offlineVQF`: bias estimation and filtering with the whole recording)",
    "auto": "vqf in 6D mode, offline for the batch smoothers (`vqf6d_offline`, `vqf.offlineVQF`: bias "
            "estimation and filtering with the whole recording) and online for the causal estimators (`vqf6d`), "
            "what `--orientation auto` picks (every method is also scored with the other stage, the baselines "
            "with both)",
}
RIG_ORIENTATIONS = tuple(ORIENTATION_TEXT)
#: Columns that are references to compare with, not estimators: scored with the fusion of the estimator beside them.
BASELINES = ("none", "qmt", "dfjimu_map", "dfjimu_mekf", "oracle")


class MethodUnavailable(RuntimeError):
    """A method cannot run here (e.g. an optional peer package is not installed)."""


# --- methods: Recording with quat1/quat2 -> hinge angle (N,) rad ---------------------------------------------------


def angle_of(name: str) -> AngleMethod:
    """A method that runs the registered estimator ``name`` with its defaults (``estimators.registry``)."""

    def run(rec: Recording) -> Array:
        from estimators.registry import make

        return make(name).run(rec).angle

    run.__name__ = f"angle_{name}"
    run.__doc__ = f'Hinge angle (N,) rad of the registered estimator "{name}" with its default parameters.'
    return run


def reference_delta(rec: Recording) -> Array:
    """Heading offset (N,) rad of the orientations against the aligned optical reference.

    ``e_i`` = twist about the vertical of ``quat_i * truth.quat_i^-1`` (the heading error
    of each orientation), ``delta = e2 - e1``: what a perfect heading correction would
    apply. NaN where the reference is NaN (glitches).
    """
    rec.require("quat1", "quat2", who="reference_delta")
    if rec.truth is None or rec.truth.quat1 is None or rec.truth.quat2 is None:
        raise ValueError("reference_delta: expected truth.quat1 and truth.quat2 (the aligned reference)")
    e1, e2 = (heading_difference(q, r) for q, r in ((rec.quat1, rec.truth.quat1), (rec.quat2, rec.truth.quat2)))
    return Q.wrap_to_pi(e2 - e1)


def angle_oracle(rec: Recording) -> Array:
    """Hinge angle (N,) rad corrected with :func:`reference_delta`: the floor of heading correction."""
    return joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2, delta=reference_delta(rec))


#: The uncorrected angle and the paper's filter, as registered estimators.
angle_none = angle_of("none")
angle_filter = angle_of("filter")


def qmt_delta(rec: Recording, est_settings: Mapping[str, Any] | None = None) -> Array:
    """Heading offset (N,) rad estimated by ``qmt.headingCorrection``, in this project's sign.

    qmt returns ``quat2Corr = Rz(deltaFilt) * quat2`` (its offset is the heading
    of E1 relative to E2); this project's ``delta`` is the heading of E2
    relative to E1, with sensor 2 in E1 given by ``Rz(-delta) * quat2``, so
    ``delta = -deltaFilt``.

    Parameters
    ----------
    rec : Recording
        Needs ``gyr1, gyr2`` (N, 3) rad/s, ``quat1, quat2`` (N, 4), equal axes
        ``axis1 == axis2`` (qmt's 1-DOF method takes one axis), uniform sampling.
    est_settings : mapping, optional
        qmt's ``estSettings``; default ``{"constraint": "1d_corr"}``.

    Raises
    ------
    MethodUnavailable
        If qmt is not installed.
    """
    try:
        import qmt
    except ImportError as e:
        raise MethodUnavailable(f"qmt is not installed ({e}); pip install qmt to evaluate it as a peer") from e
    rec.require("gyr1", "gyr2", "quat1", "quat2", "axis1", "axis2", who="qmt headingCorrection")
    if not np.allclose(rec.axis1, rec.axis2, atol=1e-9):
        raise ValueError(
            f"qmt's 1-DOF heading correction takes one joint axis for both sensors; expected axis1 == axis2, got "
            f"{rec.axis1.tolist()} and {rec.axis2.tolist()}"
        )
    settings = {"constraint": "1d_corr", **dict(est_settings or {})}
    out = qmt.headingCorrection(
        np.asarray(rec.gyr1), np.asarray(rec.gyr2), np.asarray(rec.quat1), np.asarray(rec.quat2),
        np.asarray(rec.t), np.asarray(rec.axis1), None, settings,
    )
    delta_filt = np.asarray(out[2], dtype=float).reshape(-1)
    return -delta_filt


def angle_qmt(rec: Recording) -> Array:
    """Hinge angle (N,) rad after ``qmt.headingCorrection`` (constraint ``1d_corr``) as the peer."""
    return joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2, delta=qmt_delta(rec))


def dfjimu_angle(rec: Recording, variant: str) -> Array:
    """Hinge angle (N,) rad of dfjimu's ``"map"`` (MAP-acc) or ``"mekf"`` (MEKF-acc), scored one sample later.

    Raw signals and the rig's lever arms as the source repository passes them (``-r_12``, ``-r_21``;
    estimated by dfjimu when the recording has none); MAP-acc with the covariances of its demo
    (``cov_w = 0.01 I``, ``cov_i = 0.1 I``, ``cov_lnk = I``) run to convergence (package default
    iterations and tolerance), MEKF-acc with its defaults. dfjimu integrates gyroscope sample k over
    (t_k, t_k+1] (its orientation k+1 is reached with sample k), vqf over (t_k-1, t_k]: the
    gyroscope convention, not the score, puts dfjimu's sample k + 1 at time t_k (the last is repeated).
    """
    try:
        import dfjimu
    except ImportError as e:
        raise MethodUnavailable(f"dfjimu is not installed ({e}); pip install dfjimu to evaluate it as a peer") from e
    rec.require("gyr1", "gyr2", "acc1", "acc2", "axis1", "axis2", who=f"dfjimu {variant}")
    fs = rec.rate
    r1 = -np.asarray(rec.meta["r_12"], dtype=float) if "r_12" in rec.meta else None
    r2 = -np.asarray(rec.meta["r_21"], dtype=float) if "r_21" in rec.meta else None
    args = [np.ascontiguousarray(a) for a in (rec.gyr1, rec.gyr2, rec.acc1, rec.acc2)]
    if variant == "map":
        q1, q2 = dfjimu.map_acc(*args, r1, r2, fs, np.array([1.0, 0.0, 0.0, 0.0]), np.eye(6) * 0.01,
                                np.eye(3) * 0.1, np.eye(3))
    elif variant == "mekf":
        q1, q2 = dfjimu.mekf_acc(*args, r1, r2, fs, np.array([1.0, 0.0, 0.0, 0.0]))
    else:
        raise ValueError(f'invalid dfjimu variant "{variant}" (valid: map, mekf)')
    ang = joint_angle(np.asarray(q1, dtype=float), np.asarray(q2, dtype=float), rec.axis1, rec.axis2)
    return np.r_[ang[1:], ang[-1:]]


def angle_dfjimu_map(rec: Recording) -> Array:
    """Hinge angle (N,) rad of dfjimu's MAP-acc (:func:`dfjimu_angle`)."""
    return dfjimu_angle(rec, "map")


def angle_dfjimu_mekf(rec: Recording) -> Array:
    """Hinge angle (N,) rad of dfjimu's MEKF-acc (:func:`dfjimu_angle`)."""
    return dfjimu_angle(rec, "mekf")


#: Methods evaluated by default: name -> callable(rec) -> hinge angle (N,) rad.
METHODS: dict[str, AngleMethod] = {"none": angle_none, "filter": angle_filter, "mhe": angle_of("mhe"),
                                   "smoother": angle_of("smoother"), "smoother_rel": angle_of("smoother_rel"),
                                   "graph": angle_of("graph"), "qmt": angle_qmt, "dfjimu_map": angle_dfjimu_map,
                                   "dfjimu_mekf": angle_dfjimu_mekf, "oracle": angle_oracle}

#: Column labels of the default methods in the markdown table.
METHOD_LABELS: dict[str, str] = {
    "none": "no correction",
    "filter": "HeadingFilter",
    "mhe": "FixedLagSmoother (1 s)",
    "smoother": "HeadingSmoother",
    "smoother_rel": "RelativeSmoother",
    "graph": "JointGraphSmoother",
    "qmt": "qmt 1d_corr",
    "dfjimu_map": "dfjimu MAP-acc",
    "dfjimu_mekf": "dfjimu MEKF-acc",
    "oracle": "oracle (reference delta)",
}


def auto_orientation(name: str) -> str:
    """The rig orientation stage ``--orientation auto`` gives the registered estimator ``name``: online
    (:data:`ORIENTATION`) for a causal one, offline (:data:`OFFLINE_ORIENTATION`) otherwise
    (``estimators.registry.is_causal``, :func:`imujoint.orientation.auto_method`)."""
    from estimators.registry import is_causal

    return ORIENTATION if is_causal(name) else OFFLINE_ORIENTATION


# --- data location ------------------------------------------------------------------------------------------------


def shared_dir() -> Path:
    """The shared directory: ``$IMUJOINT_SHARED`` if set, else ``<repo>/../shared``."""
    env = os.environ.get("IMUJOINT_SHARED")
    return Path(env) if env else (REPO.parent / "shared")


def rig_dir(shared: str | Path | None = None) -> Path:
    """Folder of the rig ``.mat`` files: ``<shared>/data/weygers-rig``, or ``shared`` itself if it holds them."""
    base = Path(shared) if shared is not None else shared_dir()
    if (base / RIG_SUBDIR).is_dir():
        return base / RIG_SUBDIR
    if any(base.glob("data_1D_*.mat")):
        return base
    return base / RIG_SUBDIR


def trial_paths(shared: str | Path | None = None, pattern: str = "data_1D_*.mat") -> list[Path]:
    """Sorted paths of the 1-DOF trials (empty if the folder is absent)."""
    d = rig_dir(shared)
    return sorted(d.glob(pattern)) if d.is_dir() else []


def cli_trial_paths(shared: str | Path | None) -> list[Path]:
    """:func:`trial_paths` for a command line: prints an error naming the folder if there are none."""
    paths = trial_paths(shared)
    if not paths:
        print(f"error: no data_1D_*.mat files in {rig_dir(shared)}", file=sys.stderr)
    return paths


# --- evaluation ---------------------------------------------------------------------------------------------------


def prepare_trial(path: str | Path, orientation: str = ORIENTATION, params: AlignmentParams | None = None
                  ) -> tuple[Recording, ReferenceAlignment, Recording, NDArray[np.bool_]]:
    """A rig trial as loaded, its reference alignment, the aligned recording with orientations from
    ``orientation``, and the mask (N,) of scored samples (no reference glitch, a reference angle)."""
    rec = imujoint.io.load(Path(path))
    aligned, al = align_reference(rec, params)
    oriented = imujoint.orient(aligned, orientation)
    truth = oriented.truth
    if truth is None or truth.angle is None or truth.axis_inclination is None:
        raise ValueError(f"{path}: expected a reference angle and axis inclination after alignment")
    return rec, al, oriented, al.mask & np.isfinite(truth.angle)


def evaluate_trial(
    path: str | Path,
    methods: Mapping[str, AngleMethod] | None = None,
    *,
    orientation: str = ORIENTATION,
    params: AlignmentParams | None = None,
    shift_check_ms: Sequence[float] = (-5.0, 5.0),
) -> dict[str, Any]:
    """Score every method on one rig trial against the aligned optical reference.

    Parameters
    ----------
    path : str or Path
        A rig ``.mat`` file (see :func:`imujoint.io.load`).
    methods : mapping name -> callable(rec) -> (N,) rad, optional
        Default :data:`METHODS`. Each callable gets the recording with
        orientations from ``orientation`` (and the raw signals, axes).
    orientation : str
        Orientation stage for :func:`imujoint.orient`. Default ``"vqf6d"``.
    params : AlignmentParams, optional
        Tuning of the reference alignment.
    shift_check_ms : sequence of float, ms
        Extra shifts of the aligned reference at which the offset-removed RMSE
        is also computed, a check that the alignment's timing is optimal for
        the methods. Default (-5, +5).

    Returns
    -------
    dict
        ``trial`` (file stem), ``n`` samples, ``duration_s``, ``lag_ms``,
        ``n_glitch``, ``near_vertical_pct`` (percent of scored samples with the
        joint axis within ``NEAR_VERTICAL_DEG`` of vertical, aligned reference),
        ``rotation_deg`` (2,) angles of the marker-to-IMU rotations,
        ``residual_rms_raw`` / ``residual_rms`` (2,) rad/s rate residuals before
        and after alignment, ``rmse`` = {name: {"raw": deg, "offset_removed": deg}}
        (NaN for a method that could not run), ``skipped`` = {name: reason} and
        ``shift_check`` = {shift_ms: {name: offset-removed RMSE, deg}}.
        The glitch samples are excluded from every RMSE.
    """
    methods = METHODS if methods is None else methods
    p = Path(path)
    rec, al, oriented, ok = prepare_trial(p, orientation, params)
    truth = oriented.truth
    assert truth is not None and truth.angle is not None and truth.axis_inclination is not None
    near = np.degrees(truth.axis_inclination[ok]) < NEAR_VERTICAL_DEG
    row: dict[str, Any] = {
        "trial": p.stem,
        "n": rec.n,
        "duration_s": float(rec.t[-1] - rec.t[0]),
        "lag_ms": 1e3 * al.lag,
        "n_glitch": al.n_glitch,
        "near_vertical_pct": 100.0 * float(np.mean(near)),
        "rotation_deg": al.rotation_deg(),
        "residual_rms_raw": tuple(float(x) for x in al.residual_rms_raw),
        "residual_rms": tuple(float(x) for x in al.residual_rms),
        "rmse": {},
        "skipped": {},
    }
    shifted = {
        float(s): aligned_recording(rec, dataclasses.replace(al, lag=al.lag + 1e-3 * float(s))).truth
        for s in shift_check_ms
    }
    row["shift_check"] = {s: {} for s in shifted}
    for name, fn in methods.items():
        try:
            ang = np.asarray(fn(oriented), dtype=float)
        except MethodUnavailable as e:
            row["rmse"][name] = {"raw": math.nan, "offset_removed": math.nan}
            row["skipped"][name] = str(e)
            for s in shifted:
                row["shift_check"][s][name] = math.nan
            continue
        if ang.shape != (rec.n,):
            raise ValueError(f'method "{name}": expected a hinge angle of shape ({rec.n},), got shape {ang.shape}')
        row["rmse"][name] = {
            "raw": rmse_deg(ang, truth.angle, mask=ok),
            "offset_removed": rmse_deg(ang, truth.angle, mask=ok, remove_mean=True),
        }
        for s, tr in shifted.items():
            assert tr is not None
            row["shift_check"][s][name] = rmse_deg(ang, tr.angle, mask=ok, remove_mean=True)
    return row


def _mean_row(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    names = list(rows[0]["rmse"]) if rows else []
    return {
        "trial": "mean",
        "n": int(sum(r["n"] for r in rows)),
        "duration_s": float(sum(r["duration_s"] for r in rows)),
        "lag_ms": float(np.mean([r["lag_ms"] for r in rows])),
        "n_glitch": int(sum(r["n_glitch"] for r in rows)),
        "near_vertical_pct": float(np.mean([r["near_vertical_pct"] for r in rows])),
        "rmse": {
            m: {k: float(np.mean([r["rmse"][m][k] for r in rows])) for k in ("raw", "offset_removed")}
            for m in names
        },
        "skipped": {m: why for r in rows for m, why in r["skipped"].items()},
        "shift_check": {
            s: {m: float(np.mean([r["shift_check"][s][m] for r in rows])) for m in names}
            for s in rows[0]["shift_check"]
        } if rows else {},
    }


def rig_table(
    paths: Sequence[str | Path],
    methods: Mapping[str, AngleMethod] | None = None,
    *,
    orientation: str = ORIENTATION,
    params: AlignmentParams | None = None,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """Rows of :func:`evaluate_trial` for every path, then a ``"mean"`` row.

    The mean row holds the mean of the RMSEs, lags and near-vertical percentages
    over the trials, and the totals of samples, duration and glitch samples.
    """
    if not paths:
        raise ValueError("rig_table: expected at least one trial path, got none")
    rows = []
    for pth in paths:
        if progress:
            print(f"evaluating {Path(pth).name} ...", file=sys.stderr, flush=True)
        rows.append(evaluate_trial(pth, methods, orientation=orientation, params=params))
    return rows + [_mean_row(rows)]


def auto_tables(
    paths: Sequence[str | Path],
    methods: Mapping[str, AngleMethod] | None = None,
    *,
    params: AlignmentParams | None = None,
    progress: bool = False,
) -> dict[str, list[dict[str, Any]]]:
    """:func:`rig_table` rows with the online and with the offline orientation stage, by stage name.

    Every method is scored with both: the estimators with the stage ``--orientation auto`` gives them
    (:func:`auto_orientation`) and with the other one for comparison, the baselines (:data:`BASELINES`) with the
    stage of each estimator they are compared with.
    """
    return {o: rig_table(paths, methods, orientation=o, params=params, progress=progress)
            for o in (ORIENTATION, OFFLINE_ORIENTATION)}


def _estimator_names(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The registered estimators among the methods of ``rows`` (not baselines, not custom callables)."""
    from estimators.registry import METHODS as REGISTERED

    return [m for m in rows[0]["rmse"] if m in REGISTERED and m not in BASELINES]


def format_fusion_comparison(tables: Mapping[str, Sequence[dict[str, Any]]],
                             labels: Mapping[str, str] | None = None) -> str:
    """Markdown table of :func:`auto_tables`: offset-removed RMSE (deg) of every estimator with the online and
    the offline orientation stage, per trial and mean, ``--orientation auto``'s choice in bold; then the mean
    change from online to offline."""
    labels = {**METHOD_LABELS, **dict(labels or {})}
    on, off = tables[ORIENTATION], tables[OFFLINE_ORIENTATION]
    names = _estimator_names(on)
    cols = [(m, o) for m in names for o in (ORIENTATION, OFFLINE_ORIENTATION)]
    lines = ["| trial | " + " | ".join(f"{labels.get(m, m)}, {o}" for m, o in cols) + " |",
             "|---|" + "---|" * len(cols)]
    for r_on, r_off in zip(on, off):
        by = {ORIENTATION: r_on, OFFLINE_ORIENTATION: r_off}
        cells = []
        for m, o in cols:
            v = by[o]["rmse"][m]["offset_removed"]
            txt = "n/a" if not math.isfinite(v) else f"{v:.3f}"
            cells.append(f"**{txt}**" if o == auto_orientation(m) else txt)
        name = r_on["trial"] if r_on["trial"] != "mean" else "**mean**"
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    gains = []
    for m in names:
        a, b = on[-1]["rmse"][m]["offset_removed"], off[-1]["rmse"][m]["offset_removed"]
        gains.append(f"{labels.get(m, m)} {a:.3f} -> {b:.3f} ({100.0 * (b - a) / a:+.0f} %)")
    lines += ["", "Bold: the orientation stage `--orientation auto` picks (offline for the batch smoothers, online "
              "for the causal estimators). Mean change from online to offline fusion: " + "; ".join(gains) + "."]
    return "\n".join(lines) + "\n"


def format_auto_summary(tables: Mapping[str, Sequence[dict[str, Any]]],
                        labels: Mapping[str, str] | None = None) -> str:
    """Markdown table of the means of :func:`auto_tables`: one row per estimator and orientation stage (the one
    ``--orientation auto`` picks first, the other labelled beside it), with the baselines scored on the same
    orientations as the row's estimator."""
    labels = {**METHOD_LABELS, **dict(labels or {})}
    names = _estimator_names(tables[ORIENTATION])
    base = [b for b in BASELINES if b in tables[ORIENTATION][0]["rmse"]]
    head = ["estimator", "orientations", "raw", "offset removed"] + [f"{labels.get(b, b)}, same orientations"
                                                                    for b in base]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def f2(x: float) -> str:
        return "n/a" if not math.isfinite(x) else f"{x:.2f}"

    for m in names:
        auto = auto_orientation(m)
        for o in (auto, *(x for x in (ORIENTATION, OFFLINE_ORIENTATION) if x != auto)):
            mean = tables[o][-1]["rmse"]
            how = "online" if o == ORIENTATION else "offline"
            label = f"**{labels.get(m, m)}**" if o == auto else f"{labels.get(m, m)}, {how}, for comparison"
            tag = f"`{o}` ({how}{', auto' if o == auto else ''})"
            lines.append("| " + " | ".join([label, tag, f2(mean[m]["raw"]), f2(mean[m]["offset_removed"])]
                                           + [f2(mean[b]["offset_removed"]) for b in base]) + " |")
    lines.append("\nMeans over the trials, deg; the baselines offset removed.")
    return "\n".join(lines) + "\n"


def format_table(rows: Sequence[dict[str, Any]], labels: Mapping[str, str] | None = None) -> str:
    """Markdown tables (RMSE per trial and mean; alignment diagnostics) of :func:`rig_table` rows."""
    labels = {**METHOD_LABELS, **dict(labels or {})}
    names = list(rows[0]["rmse"])
    head = ["trial", "duration (s)", "lag (ms)", "glitch samples",
            f"axis < {NEAR_VERTICAL_DEG:g} deg from vertical (%)"]
    for m in names:
        head += [f"{labels.get(m, m)} raw", f"{labels.get(m, m)} offset removed"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def f2(x: float) -> str:
        return "n/a" if not math.isfinite(x) else f"{x:.2f}"

    for r in rows:
        cells = [r["trial"] if r["trial"] != "mean" else "**mean**", f"{r['duration_s']:.1f}", f"{r['lag_ms']:.2f}",
                 str(r["n_glitch"]), f"{r['near_vertical_pct']:.1f}"]
        for m in names:
            cells += [f2(r["rmse"][m]["raw"]), f2(r["rmse"][m]["offset_removed"])]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("\nMean row: means over the trials, except duration and glitch samples (totals).")
    shifts = list(rows[0].get("shift_check", {}))
    if shifts:
        order = [f"{s:+g} ms" for s in shifts if s < 0] + ["0"] + [f"{s:+g} ms" for s in shifts if s >= 0]
        lines += ["", "Timing check: offset-removed RMSE (deg) with the aligned reference shifted by a further "
                  + " / ".join(order) + " (the unshifted value should be the smallest).",
                  "", "| trial | " + " | ".join(f"{labels.get(m, m)}" for m in names) + " |",
                  "|---|" + "---|" * len(names)]
        for r in rows:
            cells = []
            for m in names:
                vals = [r["shift_check"][s][m] for s in shifts if s < 0] + [r["rmse"][m]["offset_removed"]] \
                    + [r["shift_check"][s][m] for s in shifts if s >= 0]
                cells.append(" / ".join(f2(v) for v in vals))
            name = r["trial"] if r["trial"] != "mean" else "**mean**"
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    diag = ["", "Alignment diagnostics:", "", "| trial | rotation marker->IMU 1 (deg) | rotation marker->IMU 2 (deg) | "
            "rate residual RMS IMU 1, raw -> aligned (rad/s) | rate residual RMS IMU 2, raw -> aligned (rad/s) |",
            "|---|---|---|---|---|"]
    for r in rows:
        if r["trial"] == "mean":
            continue
        a, b = r["rotation_deg"]
        (r1, r2), (s1, s2) = r["residual_rms_raw"], r["residual_rms"]
        diag.append(f"| {r['trial']} | {a:.2f} | {b:.2f} | {r1:.3f} -> {s1:.3f} | {r2:.3f} -> {s2:.3f} |")
    skipped = {m: why for r in rows for m, why in r["skipped"].items()}
    notes = [f"\n{labels.get(m, m)}: not evaluated ({why})." for m, why in skipped.items()]
    return "\n".join(lines + diag) + "".join(notes) + "\n"


_DOC_HEAD = """# Real-data evaluation: the 1-DOF rig

Generated by `{command}`; do not edit by hand.

Data: the five `data_1D_*` trials of the rig recordings of Weygers & Kok
(2020) in `shared/data/weygers-rig/` (two IMUs across a mechanical hinge, the
sensor y axis in both, 50 Hz, no magnetometer). Orientations: {orientation_text},
so the two headings drift apart freely and the heading offset must come from the
hinge constraint.

Methods (hinge angle by eq. 13, sensor y as the joint axis of both IMUs):

- **no correction**: `imujoint.angles.joint_angle(q1, q2, axis1, axis2)`;
- **HeadingFilter**: the paper's filter, default parameters (tau 0.05 s, clip 0.2 rad);
- **qmt 1d_corr**: `qmt.headingCorrection(..., estSettings={{"constraint": "1d_corr"}})`
  as a peer; qmt's `deltaFilt` is the negative of this project's `delta`
  (qmt returns `quat2Corr = Rz(deltaFilt) * quat2`), so the angle uses
  `delta = -deltaFilt`;
- **FixedLagSmoother (1 s)**, **HeadingSmoother**: the smoothers of
  [smoothers.md](smoothers.md), registered defaults (`--method mhe`, `--method smoother`);
- **RelativeSmoother**: heading and relative tilt of the two orientations, joint axes
  identified from the data (`--method smoother_rel`; the angle uses sensor y as the others);
- **JointGraphSmoother**: both orientations, gyroscope biases and the hinge (plus the joint-centre
  acceleration with the rig's lever arms) from the raw signals in one factor graph, initialised
  from the orientations of the table (`--method graph`; [joint_graph.md](joint_graph.md));
- **dfjimu MAP-acc**, **dfjimu MEKF-acc**: `dfjimu.map_acc` (covariances of its demo, run to
  convergence) and `dfjimu.mekf_acc` (defaults) on the raw signals with the rig's lever arms as the
  peer of Weygers & Kok (2020); their own orientations, not the table's; scored one sample later
  (dfjimu integrates gyroscope sample k over the interval after t_k, vqf over the one before);
- **oracle**: the orientations corrected with their own heading offset against the
  aligned reference (`eval.rig.reference_delta`), the floor of heading correction.

Scoring: RMSE (deg) of the hinge angle against the optical reference, raw and
with the mean offset removed (the reference's zero is that of the marker
frames). The reference is first aligned to the IMUs by `eval.alignment`,
which uses only the gyroscopes and the reference, never an estimator's output:

1. a fixed marker-to-IMU rotation per IMU (least-squares rotation between the
   gyroscope rates and the body rates of consecutive reference quaternions, over
   moving samples, outliers dropped, constant gyroscope bias fitted jointly);
   the aligned reference is `q_ref_body(t + lag) * q_body_imu`;
2. one common sub-sample lag of the reference (both IMUs), minimising the rate
   residual over a lag grid with parabolic refinement, the reference resampled by
   slerp. Gyroscope sample k is taken as the mean rate over the interval ending
   at t_k, the convention of strapdown integration (vqf, qmt). The lag is how
   late the reference is in that convention; a negative lag means its sample k
   shows the state of time t_k + |lag|. With the gyroscope read as an
   instantaneous rate at t_k instead, the lag would be about half a sample
   (10 ms) larger, i.e. positive: the reference lags the gyroscope by a
   fraction of a sample. The optical clock runs 85-150 ppm apart from the
   IMUs' (lags in 30 s windows grow linearly, e.g. -14.8 ms to +6.7 ms over
   the 300 s of data_1D_04), so the lag is fitted as a linear function of time
   (lag at mid-recording plus a clock drift, both from the gyroscope rates and
   the reference alone); with one constant lag the reference was up to 12 ms
   out of step at the ends of a trial, +-4 deg at the rig's rates, for every
   method alike;
3. reference glitches: sample intervals whose rate residual, as an orientation
   jump, exceeds max(median + 12 * 1.4826 * MAD, 0.04 rad) are flagged; flagged
   intervals at most 5 samples apart form one episode and its inner samples are
   excluded from scoring.

The timing check below scores every method again with the aligned reference
shifted by a further -5 and +5 ms: if the alignment's lag suits the
orientations, the unshifted RMSE is the smallest.

"""


_WHY_OFFLINE = """
Why the offline fusion for the smoothers: a batch smoother reprocesses a whole recording, so nothing
forces its orientations to be causal. vqf's offline variant (`vqf.offlineVQF`) estimates the
gyroscope bias and low-pass filters the accelerometer forwards and backwards over the whole
recording; its inclination is more accurate (the oracle, limited by the orientations' tilt
alone, gains too), and every estimator and the peer gain on every trial (only the uncorrected
angle of one trial is worse, its heading offset drifting differently). The causal estimators
keep the online fusion (`--orientation auto` picks it for them) so that the whole chain stays
causal; their offline rows show what an offline reprocessing with them would give. Across
sensor dropouts the offline fusion carries the heading as the online one does
([orientation_dropouts.md](orientation_dropouts.md)).
"""


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: print the markdown table; with ``--out`` also write the document."""
    ap = argparse.ArgumentParser(prog="python -m eval.rig", description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=None,
                    help="shared directory (default: $IMUJOINT_SHARED or <repo>/../shared), "
                         "or the folder of the .mat files")
    ap.add_argument("--out", default=None, help="markdown file to write (e.g. docs/realdata.md)")
    ap.add_argument("--orientation", default="auto", choices=RIG_ORIENTATIONS,
                    help=f"orientation stage (default auto: {OFFLINE_ORIENTATION} for the batch smoothers, "
                         f"{ORIENTATION} for the causal estimators, both shown; or one stage for every method)")
    args = ap.parse_args(argv)
    paths = cli_trial_paths(args.shared)
    if not paths:
        return 2
    if args.orientation == "auto":
        tables = auto_tables(paths, progress=True)
        table = ("## `--orientation auto`: each estimator with its orientation stage\n\n" + format_auto_summary(tables)
                 + "\n## Online and offline fusion, per trial (offset removed, deg)\n\n"
                 + format_fusion_comparison(tables) + _WHY_OFFLINE
                 + "".join(f"\n## Results, orientations `{o}`\n\n" + format_table(rows) for o, rows in tables.items()))
    else:
        table = "## Results\n\n" + format_table(rig_table(paths, orientation=args.orientation, progress=True))
    print(table)
    if args.out:
        cmd = "python -m eval.rig" + (f" --shared {args.shared}" if args.shared else "") + (
            f" --orientation {args.orientation}" if args.orientation != "auto" else "") + f" --out {args.out}"
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, _DOC_HEAD.format(command=cmd, orientation_text=ORIENTATION_TEXT[args.orientation])
                          + table)
        print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
