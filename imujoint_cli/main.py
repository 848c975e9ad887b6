"""The ``imujoint`` command line: parses arguments and calls the layers below.

Exit codes: 0 success, 2 bad input (one line on stderr, no traceback); warnings about the
input or the result as ``imujoint: warning: ...`` lines on stderr. Only input errors
(:class:`imujoint.InputError` and its subclasses, a usage error, a file the system cannot
read or write) exit with 2; any other exception is a bug and shows its traceback.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

__all__ = ["main"]


class UsageError(Exception):
    """A user error: reported as one line on stderr with exit code 2."""


def _parser() -> argparse.ArgumentParser:
    from estimators.registry import METHODS
    from imujoint.orientation import METHODS as ORIENTATIONS

    p = argparse.ArgumentParser(prog="imujoint", description="Joint angles from two IMUs across a hinge joint.")
    sub = p.add_subparsers(dest="command", required=True)
    e = sub.add_parser("estimate", help="estimate the joint angle of a recording")
    e.add_argument("input", help="recording: .npz, .csv or rig .mat")
    e.add_argument("--method", default="filter", help=f"estimator (valid: {', '.join(METHODS)}); default filter")
    e.add_argument("--axis1", help="joint axis in sensor-1 coordinates, e.g. 0,1,0")
    e.add_argument("--axis2", help="joint axis in sensor-2 coordinates, e.g. 0,1,0")
    e.add_argument("--orientation", default="auto", choices=["auto", "given", *ORIENTATIONS],
                   help="orientation source: given quaternions, or vqf fusion of the raw signals; auto = given if "
                        "present, else vqf9d with magnetometer, else vqf6d")
    e.add_argument("--resample", choices=["linear", "nearest"], default=None,
                   help="resample onto a uniform grid at the median rate first (linear: vectors linear, quaternions "
                        "slerp); default: as recorded (irregular sampling is reported, never changed silently)")
    e.add_argument("-o", "--output", required=True, help="output CSV: t, angle_deg, delta_deg, ...")
    e.add_argument("--plot", help="also write a PNG plot of angle and heading offset over time")
    e.add_argument("--no-align", action="store_true",
                   help="score against an optical reference as stored (no time-lag / frame alignment)")
    r = sub.add_parser("reproduce", help="reproduce the paper's tables and figures in simulation")
    r.add_argument("what", choices=["table1", "fig6", "fig7", "knee", "all"])
    r.add_argument("--runs", type=int, default=100, help="simulation runs per cell (default 100)")
    r.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    r.add_argument("--methods", default=None, help="comma-separated estimator names (default: all, and oracle)")
    r.add_argument("--out", default="docs/reproduction", help="folder for tables, CSVs and PNGs")
    r.add_argument("--seed", type=int, default=0, help="seed of the fig6 run")
    r.add_argument("--no-progress", action="store_true")
    return p


def _orientation_method(rec, choice: str) -> str | None:
    if choice == "given":
        if rec.quat1 is None or rec.quat2 is None:
            raise UsageError("--orientation given: the input has no quat1/quat2 columns; use vqf6d or vqf9d")
        return None
    if choice == "auto":
        if rec.quat1 is not None and rec.quat2 is not None:
            return None
        return "vqf9d" if rec.mag1 is not None and rec.mag2 is not None else "vqf6d"
    return choice


def _axis_option(option: str, text: str | None) -> np.ndarray | None:
    """``--axis1``/``--axis2`` text as (3,), or a UsageError naming the option."""
    if text is None:
        return None
    try:
        v = np.array([float(x) for x in text.replace(",", " ").split()])
    except ValueError:
        v = np.empty(0)
    if v.shape != (3,):
        raise UsageError(f"{option}: expected 3 comma-separated numbers, got {text!r}")
    if not np.isfinite(v).all() or not v.any():
        raise UsageError(f"{option}: expected a finite non-zero axis, got {text!r}")
    return v


def _output_path(option: str, path: str, taken: dict[str, str]) -> Path:
    """``path`` of an output option, its folder created and checked writable, or a UsageError naming the option.

    ``taken``: paths it must differ from, by description (e.g. ``{"the input": ...}``).
    """
    p = Path(path)
    for what, other in taken.items():
        if os.path.realpath(p) == os.path.realpath(other):
            raise UsageError(f"{option}: expected a path other than {what}, got {path!r}")
    if p.is_dir():
        raise UsageError(f"{option}: expected a file path, got the folder {path!r}")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=p.parent):
            pass
    except OSError as e:
        why = "not a folder" if isinstance(e, FileExistsError | NotADirectoryError) else e.strerror or str(e)
        raise UsageError(f"{option}: expected a writable folder, got {str(p.parent)!r} ({why})") from None
    if p.exists() and not os.access(p, os.W_OK):
        raise UsageError(f"{option}: expected a writable file, got {path!r} (permission denied)")
    return p


def _output_paths(args: argparse.Namespace) -> tuple[Path, Path | None]:
    """The -o and --plot paths, checked before anything is computed or written (no partial results)."""
    out = _output_path("-o", args.output, {"the input": args.input})
    if not args.plot:
        return out, None
    from matplotlib.figure import Figure

    kinds = Figure().canvas.get_supported_filetypes()
    ext = Path(args.plot).suffix.lower().lstrip(".")
    if ext and ext not in kinds:
        raise UsageError(f"--plot: expected an image file such as .png, .pdf or .svg, got {args.plot!r}")
    return out, _output_path("--plot", args.plot, {"the input": args.input, "the -o file": args.output})


def _estimate(args: argparse.Namespace) -> int:
    import imujoint
    from estimators.registry import make
    from eval.metrics import rmse_deg

    try:
        estimator = make(args.method)  # fails fast on an invalid name
    except ValueError as e:
        raise UsageError(str(e)) from None
    axis1, axis2 = _axis_option("--axis1", args.axis1), _axis_option("--axis2", args.axis2)
    out, plot = _output_paths(args)
    rec = imujoint.io.load(args.input, axis1=axis1, axis2=axis2)
    if rec.axis1 is None or rec.axis2 is None:
        raise UsageError(f"{args.input}: no joint axes; give --axis1 x,y,z --axis2 x,y,z or '# axis1:' lines")
    if args.resample:
        from imujoint.resample import METHODS as RESAMPLE, resample

        n0, rec = rec.n, resample(rec, method=args.resample)
        print(f"resampled {n0} samples to {rec.n} at {rec.meta['resampled']['rate']:.6g} Hz "
              f"(method {args.resample}: {RESAMPLE[args.resample]})")
    imujoint.plausibility.check_plausibility(rec)  # the raw signals, before any orientation stage
    om = _orientation_method(rec, args.orientation)
    if om is not None:
        rec = imujoint.orient(rec, om)
    scored = rec
    aligned = False
    optical = rec.truth is not None and rec.truth.quat1 is not None and rec.meta.get("format") == "rig-mat"
    if optical and not args.no_align:
        from eval.alignment import align_reference
        from eval.rig import reference_delta

        scored, alignment = align_reference(rec)  # glitch samples of the reference become NaN, excluded from scoring
        # the heading offset of the orientations against the reference: what a perfect correction would apply
        scored = scored.replace(truth=dataclasses.replace(scored.truth, delta=reference_delta(scored)))
        aligned = True
    est = estimator.run(rec)
    cols = {"t": est.t, "angle_deg": np.degrees(est.angle), "delta_deg": np.degrees(est.delta)}
    if est.delta_std is not None:
        cols["delta_std_deg"] = np.degrees(est.delta_std)
    truth = scored.truth
    if truth is not None and truth.angle is not None and truth.angle.ndim == 1:
        cols["true_angle_deg"] = np.degrees(truth.angle)
    with imujoint.io.atomic_write(out, newline="") as fh:  # whole or not at all
        w = csv.writer(fh)
        w.writerow(list(cols))
        w.writerows(np.column_stack(list(cols.values())).tolist())
    print(f"wrote {out} ({rec.n} samples, method {args.method}, orientation {om or 'given'})")
    if truth is not None and truth.angle is not None and truth.angle.ndim == 1:
        raw = rmse_deg(est.angle, truth.angle)
        off = rmse_deg(est.angle, truth.angle, remove_mean=True)
        how = "reference as stored"
        if aligned:
            how = (f"aligned reference (lag {alignment.lag * 1e3:.1f} ms, {alignment.n_glitch} glitch samples "
                   f"excluded)")
        print(f"joint-angle RMSE vs {how}: {raw:.2f} deg ({off:.2f} deg with the mean offset removed)")
        if truth.delta is not None:
            print(f"heading-offset RMSE vs reference: {rmse_deg(est.delta, truth.delta):.2f} deg")
    if plot is not None:
        from estimators.registry import NoCorrection
        from eval.plots import plot_estimate

        shown = {args.method: est} if args.method == "none" else {"no correction": NoCorrection().run(rec),
                                                                   args.method: est}
        p = plot_estimate(scored, shown, plot, title=Path(args.input).name)
        print(f"wrote {p}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``imujoint`` console script."""
    from imujoint import InputError

    from imujoint.plausibility import ImujointWarning

    args = _parser().parse_args(argv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ImujointWarning)
        try:
            rc = _estimate(args) if args.command == "estimate" else _reproduce(args)
        except (UsageError, InputError, OSError) as e:  # input errors only: anything else is a bug, with traceback
            print(f"imujoint: error: {e}", file=sys.stderr)
            return 2
    seen = set()
    for w in caught:  # ours as one line each (repeats once), others as Python shows them
        if issubclass(w.category, ImujointWarning):
            if str(w.message) not in seen:
                seen.add(str(w.message))
                print(f"imujoint: warning: {w.message}", file=sys.stderr)
        else:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    return rc


def _reproduce(args: argparse.Namespace) -> int:
    from eval import reproduce

    if args.runs < 1:
        raise UsageError(f"--runs: expected at least 1, got {args.runs}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers: expected at least 1, got {args.workers}")
    methods = tuple(m.strip() for m in args.methods.split(",")) if args.methods else None
    if methods:
        from estimators.registry import METHODS

        bad = [m for m in methods if m not in METHODS and m != "oracle"]
        if bad:
            raise UsageError(f'invalid method "{bad[0]}" (valid: {", ".join([*METHODS, "oracle"])})')
    todo = ["table1", "fig6", "fig7", "knee"] if args.what == "all" else [args.what]
    for what in todo:
        if what == "fig6":
            md = reproduce.fig6(args.seed, out=args.out, methods=methods)
        else:
            md = getattr(reproduce, what)(args.runs, out=args.out, workers=args.workers, methods=methods,
                                          progress=not args.no_progress)
        print(f"## {what}\n\n{md}")
    print(f"wrote tables, CSVs and figures to {args.out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
