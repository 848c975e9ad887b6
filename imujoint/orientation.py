"""Orientation stage: raw gyr/acc[/mag] -> ``quat1``, ``quat2`` with the vqf package.

References
----------
D. Laidig and T. Seel, "VQF: Highly Accurate IMU Orientation Estimation with Bias
Estimation and Magnetic Disturbance Rejection", Information Fusion 91, 2023,
doi:10.1016/j.inffus.2022.10.014.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from .checks import is_real
from .recording import InputError, Recording

__all__ = ["orient", "fuse", "METHODS", "OrientationMethod", "uniform_sample_time", "check_vqf_params"]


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


def uniform_sample_time(t: NDArray[np.float64], tol: float = 0.05) -> float:
    """Sample time (s) of uniformly sampled ``t``; :class:`InputError` if not uniform within ``tol``."""
    if t.size < 2:
        raise InputError(f"t: expected at least 2 samples, got {t.size}")
    d = np.diff(t)
    ts = float(np.median(d))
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
) -> NDArray[np.float64] | tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Fuse one IMU's raw signals into orientations (N, 4) with vqf.

    Online (default): ``vqf.VQF``, causal. Dropout rows (NaN in gyr or acc, or in
    mag when given) yield NaN quaternions; the filter state is carried across the
    gap unchanged. ``offline``: ``vqf.offlineVQF`` (acausal, uses the whole
    recording); each run of valid rows between dropouts is fused on its own. With
    ``return_bias`` also vqf's gyroscope bias estimate (N, 3) rad/s, the bias its
    integration subtracted at each sample (NaN in dropout rows).
    """
    import vqf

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
    if offline and edges.size > 2:
        warnings.warn(f"offline vqf: the {edges.size // 2} dropout-free runs are fused separately, so each "
                      "starts with its own heading (6D: an arbitrary one) and the heading offset jumps at every "
                      "dropout; use the online variant to carry the heading across dropouts", RuntimeWarning,
                      stacklevel=3)
    for a, b in zip(edges[::2], edges[1::2]):
        g = np.ascontiguousarray(gyr[a:b])
        ac = np.ascontiguousarray(acc[a:b])
        m = None if mag is None else np.ascontiguousarray(mag[a:b])
        res = vqf.offlineVQF(g, ac, m, ts, params) if offline else f.updateBatch(g, ac, m)
        out[a:b] = res[key]
        bias[a:b] = res["bias"]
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
        acausal offline variant (for reprocessing; each dropout-free run fused on its own).
    vqf_params : mapping, optional
        Extra vqf parameters (vqf's own names, e.g. ``tauAcc``, ``tauMag``).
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
    return rec.replace(quat1=q[0][0], quat2=q[1][0], bias1=q[0][1], bias2=q[1][1], meta=meta)
