"""Orientation stage: raw gyr/acc[/mag] -> ``quat1``, ``quat2`` with the vqf package.

References
----------
D. Laidig and T. Seel, "VQF: Highly Accurate IMU Orientation Estimation with Bias
Estimation and Magnetic Disturbance Rejection", Information Fusion 91, 2023,
doi:10.1016/j.inffus.2022.10.014.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from . import quat as Q
from .angles import hinge_angle_eq13
from .checks import is_real
from .recording import InputError, Recording, replace_checked
from .stats import median

__all__ = ["orient", "fuse", "METHODS", "OrientationMethod", "uniform_sample_time", "check_vqf_params",
           "auto_method", "heading_difference", "carry_heading"]


class OrientationMethod(NamedTuple):
    """How :func:`orient` fuses: with the magnetometer, with vqf's magnetic disturbance rejection, offline."""

    magnetometer: bool
    mag_rejection: bool
    offline: bool = False


#: Orientation methods by name. ``*_offline``: vqf's acausal offline variant (``vqf.offlineVQF``: bias
#: estimation and filtering with the whole recording), for reprocessing recordings.
METHODS: dict[str, OrientationMethod] = {
    "vqf6d": OrientationMethod(False, True),
    "vqf9d": OrientationMethod(True, True),
    "vqf9d_norej": OrientationMethod(True, False),
    "vqf6d_offline": OrientationMethod(False, True, offline=True),
    "vqf9d_offline": OrientationMethod(True, True, offline=True),
}


#: What heading the offline fusion gives each dropout-free run after the first (:func:`fuse`).
DROPOUT_HEADINGS = ("carry", "restart")


def auto_method(rec: Recording, *, causal: bool) -> str | None:
    """The recommended orientation stage of ``rec`` for an estimator: None (keep the given orientations), or a
    :data:`METHODS` name.

    Given ``quat1, quat2`` are kept. Otherwise vqf with the magnetometers where both are present (``vqf9d``),
    without them otherwise (``vqf6d``); for an estimator that is not ``causal`` (a batch smoother, reprocessing a
    whole recording) vqf's offline variant of the same (``vqf9d_offline``, ``vqf6d_offline``), which is more
    accurate (bias estimation and filtering with the whole recording; docs/realdata_offline.md). A ``causal``
    estimator (online ``step``) keeps the online fusion, so that the whole chain stays causal.
    """
    if rec.quat1 is not None and rec.quat2 is not None:
        return None
    base = "vqf9d" if rec.mag1 is not None and rec.mag2 is not None else "vqf6d"
    return base if causal else f"{base}_offline"


def heading_difference(qa: NDArray[np.float64], qb: NDArray[np.float64]) -> NDArray[np.float64]:
    """Heading (rad, (-pi, pi]) of ``qa`` relative to ``qb``, (..., 4) -> (...): the twist about the vertical of
    ``qa * qb^-1``, i.e. ``qa ~ Rz(h) * qb`` for orientations of one sensor in two earth frames."""
    return hinge_angle_eq13(Q.mul(qa, Q.conj(qb)))  # the same twist about z as eq. (13)


def carry_heading(quat: NDArray[np.float64], runs: NDArray[np.int64], gyr: NDArray[np.float64] | None = None,
                  ts: float | None = None) -> NDArray[np.float64]:
    """``quat`` (N, 4) with each run after the first turned about the vertical so that the heading is held
    across every dropout.

    ``runs`` (R, 2): start and end (exclusive) of each dropout-free run, in order. Without a gyroscope in the gap
    (the gap is a dropout) nothing tells how the heading turned there; holding it is what the online filter does
    (its state carried across the gap unchanged). vqf's offline variant instead starts every run with a heading of
    its own (6D: the sensor's yaw taken as zero), so the heading offset between two sensors jumps by an arbitrary
    angle at a dropout of one of them. The held state is the orientation before the first sample of the run:
    with ``gyr`` (N, 3) rad/s (bias removed) and the sample time ``ts`` s, the run's first orientation is taken
    back by its own gyroscope step (sample k covers the interval ending at k, the strapdown convention) before its
    heading is matched to the last one before the gap. The turn of the run is one rotation about the vertical,
    so its inclination and its heading changes within the run are kept.
    """
    out = np.array(quat, dtype=float)
    for (_, prev_end), (a, b) in zip(runs[:-1], runs[1:]):
        first = out[a]
        if gyr is not None and ts is not None:
            first = Q.mul(first, Q.from_rotvec(-np.asarray(gyr[a], dtype=float) * ts))
        turn = heading_difference(out[prev_end - 1], first)
        out[a:b] = Q.mul(Q.rot_z(np.full(b - a, turn)), out[a:b])
    return out


