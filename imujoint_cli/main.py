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
    e.add_argument("input", help="recording: .npz, .csv, rig .mat or OpenSense .sto; or a folder or a quoted glob "
                   "of them (then -o names an output folder)")
    e.add_argument("--method", default="filter", help=f"estimator (valid: {', '.join(METHODS)}); default filter")
    e.add_argument("--axis1", help="joint axis in sensor-1 coordinates, e.g. 0,1,0, or auto (identified from the "
                                   "data; the default when the file has no axes)")
    e.add_argument("--axis2", help="joint axis in sensor-2 coordinates, e.g. 0,1,0, or auto")
    e.add_argument("--orientation", default="auto", choices=["auto", "given", *ORIENTATIONS],
                   help="orientation source: given quaternions, or vqf fusion of the raw signals; auto = given if "
                        "present, else vqf's offline fusion for a batch estimator (vqf9d_offline with "
                        "magnetometers, else vqf6d_offline) and the online one for a causal estimator (filter, "
                        "mhe: vqf9d, else vqf6d)")
    e.add_argument("--resample", choices=["linear", "nearest"], default=None,
                   help="resample onto a uniform grid at the median rate first (linear: vectors linear, quaternions "
                        "slerp); default: as recorded (irregular sampling is reported, never changed silently)")
    e.add_argument("-o", "--output", required=True,
                   help="output CSV (t, angle_deg, delta_deg, ...) or OpenSim .mot (degrees); a folder for many inputs")
    e.add_argument("--sensors", default=None, metavar="NAME1,NAME2",
                   help="the two IMU columns of an OpenSense .sto (default: its two columns)")
    e.add_argument("--sto-world", default="z-up", choices=["z-up", "y-up"],
                   help="frame of the .sto quaternions: each IMU's z-up world (default, as OpenSense's readers "
                        "write them) or OpenSim ground (y up)")
    e.add_argument("--plot", help="also write a PNG plot of angle and heading offset over time (a folder of them for "
                   "many inputs)")
    e.add_argument("--no-align", action="store_true",
                   help="score against an optical reference as stored (no time-lag / frame alignment)")
    e.add_argument("--workers", type=int, default=None,
                   help="processes for a folder or glob of inputs (default: all CPUs; 1: in this process)")
    r = sub.add_parser("reproduce", help="reproduce the paper's tables and figures in simulation")
    r.add_argument("what", choices=["table1", "fig6", "fig7", "knee", "horizontal", "all"])
    r.add_argument("--runs", type=int, default=100, help="simulation runs per cell (default 100)")
    r.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    r.add_argument("--methods", default=None, help="comma-separated estimator names (default: all, and oracle)")
    r.add_argument("--out", default="docs/reproduction", help="folder for tables, CSVs and PNGs")
    r.add_argument("--seed", type=int, default=0, help="seed of the fig6 run")
    r.add_argument("--no-progress", action="store_true")
    r.add_argument("--dask", default=None, metavar="local|tcp://HOST:PORT",
                   help="run on a Dask LocalCluster (--workers processes) or an existing scheduler")
    _add_study_parsers(sub)
    return p


def _add_study_parsers(sub) -> None:
    """The ``study`` and ``report`` subcommands."""
    s = sub.add_parser("study", help="run a study file (TOML) into a resumable Parquet results store")
    s.add_argument("file", help="study file (.toml), or the name of a shipped study (table1, fig7, knee, "
                   "horizontal)")
    s.add_argument("--out", required=True, help="output folder: NAME.parquet dataset, summary and figures")
    s.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs; 1: in this process)")
    s.add_argument("--dask", default=None, metavar="local|tcp://HOST:PORT",
                   help="run on a Dask LocalCluster (--workers processes, default 2) or an existing scheduler")
    s.add_argument("--runs", type=int, default=None, help="seeds 0..RUNS-1 instead of the file's seeds")
    s.add_argument("--methods", default=None, help="comma-separated estimator names instead of the file's")
    s.add_argument("--no-progress", action="store_true")
    s.add_argument("--no-report", action="store_true", help="do not print the summary table at the end")
    r = sub.add_parser("report", help="summary tables and figures of a study output folder")
    r.add_argument("folder", help="a study output folder (holding NAME.parquet datasets) or one dataset")
    r.add_argument("--out", default=None, help="folder for tables and figures (default: FOLDER)")
    r.add_argument("--by", default=None, help="comma-separated cell columns (default: tags and varied sim_*)")
    r.add_argument("--metric", default="rmse", help="rmse (default), rmse_near, rmse_other or delta_rmse")
    r.add_argument("--run", type=int, default=0, help="run index of the heading-offset figure (default 0)")


