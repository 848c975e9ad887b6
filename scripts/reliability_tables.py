"""The reliability tables of docs/reliability.md: each bad input and what the library does; gaps and singularity.

Run: ``python scripts/reliability_tables.py``. Prints two markdown tables:

1. every bad input tried (applied to one simulated recording, finger scale, seed 0):
   what :class:`imujoint.Recording` or :func:`imujoint.plausibility.check_plausibility`
   does with it (error / warning / accepted) and the message;
2. per registered estimator: the behaviour on a 4 s dropout of every signal in the
   middle of that recording (angle during the gap, RMSE in the 2 s after it against
   the same samples without the gap) and on a permanent singularity (joint axis
   vertical throughout: the warning, ``info["observability"]["rating"]`` and the
   median ``delta_std``).
"""

from __future__ import annotations

import math
import sys
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fuzzing import vertical_axis  # noqa: E402

import sim  # noqa: E402
from estimators.registry import METHODS, make  # noqa: E402
from imujoint import InputError, Recording  # noqa: E402
from imujoint import quat as Q  # noqa: E402
from imujoint.plausibility import UnobservableWarning, check_plausibility  # noqa: E402


def _cases(rec: Recording) -> list[tuple[str, Callable[[], Recording]]]:
    r = rec
    rng = np.random.default_rng(0)
    nan_row = np.array(r.gyr1)
    nan_row[5, 1] = np.nan
    inf_row = np.array(r.acc1)
    inf_row[7, 0] = np.inf
    t_dup = np.array(r.t)
    t_dup[10] = t_dup[9]
    t_back = np.array(r.t)
    t_back[10] = t_back[8]
    qn = np.array(r.quat1)
    qn[3] *= 1.1
    jitter = np.concatenate([[0.0], np.cumsum(rng.uniform(0.007, 0.013, r.n - 1))])
    keep = np.r_[0:300, 330:r.n]
    return [
        ("signal of the wrong shape (gyr1 (N, 2))", lambda: r.replace(gyr1=r.gyr1[:, :2])),
        ("partly NaN row", lambda: r.replace(gyr1=nan_row)),
        ("infinite value", lambda: r.replace(acc1=inf_row)),
        ("duplicated time stamp", lambda: r.replace(t=t_dup)),
        ("time going back", lambda: r.replace(t=t_back)),
        ("quaternion norm 1.1", lambda: r.replace(quat1=qn)),
        ("zero joint axis", lambda: r.replace(axis1=[0, 0, 0])),
        ("time as datetime64", lambda: r.replace(t=np.datetime64("2020-01-01")
                                                  + (r.t * 1e3).astype("timedelta64[ms]"))),
        ("quaternions x, y, z, w", lambda: r.replace(quat1=r.quat1[:, [1, 2, 3, 0]])),
        ("quaternions x, y, z, w, without gyroscopes", lambda: r.replace(quat2=r.quat2[:, [1, 2, 3, 0]], gyr1=None,
                                                                         gyr2=None)),
        ("quaternions earth -> sensor (conjugate)", lambda: r.replace(quat1=r.quat1 * [1, -1, -1, -1])),
        ("quaternions of another recording", lambda: r.replace(quat1=Q.random(r.n, rng))),
        ("gyroscope in deg/s", lambda: r.replace(gyr1=np.degrees(r.gyr1))),
        ("gyroscope in deg/s, no orientations", lambda: r.replace(gyr1=np.degrees(r.gyr1), quat1=None, quat2=None)),
        ("gyroscope in deg/s, nothing else", lambda: Recording(t=r.t, gyr1=np.degrees(r.gyr1))),
        ("gyroscope 3x too large", lambda: r.replace(gyr2=3 * r.gyr2)),
        ("accelerometer in g", lambda: r.replace(acc1=r.acc1 / 9.80665)),
        ("accelerometer in mg", lambda: r.replace(acc2=r.acc2 / 9.80665 * 1000)),
        ("magnetometer in G (both)", lambda: r.replace(mag1=r.mag1 / 100, mag2=r.mag2 / 100)),
        ("magnetometers in uT and nT", lambda: r.replace(mag2=r.mag2 * 1000)),
        ("magnetometer normalised to 1e-3", lambda: r.replace(mag1=r.mag1 * 1e-3 / 50, mag2=r.mag2 * 1e-3 / 50)),
        ("time in milliseconds", lambda: r.replace(t=r.t * 1e3)),
        ("time in microseconds", lambda: r.replace(t=r.t * 1e6)),
        ("sampling at 1 MHz", lambda: r.replace(t=r.t * 1e-4)),
        ("irregular sampling (+-30 %)", lambda: r.replace(t=jitter)),
        ("30 samples missing (no NaN rows)", lambda: r.slice(0, None).__class__(
            t=r.t[keep], quat1=r.quat1[keep], quat2=r.quat2[keep], gyr1=r.gyr1[keep], gyr2=r.gyr2[keep],
            axis1=r.axis1, axis2=r.axis2)),
        ("sensor 1's gyroscope repeated as sensor 2's", lambda: r.replace(gyr2=r.gyr1)),
        ("sensor 1's orientation repeated as sensor 2's", lambda: r.replace(quat2=r.quat1)),
    ]


