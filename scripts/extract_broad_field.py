"""Extract the earth-frame magnetic field of BROAD trials 30 and 31 into ``sim/data/broad_field.npz``.

The field in the (optical, ENU) earth frame is ``opt_quat * imu_mag * opt_quat^-1``.
Optical dropouts (NaN rows) are bridged by linear interpolation in time, the
field is low-pass filtered (zero-phase Butterworth, 4th order, cutoff 8 Hz) and
resampled from 285.714 Hz to 100 Hz. The homogeneous reference of each trial is
the median field over the samples outside the movement phases (the IMU lay at
rest away from the magnet), and the default replay start is the beginning of
the window of the trial with the largest mean deviation from it.

Usage::

    python scripts/extract_broad_field.py [--broad DIR] [--out FILE]

Source: D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD - A Benchmark for
Robust Inertial Orientation Estimation", Data 6(7), 2021 (dlaidig/broad,
commit 7e2f8189), licence CC BY 4.0.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

TRIALS = {30: "30_disturbed_stationary_magnet_C.hdf5", 31: "31_disturbed_stationary_magnet_D.hdf5"}
RATE = 100.0  # Hz, output sampling rate
CUTOFF = 8.0  # Hz, low-pass cutoff before resampling
WINDOW = 12.0  # s of recording time used to find the strongest part (22 s replayed 3x slower, plus lag)
ROOT = Path(__file__).resolve().parents[1]


def default_broad_dir() -> Path:
    """``$IMUJOINT_SHARED/data/broad`` if set, else ``<repo>/../shared/data/broad``."""
    shared = os.environ.get("IMUJOINT_SHARED")
    base = Path(shared) if shared else ROOT.parent / "shared"
    return base / "data" / "broad"


def _rotate(q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    w, u = q[:, :1], q[:, 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def extract_trial(path: Path) -> dict[str, NDArray]:
    """Earth-frame field (M, 3) uT at 100 Hz, its homogeneous reference (3,) uT and default start (s)."""
    import h5py
    from scipy.signal import butter, sosfiltfilt

    with h5py.File(path, "r") as h:
        fs = float(h.attrs["sampling_rate"])
        mag = np.asarray(h["imu_mag"], dtype=float)
        q = np.asarray(h["opt_quat"], dtype=float)
        movement = np.asarray(h["movement"], dtype=bool)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    b = _rotate(q, mag)
    t = np.arange(b.shape[0]) / fs
    ok = np.isfinite(b).all(axis=1)
    b = np.stack([np.interp(t, t[ok], b[ok, k]) for k in range(3)], axis=1)
    sos = butter(4, CUTOFF, fs=fs, output="sos")
    b = sosfiltfilt(sos, b, axis=0)
    t_out = np.arange(int(np.floor(t[-1] * RATE)) + 1) / RATE
    out = np.stack([np.interp(t_out, t, b[:, k]) for k in range(3)], axis=1)
    ref = np.median(b[~movement & ok], axis=0)
    dev = np.linalg.norm(out - ref, axis=1)
    w = int(WINDOW * RATE)
    mean_dev = np.convolve(dev, np.ones(w) / w, mode="valid")
    start = float(np.argmax(mean_dev) / RATE)
    return {"field": out.astype(np.float32), "ref": ref.astype(np.float32), "start": np.float64(start)}


def extract(broad_dir: Path) -> dict[str, NDArray]:
    """All arrays of ``broad_field.npz``: ``field_<k>``, ``ref_<k>``, ``start_<k>`` per trial k, ``rate``."""
    arrays: dict[str, NDArray] = {"rate": np.float64(RATE), "trials": np.array(sorted(TRIALS))}
    for trial, name in TRIALS.items():
        for k, v in extract_trial(broad_dir / name).items():
            arrays[f"{k}_{trial}"] = v
    return arrays


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--broad", type=Path, default=default_broad_dir(), help="folder with the BROAD hdf5 trials")
    ap.add_argument("--out", type=Path, default=ROOT / "sim" / "data" / "broad_field.npz", help="output npz")
    args = ap.parse_args()
    arrays = extract(args.broad)
    np.savez_compressed(args.out, **arrays)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1024:.0f} kB); "
          + ", ".join(f"trial {k}: start {float(arrays[f'start_{k}']):.2f} s" for k in TRIALS))


if __name__ == "__main__":
    main()