def _orientation_method(rec, choice: str, method: str) -> tuple[str | None, str]:
    """The orientation stage for ``--orientation choice`` and ``--method method`` (None: the given
    orientations), and why, in words."""
    from estimators.registry import is_causal
    from imujoint.orientation import auto_method

    if choice == "given":
        if rec.quat1 is None or rec.quat2 is None:
            raise UsageError("--orientation given: the input has no quat1/quat2 columns; use vqf6d or vqf9d")
        return None, "given orientations, as asked"
    if choice != "auto":
        return choice, "as asked"
    causal = is_causal(method)
    om = auto_method(rec, causal=causal)
    if om is None:
        return None, "auto: the input has orientations"
    mag = "with magnetometers" if om.startswith("vqf9d") else "without magnetometers"
    how = f"online fusion, {method} is causal" if causal else f"offline fusion, {method} is not causal"
    return om, f"auto: raw signals {mag}, {how}"


def _axis_option(option: str, text: str | None) -> np.ndarray | str | None:
    """``--axis1``/``--axis2`` text as (3,) (or ``"auto"``), or a UsageError naming the option."""
    if text is None or text.strip().lower() == "auto":
        return None if text is None else "auto"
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


def _joint_axes(rec, auto: bool, out: Path):
    """``rec`` with joint axes: identified when ``auto`` or when the file has none (printed, with warnings);
    the axes and their quality go into the sidecar ``OUT.json``."""
    from estimators import estimate_hinge_axes

    from .sidecar import update_sidecar

    if not auto and rec.axis1 is not None and rec.axis2 is not None:
        update_sidecar(out, {"axes": {"source": "given", "axis1": rec.axis1, "axis2": rec.axis2}})
        return rec
    if rec.gyr1 is None and rec.quat1 is None:
        raise UsageError("no joint axes and no gyroscopes or orientations to identify them from; give "
                         "--axis1 x,y,z --axis2 x,y,z or '# axis1:' lines")
    a1, a2, info = estimate_hinge_axes(rec)
    unc = info["uncertainty_deg"]
    quality = {k: info[k] for k in ("residual_rms", "excitation") if k in info}
    how = "; ".join([f"residual {quality['residual_rms']:.3g} rad/s" if "residual_rms" in quality else "",
                     f"excitation {quality['excitation']:.3g} rad/s" if "excitation" in quality else ""]).strip("; ")
    print(f"joint axes identified ({info['method']}): axis1 {np.round(a1, 4).tolist()} +- {unc[0]:.2g} deg, "
          f"axis2 {np.round(a2, 4).tolist()} +- {unc[1]:.2g} deg" + (f" ({how})" if how else ""))
    for w in info["warnings"]:
        print(f"imujoint: warning: {w}", file=sys.stderr)
    update_sidecar(out, {"axes": {"source": "identified", "method": info["method"], "axis1": a1,
                                               "axis2": a2, "uncertainty_deg": list(unc), **quality,
                                               "warnings": info["warnings"]}})
    return rec.replace(axis1=a1, axis2=a2)


