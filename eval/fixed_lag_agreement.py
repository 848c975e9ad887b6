"""Agreement of the incremental fixed-lag window with the full re-solve per sample, on the rig and in simulation.

Run ``python -m eval.fixed_lag_agreement [--shared PATH] [--seeds 2]``. For each recording (the five rig
trials with vqf 6D orientations, when the shared data are present; simulation families: finger / knee /
horizontal scenarios, recorded / dipole / no disturbance, sensor-to-segment and joint errors, 6D
orientations) and each configuration (the defaults; no M-estimator with the random-walk drift, "linear"),
``FixedLagSmoother()`` (``solver="incremental"``, default ``relin_tol``) against
``FixedLagSmoother(solver="reference")`` (Gauss-Newton on the whole window at every sample):

- RMS and largest difference (deg) of the final estimates ``delta`` and of the newest ones;
- the largest difference of the joint angle (deg);
- hinge factors relinearised per sample, and the time ratio reference / incremental.

Prints a Markdown table (docs/smoothers.md, "Fixed-lag smoother").
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Iterator, Sequence

import numpy as np

import sim
from estimators.fixed_lag import FixedLagSmoother
from estimators.graph import heading_window as hw
from imujoint import Recording
from imujoint import quat as Q

__all__ = ["recordings", "compare", "main"]

CONFIGS = {"default": {}, "linear": {"robust": "none", "drift": "random_walk"}}

#: Simulation families: (label, keyword arguments of :func:`sim.simulate`).
FAMILIES = [
    ("finger, recorded", {"scenario": "finger", "disturbance": "recorded"}),
    ("knee, dipoles", {"scenario": "knee", "disturbance": "dipoles"}),
    ("horizontal, none", {"scenario": "horizontal", "disturbance": None}),
    ("finger, ES 10, EJ 10", {"scenario": "finger", "disturbance": "recorded", "es_deg": 10.0, "ej_deg": 10.0}),
    ("knee, ES 20, EJ 20", {"scenario": "knee", "disturbance": "recorded", "es_deg": 20.0, "ej_deg": 20.0}),
]


def recordings(shared: str | None, seeds: int) -> Iterator[tuple[str, Recording]]:
    """The rig trials (if present) and ``seeds`` runs of every simulation family, labelled."""
    from eval.rig import prepare_trial, trial_paths

    for p in trial_paths(shared):
        yield f"rig {p.stem[5:]}", prepare_trial(p)[2]
    for label, kw in FAMILIES:
        for seed in range(seeds):
            yield f"sim {label}, seed {seed}", sim.simulate(seed=seed, **kw)


def _deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.degrees(np.abs(Q.wrap_to_pi(a - b)))
    return d[np.isfinite(d)]


def compare(rec: Recording, cfg: dict) -> dict[str, float]:
    """The figures of the module docstring for one recording and configuration."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        ref = FixedLagSmoother(solver="reference", **cfg).run(rec)
        t1 = time.perf_counter()
        fl = FixedLagSmoother(**cfg)
        inc = fl.run(rec)
        t2 = time.perf_counter()
    d, dn, da = _deg(inc.delta, ref.delta), _deg(inc.info["delta_newest"], ref.info["delta_newest"]), \
        _deg(inc.angle, ref.angle)
    return {"rms": float(np.sqrt(np.mean(d ** 2))), "max": float(d.max()),
            "rms_newest": float(np.sqrt(np.mean(dn ** 2))), "max_angle": float(da.max()) if da.size else np.nan,
            "relin": float(fl._ctr[hw.C_RELIN]) / rec.n, "speedup": (t1 - t0) / (t2 - t1), "n": rec.n}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", default=None, help="shared data folder (default: $IMUJOINT_SHARED or ../shared)")
    ap.add_argument("--seeds", type=int, default=2, help="runs per simulation family")
    a = ap.parse_args(argv)
    print("| recording | config | N | delta RMS / max (deg) | newest RMS (deg) | angle max (deg) | "
          "relinearised / sample | time reference / incremental |")
    print("|---|---|---|---|---|---|---|---|")
    worst = 0.0
    for label, rec in recordings(a.shared, a.seeds):
        for name, cfg in CONFIGS.items():
            r = compare(rec, cfg)
            worst = max(worst, r["rms"], r["rms_newest"])
            print(f"| {label} | {name} | {r['n']} | {r['rms']:.1e} / {r['max']:.1e} | {r['rms_newest']:.1e} | "
                  f"{r['max_angle']:.1e} | {r['relin']:.2f} | {r['speedup']:.0f}x |", flush=True)
    print(f"\nlargest RMS difference: {worst:.1e} deg (bound 0.002 deg)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