def _outcome(make_rec: Callable[[], Recording]) -> tuple[str, str]:
    try:
        rec = make_rec()
    except InputError as e:
        return "error (Recording)", str(e)
    try:
        found = check_plausibility(rec, emit=False)
    except InputError as e:
        return "error", str(e)
    errors = [f for f in found if f.severity == "error"]
    if errors:
        return "error", errors[0].message
    if found:
        return "warning", "; ".join(f.message for f in found)
    return "accepted", ""


def bad_input_table(rec: Recording) -> str:
    lines = ["| bad input | what the library does | message |", "|---|---|---|"]
    for name, fn in _cases(rec):
        what, msg = _outcome(fn)
        cell = msg.replace("|", "\\|")  # a literal bar inside a table cell
        lines.append(f"| {name} | {what} | {cell} |")
    return "\n".join(lines) + "\n"


def estimator_table(rec: Recording) -> str:
    gap = (rec.t >= rec.t[0] + 6.0) & (rec.t < rec.t[0] + 10.0)
    after = (rec.t >= rec.t[0] + 10.0) & (rec.t < rec.t[0] + 12.0)
    kw = {}
    for f in ("quat1", "quat2", "gyr1", "gyr2", "acc1", "acc2", "mag1", "mag2"):
        a = np.array(getattr(rec, f))
        a[gap] = np.nan
        kw[f] = a
    holed = rec.replace(**kw)
    vert = vertical_axis(1000)
    lines = ["| estimator | angle during the 4 s gap | RMSE 2 s after the gap (deg) | same samples, no gap (deg) | "
             "vertical axis throughout: warning | rating | median delta_std (deg) |", "|---|---|---|---|---|---|---|"]
    for name in METHODS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            full, holey = make(name).run(rec), make(name).run(holed)
        def rmse(e):
            d = np.angle(np.exp(1j * (e.angle[after] - rec.truth.angle[after])))
            return math.degrees(float(np.sqrt(np.mean(d**2))))
        nan = int(np.isnan(holey.angle[gap]).sum())
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            ev = make(name).run(vert)
        warned = any(issubclass(w.category, UnobservableWarning) for w in caught)
        std = "-" if ev.delta_std is None else f"{math.degrees(float(np.median(ev.delta_std))):.0f}"
        lines.append(f"| {name} | NaN in {nan} of {int(gap.sum())} samples | {rmse(holey):.2f} | {rmse(full):.2f} | "
                     f"{'yes' if warned else 'NO'} | {ev.info['observability']['rating']:.2f} | {std} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    rec = sim.simulate(seed=0, duration=14.0, warmup=5.0)
    print("## Bad inputs\n")
    print(bad_input_table(rec))
    print("## Gaps and permanent singularity, per estimator\n")
    print(estimator_table(rec))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