def _estimate(args: argparse.Namespace) -> int:
    import imujoint
    from estimators.registry import make
    from eval.metrics import rmse_deg
    from imujoint_cli.sidecar import clear_sidecar, sidecar_path, update_sidecar

    try:
        estimator = make(args.method)  # fails fast on an invalid name
    except ValueError as e:
        raise UsageError(str(e)) from None
    many = _many_inputs(args.input)
    if many is not None:
        return _estimate_many(args, many)
    axis1, axis2 = _axis_option("--axis1", args.axis1), _axis_option("--axis2", args.axis2)
    auto = isinstance(axis1, str) or isinstance(axis2, str)
    if auto and not (isinstance(axis1, str) and isinstance(axis2, str)):
        raise UsageError("--axis1/--axis2: expected both auto or both x,y,z, got "
                         f"{args.axis1!r} and {args.axis2!r}")
    out, plot = _output_paths(args)
    clear_sidecar(out)  # OUT.json holds this run's choices only
    rec = imujoint.io.load(args.input, axis1=None if auto else axis1, axis2=None if auto else axis2,
                           sto=_sto_options(args))
    if args.resample:
        from imujoint.resample import METHODS as RESAMPLE
        from imujoint.resample import resample

        n0, rec = rec.n, resample(rec, method=args.resample)
        print(f"resampled {n0} samples to {rec.n} at {rec.meta['resampled']['rate']:.6g} Hz "
              f"(method {args.resample}: {RESAMPLE[args.resample]})")
    imujoint.plausibility.check_plausibility(rec)  # the raw signals, before any orientation stage
    om, why = _orientation_method(rec, args.orientation, args.method)
    if om is not None:
        rec = imujoint.orient(rec, om)
    orientation = {"requested": args.orientation, "used": om or "given", "why": why}
    print(f"orientation: {orientation['used']} ({why})")
    rec = _joint_axes(rec, auto, out)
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
    est.info["orientation"] = orientation["used"]
    cols = {"t": est.t, "angle_deg": np.degrees(est.angle), "delta_deg": np.degrees(est.delta)}
    if est.delta_std is not None:
        cols["delta_std_deg"] = np.degrees(est.delta_std)
    truth = scored.truth
    if truth is not None and truth.angle is not None and truth.angle.ndim == 1:
        cols["true_angle_deg"] = np.degrees(truth.angle)
    if out.suffix.lower() == ".mot":  # OpenSim motion: degrees, hinge_angle and heading_offset
        from imujoint.opensim import write_mot

        write_mot(out, est.t, {"hinge_angle": cols["angle_deg"], "heading_offset": cols["delta_deg"]})
    else:
        with imujoint.io.atomic_write(out, newline="") as fh:  # whole or not at all
            w = csv.writer(fh)
            w.writerow(list(cols))
            w.writerows(np.column_stack(list(cols.values())).tolist())
    params = getattr(estimator, "params", None)
    update_sidecar(out, {"input": str(args.input), "output": str(out), "method": args.method,
                         "parameters": dataclasses.asdict(params) if dataclasses.is_dataclass(params) else {},
                         "orientation": orientation})
    print(f"wrote {out} ({rec.n} samples, method {args.method}, orientation {orientation['used']}) and "
          f"{sidecar_path(out)}")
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


def _sto_options(args: argparse.Namespace) -> dict | None:
    """``--sensors``/``--sto-world`` as keyword arguments of imujoint.opensim.load_sto (None unless a .sto)."""
    if Path(args.input).suffix.lower() != ".sto":
        return None
    opts: dict = {"world": getattr(args, "sto_world", "z-up")}
    if getattr(args, "sensors", None):
        names = [s.strip() for s in args.sensors.split(",")]
        if len(names) != 2 or not all(names):
            raise UsageError(f"--sensors: expected two column names like femur_r_imu,tibia_r_imu, got {args.sensors!r}")
        opts["sensors"] = names
    return opts


_GLOB_CHARS = ("*", "?", "[")


def _many_inputs(text: str) -> list[Path] | None:
    """The recordings of a folder or glob ``INPUT`` (sorted), or None for a single file; UsageError if none match."""
    import glob

    from imujoint.io import FORMATS

    p = Path(text)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in FORMATS)
        where = f"the folder {text!r}"
    elif not p.exists() and any(c in text for c in _GLOB_CHARS):
        files = sorted(Path(f) for f in glob.glob(text, recursive=True) if Path(f).is_file())
        where = f"the glob {text!r}"
    else:
        return None
    if not files:
        raise UsageError(f"expected recordings ({', '.join(FORMATS)}) in {where}, found none")
    return files