def uniform_sample_time(t: NDArray[np.float64], tol: float = 0.05) -> float:
    """Sample time (s) of uniformly sampled ``t``; :class:`InputError` if not uniform within ``tol``."""
    if t.size < 2:
        raise InputError(f"t: expected at least 2 samples, got {t.size}")
    d = np.diff(t)
    ts = median(d)
    worst = float(np.max(np.abs(d - ts)) / ts)
    if worst > tol:
        k = int(np.argmax(np.abs(d - ts)))
        raise InputError(
            f"t: expected uniform sampling (intervals within {tol:.0%} of {ts:.6g} s), got an interval of "
            f"{d[k]:.6g} s at index {k}; mark missing samples as NaN rows instead of leaving gaps in t"
        )
    return ts


def check_vqf_params(vqf_params: Mapping[str, Any] | None, ts: float) -> dict[str, Any]:
    """``vqf_params`` as a dict, checked: known vqf names, booleans where vqf takes a switch, finite
    numbers elsewhere, and ``tauAcc``, ``restFilterTau`` > 0 (vqf aborts the whole process otherwise)."""
    import vqf

    params = dict(vqf_params or {})
    defaults = vqf.VQF(ts).params
    unknown = sorted(k for k in params if k not in defaults)
    if unknown:
        raise ValueError(f"invalid vqf parameters {unknown} (valid: {', '.join(defaults)})")
    for k, v in params.items():
        if isinstance(defaults[k], bool):
            if not isinstance(v, bool | np.bool_):
                raise ValueError(f"invalid vqf parameter {k}={v!r} (valid: True or False)")
            continue
        ok = is_real(v) and np.isfinite(v)
        if not ok:
            raise ValueError(f"invalid vqf parameter {k}={v!r} (valid: a finite number)")
        if k in ("tauAcc", "restFilterTau"):
            if not v > 0:
                raise ValueError(f"invalid vqf parameter {k}={v!r} (valid: a time constant > 0 s)")
    return params


