"""Peak memory of every registered estimator on a 1-hour 100 Hz recording, against a documented bound.

Run: ``python benchmarks/bench_memory.py [--minutes 60] [--methods a,b]``. Each estimator
runs in its own child process on the synthetic hinge recording of
``benchmarks/synthetic.py`` (360,000 samples for 1 hour). Printed per estimator:

- ``peak``: the child's peak resident set size during ``run`` (``VmHWM``, reset just
  before it through /proc/self/clear_refs) minus its resident size then (interpreter,
  libraries, compiled kernels and the recording are excluded), i.e. what the estimate
  itself costs, gtsam's C++ allocations included;
- ``bytes/sample``: ``peak`` over the number of samples.

The bound (:data:`BOUND_BYTES_PER_SAMPLE`, 4 KiB per sample, 1.4 GiB for 1 hour) is
checked for every estimator; the exit code is 1 if any exceeds it. The reason for the
bound: the outputs alone (angle, delta, delta_std and two quaternion series: 11
float64 per sample) take 88 bytes per sample, and a batch solver of the banded problems
holds a few dozen such per-sample arrays at once; 4 KiB per sample leaves a 1-hour
recording within the memory of a laptop beside the data (0.2 GiB).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

#: Largest accepted peak memory of an estimate, bytes per sample.
BOUND_BYTES_PER_SAMPLE = 4096
RATE = 100.0


def _reset_peak() -> bool:
    """Reset the peak resident size of this process (Linux >= 4.0: ``5`` into /proc/self/clear_refs)."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _status_kib(key: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    raise KeyError(key)


def _child(name: str, path: str) -> None:
    import ctypes
    import warnings

    from synthetic import hinge_recording

    import imujoint
    from estimators.registry import make

    warnings.simplefilter("ignore")
    make(name).run(hinge_recording(200, rate=RATE, seed=2))  # compile kernels, load libraries
    rec = imujoint.io.load(path)  # the recording's arrays only, no temporaries of its generation
    est = make(name)
    ctypes.CDLL(None).malloc_trim(0)  # freed heap back to the system, so that reuse does not hide growth
    if not _reset_peak():
        raise SystemExit("needs Linux /proc/self/clear_refs to reset the peak resident size")
    before = _status_kib("VmRSS")
    t0 = time.perf_counter()
    out = est.run(rec)
    seconds = time.perf_counter() - t0
    peak = _status_kib("VmHWM")
    assert out.angle.shape[0] == rec.n
    print(json.dumps({"method": name, "samples": rec.n, "peak": max(peak - before, 0) * 1024, "seconds": seconds}))


def measure(name: str, path: str) -> dict:
    """Run estimator ``name`` once on the recording saved at ``path`` in a child process: its JSON result
    (``method``, ``samples``, ``peak`` bytes, ``seconds``); RuntimeError with the child's last line on failure."""
    r = subprocess.run([sys.executable, __file__, "--child", name, path], capture_output=True, text=True,
                       env={**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"})
    if r.returncode != 0:
        raise RuntimeError(r.stderr.strip().splitlines()[-1] if r.stderr.strip() else f"exit code {r.returncode}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="recording length (default 60 min)")
    ap.add_argument("--methods", default=None, help="comma-separated estimator names (default: all registered)")
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        _child(a.child[0], a.child[1])
        return 0
    import tempfile

    from synthetic import hinge_recording

    import imujoint
    from estimators.registry import METHODS

    names = a.methods.split(",") if a.methods else list(METHODS)
    n = int(round(a.minutes * 60 * RATE))
    print(f"peak memory of each estimate, {n} samples ({a.minutes:g} min at {RATE:g} Hz); bound "
          f"{BOUND_BYTES_PER_SAMPLE} bytes/sample = {BOUND_BYTES_PER_SAMPLE * n / 2**20:.0f} MiB\n")
    print("| method | peak (MiB) | bytes/sample | run (s) | within bound |\n|---|---|---|---|---|")
    over = False
    tmp = tempfile.TemporaryDirectory()
    path = str(Path(tmp.name) / "rec.npz")
    rec = hinge_recording(n, rate=RATE, seed=1)
    imujoint.io.save(path, rec.replace(truth=None))
    for name in names:
        try:
            d = measure(name, path)
        except RuntimeError as e:
            print(f"| {name} | failed: {e} |")
            over = True
            continue
        per = d["peak"] / n
        ok = per <= BOUND_BYTES_PER_SAMPLE
        over |= not ok
        print(f"| {name} | {d['peak'] / 2**20:.0f} | {per:.0f} | {d['seconds']:.1f} | "
              f"{'yes' if ok else 'NO'} |", flush=True)
    return 1 if over else 0


if __name__ == "__main__":
    raise SystemExit(main())