def _output_names(files: list[Path]) -> list[str]:
    """One output stem per input: the file's stem, with its extension (and then a number) where stems collide."""
    stems = [f.stem for f in files]
    names = [s if stems.count(s) == 1 else f"{s}_{f.suffix.lstrip('.').lower()}" for s, f in zip(stems, files)]
    return [n if names.count(n) == 1 else f"{n}_{i}" for i, n in enumerate(names)]


def _estimate_file(task: dict) -> dict:
    """One input of a folder run: ``_estimate`` on it with its output captured; the summary row (pool worker)."""
    import contextlib
    import io as _io

    from imujoint import InputError

    ns = argparse.Namespace(**task)
    buf = _io.StringIO()
    row = {"input": ns.input, "output": ns.output, "status": "ok", "samples": "", "rmse_deg": "", "error": ""}
    try:
        with contextlib.redirect_stdout(buf):
            _estimate(ns)
    except (UsageError, InputError, ValueError, FileNotFoundError, OSError) as e:
        row.update(status="failed", error=str(e))
    else:
        row.update(_output_rmse(Path(ns.output)))
    row["log"] = buf.getvalue()
    return row


def _output_rmse(path: Path) -> dict:
    """Samples and joint-angle RMSE (deg) of a written output against its ``true_angle_deg`` column, if any."""
    from eval.metrics import rmse_deg

    if path.suffix.lower() != ".csv":
        return {}
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out: dict = {"samples": len(rows)}
    if rows and "true_angle_deg" in rows[0]:
        a = np.radians([float(r["angle_deg"]) for r in rows])
        t = np.radians([float(r["true_angle_deg"]) for r in rows])
        out["rmse_deg"] = f"{rmse_deg(a, t):.3f}"
    return out


