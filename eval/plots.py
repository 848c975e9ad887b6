"""Plots of estimates: joint angle and heading offset over time, near-vertical periods shaded."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from imujoint import Estimate, Recording
from imujoint.io import atomic_write

from .metrics import NEAR_VERTICAL_DEG

__all__ = ["plot_estimate", "shade_near_vertical", "save_figure"]


def save_figure(fig, path: str | Path, dpi: int = 120) -> Path:
    """Save a matplotlib figure as ``path`` (folders created; written whole or not at all) and close it.

    The format follows the suffix (``.png`` when there is none).
    """
    import matplotlib.pyplot as plt

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_write(p, "wb") as fh:
            fig.savefig(fh, dpi=dpi, format=p.suffix.lstrip(".").lower() or "png")
    finally:
        plt.close(fig)
    return p


def shade_near_vertical(ax, t: np.ndarray, inclination: np.ndarray | None,
                        threshold_deg: float = NEAR_VERTICAL_DEG) -> None:
    """Shade the periods where the joint axis is within ``threshold_deg`` of vertical."""
    if inclination is None:
        return
    near = np.degrees(inclination) < threshold_deg
    edges = np.flatnonzero(np.diff(np.concatenate([[0], near.astype(np.int8), [0]])))
    for k, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
        ax.axvspan(t[a], t[min(b, t.size - 1)], color="orange", alpha=0.25, lw=0,
                   label=f"axis < {threshold_deg:g} deg from vertical" if k == 0 else None)


def _unwrap_nan(x: np.ndarray, like: np.ndarray | None = None) -> np.ndarray:
    """``x`` (N,) rad unwrapped over its finite samples (NaN kept), on the 2 pi branch nearest ``like``."""
    x = np.asarray(x, dtype=float)
    y = np.full(x.shape, np.nan)
    ok = np.isfinite(x)
    if not ok.any():
        return y
    y[ok] = np.unwrap(x[ok])
    if like is not None:
        both = ok & np.isfinite(like)
        if both.any():
            y -= 2.0 * np.pi * np.round(np.median(y[both] - like[both]) / (2.0 * np.pi))
    return y


def plot_estimate(rec: Recording, estimates: dict[str, Estimate], path: str | Path, title: str = "") -> Path:
    """Joint angle (top) and heading offset (bottom) over time, in degrees, saved as PNG.

    ``estimates`` maps a label to an Estimate; the truth of ``rec`` is drawn where present.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    truth = rec.truth
    incl = None if truth is None else truth.axis_inclination
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(10, 6), constrained_layout=True)
    for ax in (a1, a2):
        shade_near_vertical(ax, rec.t, incl)
    if truth is not None and truth.angle is not None and truth.angle.ndim == 1:
        a1.plot(rec.t, np.degrees(truth.angle), "k-", lw=1.2, label="reference")
    ref = None
    if truth is not None and truth.delta is not None:
        ref = _unwrap_nan(truth.delta)
        a2.plot(rec.t, np.degrees(ref), "k-", lw=1.2, label="reference")
    lo, hi = np.inf, -np.inf
    band = raw_label = True
    for i, (label, est) in enumerate(estimates.items()):
        color = f"C{i % 10}"  # the same colour for a method in both panels
        a1.plot(est.t, np.degrees(est.angle), lw=0.9, color=color, label=label)
        du = _unwrap_nan(est.delta, ref)
        d = np.degrees(du)
        a2.plot(est.t, d, lw=0.9, color=color)  # NaN (dropouts) leave gaps
        if np.isfinite(d).any():
            lo, hi = min(lo, float(np.nanmin(d))), max(hi, float(np.nanmax(d)))
        if est.delta_std is not None:
            s2 = 2.0 * np.degrees(est.delta_std)
            a2.fill_between(est.t, d - s2, d + s2, color=color, alpha=0.2, lw=0,
                            label="+-2 std (smoothers)" if band else None)
            band = False
        raw = est.info.get("delta_raw")
        if raw is not None:  # per-sample values, each brought to the branch of the estimate
            raw = du + np.angle(np.exp(1j * (np.asarray(raw, dtype=float) - du)))
            a2.plot(est.t, np.degrees(raw), lw=0.4, alpha=0.5, color=color,
                    label="per-sample delta, eq. (8)" if raw_label else None)
            raw_label = False
    if np.isfinite(lo):  # the estimates set the scale; eq. (8) spikes near vertical may leave it
        if ref is not None:
            td = np.degrees(ref[np.isfinite(ref)])
            lo, hi = (min(lo, float(td.min())), max(hi, float(td.max()))) if td.size else (lo, hi)
        pad = max(5.0, 0.1 * (hi - lo))
        a2.set_ylim(lo - pad, hi + pad)
    a1.set_ylabel("joint angle [deg]")
    a2.set_ylabel("heading offset delta [deg]")
    a2.set_xlabel("time [s]")
    a1.legend(loc="upper right", fontsize=8)
    a2.legend(loc="upper right", fontsize=8)
    if title:
        a1.set_title(title)
    return save_figure(fig, path)
