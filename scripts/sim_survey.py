"""Accuracy survey of the simulation backend (the table in docs/simulation.md).

Run: ``python scripts/sim_survey.py [--seeds 10]``. Prints joint-angle RMSE (deg, mean ± std over seeds)
uncorrected and corrected with the paper's filter, and the mean of max |truth.delta| (deg).
"""

from __future__ import annotations

import argparse

import numpy as np

import sim
from estimators import HeadingFilter
from eval.metrics import rmse_deg
from imujoint.angles import joint_angle


def row(label: str, seeds: int, **kw) -> str:
    r = []
    for seed in range(seeds):
        rec = sim.simulate(seed=seed, **kw)
        off = rmse_deg(joint_angle(rec.quat1, rec.quat2, rec.axis1, rec.axis2), rec.truth.angle)
        on = rmse_deg(HeadingFilter().run(rec).angle, rec.truth.angle)
        r.append((off, on, np.degrees(np.abs(rec.truth.delta).max())))
    m, s = np.mean(r, 0), np.std(r, 0)
    return f"| {label} | {m[0]:.1f} ± {s[0]:.1f} | {m[1]:.1f} ± {s[1]:.1f} | {m[2]:.0f} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=10)
    n = ap.parse_args().seeds
    print("| scenario / disturbance / orientation | uncorrected | corrected | max abs delta |")
    print("|---|---|---|---|")
    for scen in ("finger", "knee"):
        for dist in (None, "recorded", "dipoles"):
            for ori in ("vqf9d_norej", "vqf9d"):
                print(row(f"{scen} / {dist} / {ori}", n, scenario=scen, disturbance=dist, orientation=ori))
    for kw in ({"es_deg": 5.0}, {"ej_deg": 5.0}):
        k, v = next(iter(kw.items()))
        print(row(f"finger / recorded / vqf9d_norej, {k[:2].upper()} = {v:g} deg", n, disturbance="recorded", **kw))


if __name__ == "__main__":
    main()
