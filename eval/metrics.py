"""Error metrics of joint angles and heading offsets (rad in, rad out unless ``_deg``)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from imujoint.quat import wrap_to_pi

__all__ = ["angle_error", "rmse", "rmse_deg", "split_rmse_deg", "binned_sse_deg", "NEAR_VERTICAL_DEG",
           "INCLINATION_BINS_DEG"]

#: Joint axis within this many degrees of vertical counts as near the singularity.
NEAR_VERTICAL_DEG = 10.0
#: Default joint-axis inclination bin edges, deg from vertical.
INCLINATION_BINS_DEG = (0, 2.5, 5, 7.5, 10, 15, 20, 30, 45, 60, 90)


def angle_error(est: ArrayLike, ref: ArrayLike, *, remove_mean: bool = False,
                mask: ArrayLike | None = None) -> NDArray[np.float64]:
    """Wrapped error ``est - ref`` (N,) rad; NaN where either is NaN or ``mask`` is False.

    ``remove_mean`` subtracts the mean error over the valid samples (a constant
    offset, e.g. the unknown zero of a reference system).
    """
    a, b = np.asarray(est, dtype=float), np.asarray(ref, dtype=float)
    if a.ndim and b.ndim and a.shape != b.shape:
        raise ValueError(f"angle_error: expected est and ref of the same shape (or a scalar), got {a.shape} and "
                         f"{b.shape}")
    e = wrap_to_pi(a - b)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != e.shape:
            raise ValueError(f"angle_error: expected mask of shape {e.shape}, got {m.shape}")
        e = np.where(m, e, np.nan)
    if remove_mean:
        ok = np.isfinite(e)
        if ok.any():
            # circular mean, so an offset near +-pi is removed correctly
            m = np.arctan2(np.mean(np.sin(e[ok])), np.mean(np.cos(e[ok])))
            e = wrap_to_pi(e - m)
    return e


def rmse(est: ArrayLike, ref: ArrayLike, *, remove_mean: bool = False, mask: ArrayLike | None = None) -> float:
    """Root-mean-square of :func:`angle_error` over its finite samples, rad (NaN if none)."""
    e = angle_error(est, ref, remove_mean=remove_mean, mask=mask)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e * e))) if e.size else float("nan")


def rmse_deg(est: ArrayLike, ref: ArrayLike, *, remove_mean: bool = False, mask: ArrayLike | None = None) -> float:
    """:func:`rmse` in degrees."""
    return float(np.degrees(rmse(est, ref, remove_mean=remove_mean, mask=mask)))


def split_rmse_deg(est: ArrayLike, ref: ArrayLike, axis_inclination: ArrayLike,
                   threshold_deg: float = NEAR_VERTICAL_DEG) -> dict[str, float]:
    """RMSE (deg) overall, with the joint axis within ``threshold_deg`` of vertical, and the rest.

    ``axis_inclination`` (N,) rad is the angle between the joint axis and the vertical;
    samples where it is NaN count in ``all`` only. ``near_fraction``: share of the
    samples with a finite inclination that are near vertical (NaN if there are none).
    """
    inc = np.degrees(np.asarray(axis_inclination, dtype=float))
    known = np.isfinite(inc)
    near = known & (inc < threshold_deg)
    return {
        "all": rmse_deg(est, ref),
        "near_vertical": rmse_deg(est, ref, mask=near),
        "other": rmse_deg(est, ref, mask=known & ~near),
        "near_fraction": float(np.sum(near) / np.sum(known)) if known.any() else float("nan"),
    }


def binned_sse_deg(err: ArrayLike, inclination: ArrayLike,
                   bins_deg: tuple[float, ...] = INCLINATION_BINS_DEG) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Sum of squared errors (deg^2) and sample counts per inclination bin: ``(sse, n)``, each (len(bins_deg) - 1,).

    ``err`` (N,) rad (wrapped here), ``inclination`` (N,) rad (0 = joint axis vertical);
    samples with a NaN in either are left out. Bins are ``[lo, hi)``, the last one
    ``[lo, hi]``. Sums and counts pool across runs: RMS = sqrt(sum sse / sum n).
    """
    e = np.degrees(wrap_to_pi(np.asarray(err, float)))
    inc = np.degrees(np.asarray(inclination, float))
    edges = np.asarray(bins_deg, float)
    ok = np.isfinite(e) & np.isfinite(inc) & (inc >= edges[0]) & (inc <= edges[-1])
    idx = np.clip(np.searchsorted(edges, inc[ok], side="right") - 1, 0, edges.size - 2)  # the last bin is closed
    sse = np.bincount(idx, weights=e[ok] ** 2, minlength=edges.size - 1)
    n = np.bincount(idx, minlength=edges.size - 1).astype(np.int64)
    return sse, n
