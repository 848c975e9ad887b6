"""Throughput of HeadingFilter.run against qmt.headingCorrection (constraint 1d_corr) on the same data.

Run: ``python benchmarks/bench_filter.py [--minutes 60] [--repeat 5]``. Prints samples/s of both and their
ratio, measured in one run on one core.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from synthetic import best_time, hinge_recording  # noqa: E402

from estimators import HeadingFilter  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--minutes", type=float, default=60.0, help="recording length at 100 Hz (default 60)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--qmt-minutes", type=float, default=None,
                    help="length used for qmt (default: the same); throughput is per sample either way")
    a = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    n = int(a.minutes * 60 * 100)
    rec = hinge_recording(n)
    f = HeadingFilter()
    f.run(rec.slice(0, 100))  # compile
    t_ours = best_time(lambda: f.run(rec), a.repeat)
    print(f"HeadingFilter.run: {n} samples in {t_ours * 1e3:.1f} ms -> {n / t_ours / 1e6:.2f} M samples/s")
    try:
        import qmt
    except ImportError:
        print("qmt not installed (pip install -e '.[bench]'): no ratio")
        return
    nq = n if a.qmt_minutes is None else int(a.qmt_minutes * 60 * 100)
    rq = rec.slice(0, nq)
    settings = {"constraint": "1d_corr"}
    t_qmt = best_time(lambda: qmt.headingCorrection(rq.gyr1, rq.gyr2, rq.quat1, rq.quat2, rq.t, rq.axis1, None,
                                                estSettings=settings), max(1, min(a.repeat, 2)))
    print(f"qmt.headingCorrection(1d_corr): {nq} samples in {t_qmt:.2f} s -> {nq / t_qmt / 1e3:.1f} k samples/s")
    print(f"ratio (ours / qmt throughput): {(n / t_ours) / (nq / t_qmt):.0f}x")


if __name__ == "__main__":
    main()