def _estimate_many(args: argparse.Namespace, files: list[Path]) -> int:
    """Every recording of a folder or glob: one output per input in the ``-o`` folder and ``summary.csv``.

    A failing input is reported on one line and the others go on; exit code 2 if any failed.
    """
    import imujoint
    from eval.runner import execute

    outd = Path(args.output)
    if outd.exists() and not outd.is_dir():
        raise UsageError(f"-o: expected an output folder for the inputs of {args.input!r}, "
                         f"got the file {args.output!r}")
    plotd = Path(args.plot) if args.plot else None
    for opt, d in (("-o", outd), ("--plot", plotd)):
        if d is not None:
            try:
                d.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise UsageError(f"{opt}: expected a writable folder, got {str(d)!r} ({e.strerror or e})") from None
    base = {k: v for k, v in vars(args).items() if k not in ("input", "output", "plot")}
    tasks = [{**base, "input": str(f), "output": str(outd / f"{n}.csv"),
              "plot": str(plotd / f"{n}.png") if plotd else None} for f, n in zip(files, _output_names(files))]
    rows: list[dict] = [{}] * len(tasks)
    for i, ok, row in execute(_estimate_file, tasks, workers=args.workers, desc="recordings", unit="file",
                              progress=len(tasks) > 1):
        if not ok:  # an unexpected error (not a user error) in the worker: still one line, the others go on
            row = {"input": tasks[i]["input"], "output": tasks[i]["output"], "status": "failed", "samples": "",
                   "rmse_deg": "", "error": row, "log": ""}
        rows[i] = row
        if row["status"] == "ok":
            sys.stdout.write(row["log"])
        else:
            msg = " ".join(str(row["error"]).split())  # one line
            from tqdm import tqdm

            tqdm.write(f"imujoint: error: {msg if msg.startswith(row['input']) else row['input'] + ': ' + msg}",
                       file=sys.stderr)  # above the progress bar
    summary = outd / "summary.csv"
    cols = ["input", "output", "status", "samples", "rmse_deg", "error"]
    with imujoint.io.atomic_write(summary, newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    failed = sum(r["status"] != "ok" for r in rows)
    print("| input | status | samples | RMSE (deg) |\n|---|---|---|---|")
    for r in rows:
        print(f"| {Path(r['input']).name} | {r['status']} | {r['samples']} | {r['rmse_deg'] or '-'} |")
    print(f"wrote {summary} ({len(rows) - failed} of {len(rows)} inputs done, {failed} failed)")
    return 2 if failed else 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``imujoint`` console script."""
    from imujoint import InputError
    from imujoint.plausibility import ImujointWarning

    args = _parser().parse_args(argv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ImujointWarning)
        try:
            if args.command == "estimate":
                rc = _estimate(args)
            elif args.command in ("study", "report"):
                rc = _study(args) if args.command == "study" else _report(args)
            else:
                rc = _reproduce(args)
        except KeyboardInterrupt:
            print("imujoint: interrupted; finished runs are stored, the same command resumes", file=sys.stderr)
            return 130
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
    todo = ["table1", "fig6", "fig7", "knee", "horizontal"] if args.what == "all" else [args.what]
    with _dask_client(args.dask, args.workers) as client:
        for what in todo:
            if what == "fig6":
                md = reproduce.fig6(args.seed, out=args.out, methods=methods)
            else:
                md = getattr(reproduce, what)(args.runs, out=args.out, workers=args.workers, methods=methods,
                                              progress=not args.no_progress, client=client)
            print(f"## {what}\n\n{md}")
    print(f"wrote tables, CSVs, figures and the results stores (NAME.parquet) to {args.out}")
    return 0


class _dask_client:
    """Context: None (the local pool) or a Dask client for ``--dask``, closed (and its LocalCluster) on exit."""

    def __init__(self, address: str | None, workers: int | None) -> None:
        self.address, self.workers, self.client, self.cluster = address, workers, None, None

    def __enter__(self):
        if self.address is not None:
            from eval.runner import connect_dask

            self.client, self.cluster = connect_dask(self.address, self.workers)
        return self.client

    def __exit__(self, *exc) -> None:
        for c in (self.client, self.cluster):
            if c is not None:
                c.close()


def _study(args: argparse.Namespace) -> int:
    from eval.report import cell_columns, summary, summary_markdown
    from eval.runner import run_stored
    from eval.store import ResultStore
    from eval.studyfile import builtin_studies, load_study

    if args.runs is not None and args.runs < 1:
        raise UsageError(f"--runs: expected at least 1, got {args.runs}")
    methods = tuple(m.strip() for m in args.methods.split(",")) if args.methods else None
    path = Path(args.file)
    if not path.exists() and args.file in builtin_studies():
        path = builtin_studies()[args.file]
    study = load_study(path, seeds=args.runs, methods=methods)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: expected a folder, got the file {args.out!r}")
    store = ResultStore(out / f"{study.name}.parquet")
    with _dask_client(args.dask, args.workers) as client:
        res = run_stored(study.specs, store, name=study.name, workers=args.workers, client=client,
                         progress=not args.no_progress, source=path.read_text())
    n = len(study.specs)
    rate = f", {res.ran / res.wall_s:.2f} runs/s" if res.ran and res.wall_s > 0 else ""
    print(f"{study.name}: {n} runs: {res.ran} computed now in {res.wall_s:.1f} s{rate}, {res.skipped} found in "
          f"{store.path}, {len(res.failed)} failed")
    if res.ran:
        print(f"  in-worker run time {res.work_s:.1f} s, storage {res.store_s:.2f} s "
              f"({100 * res.store_s / max(res.work_s, 1e-9):.2f} % of the run time)")
    if res.rows and not args.no_report:
        cells = cell_columns(res.rows)
        print("\n" + summary_markdown(summary(res.rows, cells), cells))
    if res.failed:
        print(f"imujoint: error: {len(res.failed)} of {n} runs failed (listed above); the same command runs "
              f"them again", file=sys.stderr)
        return 2
    return 0


def _report(args: argparse.Namespace) -> int:
    from eval.report import write_report

    by = [c.strip() for c in args.by.split(",")] if args.by else None
    write_report(args.folder, out=args.out, by=by, metric=args.metric, run=args.run)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