def fuse(
    gyr: NDArray[np.float64],
    acc: NDArray[np.float64],
    mag: NDArray[np.float64] | None,
    ts: float,
    *,
    mag_rejection: bool = True,
    offline: bool = False,
    vqf_params: Mapping[str, Any] | None = None,
    return_bias: bool = False,
    dropout_heading: str = "carry",
) -> NDArray[np.float64] | tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Fuse one IMU's raw signals into orientations (N, 4) with vqf.

    Online (default): ``vqf.VQF``, causal. Dropout rows (NaN in gyr or acc, or in
    mag when given) yield NaN quaternions; the filter state is carried across the
    gap unchanged. ``offline``: ``vqf.offlineVQF`` (acausal, uses the whole
    recording); each run of valid rows between dropouts is fused on its own, and
    ``dropout_heading`` says what heading each run after the first gets: ``"carry"``
    (default: the heading held across the dropout, as the online filter holds it;
    :func:`carry_heading`) or ``"restart"`` (the heading vqf gives the run on its
    own: in 6D an arbitrary one, in 9D the magnetometer's, which a disturbed field at
    the start of the run can spoil; docs/orientation_dropouts.md compares the two
    with the online fusion). With ``return_bias`` also vqf's gyroscope
    bias estimate (N, 3) rad/s, the bias its integration subtracted at each sample
    (NaN in dropout rows).
    """
    import vqf

    if dropout_heading not in DROPOUT_HEADINGS:
        raise ValueError(f'invalid dropout_heading "{dropout_heading}" (valid: {", ".join(DROPOUT_HEADINGS)})')
    params = check_vqf_params(vqf_params, ts)
    params.setdefault("magDistRejectionEnabled", bool(mag_rejection))
    f = vqf.VQF(ts, **params)
    n = gyr.shape[0]
    valid = np.isfinite(gyr).all(1) & np.isfinite(acc).all(1)
    if mag is not None:
        valid &= np.isfinite(mag).all(1)
    out = np.full((n, 4), np.nan)
    bias = np.full((n, 3), np.nan)
    key = "quat9D" if mag is not None else "quat6D"
    edges = np.flatnonzero(np.diff(np.concatenate([[0], valid.astype(np.int8), [0]])))
    runs = edges.reshape(-1, 2)
    for a, b in runs:
        g = np.ascontiguousarray(gyr[a:b])
        ac = np.ascontiguousarray(acc[a:b])
        m = None if mag is None else np.ascontiguousarray(mag[a:b])
        res = vqf.offlineVQF(g, ac, m, ts, params) if offline else f.updateBatch(g, ac, m)
        out[a:b] = res[key]
        bias[a:b] = res["bias"]
    if offline and dropout_heading == "carry" and len(runs) > 1:
        out = carry_heading(out, runs, gyr - np.where(np.isfinite(bias), bias, 0.0), ts)
    return (out, bias) if return_bias else out


def orient(
    rec: Recording,
    method: str = "vqf6d",
    *,
    vqf_params: Mapping[str, Any] | None = None,
) -> Recording:
    """A copy of ``rec`` with ``quat1``, ``quat2`` computed from its raw signals.

    ``bias1``, ``bias2`` get vqf's gyroscope bias estimates (rad/s), which the
    smoothers' gyroscope odometry uses.

    Parameters
    ----------
    rec : Recording
        Needs ``gyr1, gyr2, acc1, acc2`` (and ``mag1, mag2`` for 9D), uniformly sampled.
    method : {"vqf6d", "vqf9d", "vqf9d_norej", "vqf6d_offline", "vqf9d_offline"}
        6D (no magnetometer), 9D with vqf's magnetic disturbance rejection (its
        default), or 9D with the rejection switched off; ``*_offline``: vqf's
        acausal offline variant (for reprocessing; each dropout-free run fused on
        its own, the heading carried across each dropout, see :func:`fuse`).
    vqf_params : mapping, optional
        Extra vqf parameters (vqf's own names, e.g. ``tauAcc``, ``tauMag``).

    Notes
    -----
    Recommendation (what ``--orientation auto`` and :func:`auto_method` pick):
    to reprocess a recording with a batch smoother (``HeadingSmoother``,
    ``RelativeSmoother``), use the offline variant, ``"vqf6d_offline"`` (or
    ``"vqf9d_offline"`` with magnetometers): it estimates the gyroscope bias and
    filters with the whole recording, and every smoother gains from it (rig mean
    hinge-angle RMSE, offset removed, ``HeadingSmoother`` 0.82 -> 0.76 deg;
    docs/realdata.md). For a causal estimator that must run online
    (``HeadingFilter``, ``FixedLagSmoother``), use the online ``"vqf6d"`` /
    ``"vqf9d"`` so that the whole chain stays causal.
    """
    if method not in METHODS:
        raise ValueError(f'invalid orientation method "{method}" (valid: {", ".join(METHODS)})')
    m = METHODS[method]
    use_mag = m.magnetometer
    need = ["gyr1", "gyr2", "acc1", "acc2"] + (["mag1", "mag2"] if use_mag else [])
    rec.require(*need, who=f'orient(method="{method}")')
    ts = uniform_sample_time(rec.t)
    q = [
        fuse(getattr(rec, f"gyr{i}"), getattr(rec, f"acc{i}"), getattr(rec, f"mag{i}") if use_mag else None, ts,
             mag_rejection=m.mag_rejection, offline=m.offline, vqf_params=vqf_params, return_bias=True)
        for i in (1, 2)
    ]
    meta = dict(rec.meta, orientation=method)
    # only the new fields are checked: the raw signals are rec's, validated when it was made
    return replace_checked(rec, quat1=q[0][0], quat2=q[1][0], bias1=q[0][1], bias2=q[1][1], meta=meta)
