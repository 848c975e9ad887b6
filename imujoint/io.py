"""File I/O: ``load(path) -> Recording`` and ``save(path, rec)`` for .npz, .csv and the rig .mat format.

Formats
-------
.npz
    One array per Recording field, same names; truth fields as ``true_angle``,
    ``true_delta``, ``true_quat1``, ``true_quat2``, ``true_axis_inclination``; ``meta``
    as a JSON string ``meta_json`` (and in a ``# meta: {...}`` line of a .csv).
.csv
    A header row; columns ``t``, ``quat1_w..quat1_z``, ``gyr1_x..gyr1_z``,
    ``acc1_x..``, ``mag1_x..``, the same for sensor 2, ``true_angle``,
    ``true_delta``; axes in ``# axis1: x y z`` / ``# axis2: x y z`` comment lines
    (or given by the caller). Empty cells and ``nan`` are dropouts.
.mat
    The rig format of Weygers & Kok (2020): struct ``data`` with ``rate``,
    ``sensorData`` (N, 12) = acc1, gyr1, acc2, gyr2 and ``ref`` (N, 17) whose
    columns 0-3 / 4-7 are the optical orientations of IMU 1 / IMU 2 (IMU ->
    optical world). They become ``truth.quat1/quat2``; ``truth.angle`` is derived
    from them with the recording's axes. The hinge of the 1-DOF rig is the sensor
    y axis of both IMUs, the default axes for ``data_1D_*`` files. The reference
    is stored as recorded (marker frames, its own timing, glitches included): score
    against it after ``eval.alignment.align_reference``.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import secrets
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from .angles import joint_angle
from .recording import SIGNAL_FIELDS, InputError, Recording, Truth

__all__ = ["load", "save", "load_rig_mat", "atomic_write", "atomic_write_text", "replace_marked", "FORMATS"]

FORMATS = (".npz", ".csv", ".mat", ".sto")
_TRUTH = ("angle", "delta", "quat1", "quat2", "axis_inclination")
_COMP = {4: "wxyz", 3: "xyz"}


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", *, tmp_prefix: str = ".", **open_kw: Any) -> Iterator[IO[Any]]:
    """Open ``path`` for writing so that it appears whole or not at all.

    The file is written under a temporary name in the same folder, flushed to
    disk and moved onto ``path`` with :func:`os.replace` (atomic on POSIX and
    Windows within one file system) when the ``with`` block ends normally. If
    the block raises, the temporary file is removed and an existing ``path`` is
    left as it was. The new file gets the permissions of the file it replaces,
    else the usual ``0o666 & ~umask``. Folders are not created.

    Parameters
    ----------
    path : str or Path
        Final file name.
    mode : {"w", "wb"}
        Text or binary.
    tmp_prefix : str
        Start of the temporary name (``PREFIX + name + "." + random + ".tmp"``), so that a reader of the
        folder can recognise an interrupted write. Default ``"."`` (hidden).
    **open_kw
        Passed to :func:`open` (``newline=""``, ``encoding=...``).

    Examples
    --------
    >>> with atomic_write("out.csv", newline="") as fh:   # doctest: +SKIP
    ...     fh.write("t,angle_deg\n")
    """
    if mode not in ("w", "wb"):
        raise ValueError(f'invalid mode "{mode}" (valid: w, wb)')
    p = Path(path)
    tmp = p.with_name(f"{tmp_prefix}{p.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    try:
        with open(fd, mode, **open_kw) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        if p.exists():
            os.chmod(tmp, p.stat().st_mode & 0o7777)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` whole or not at all (:func:`atomic_write`); returns the path."""
    with atomic_write(path, encoding="utf-8") as fh:
        fh.write(text)
    return Path(path)


def replace_marked(path: str | Path, begin: str, end: str, text: str) -> Path:
    """Replace what lies between the markers ``begin`` and ``end`` of the text file ``path`` by ``text``
    (atomically; the markers and everything around them stay); :class:`InputError` naming the markers
    when the file lacks them. For generated tables inside hand-written documents."""
    p = Path(path)
    old = p.read_text(encoding="utf-8")
    if begin not in old or end not in old.split(begin, 1)[1]:
        raise InputError(f"{p}: expected the markers {begin} and {end} (in that order) around the generated part")
    head, rest = old.split(begin, 1)
    body = text if text.endswith("\n") else text + "\n"
    return atomic_write_text(p, head + begin + "\n" + body + end + rest.split(end, 1)[1])


def _axis_arg(name: str, v: Any) -> np.ndarray | None:
    if v is None:
        return None
    if isinstance(v, str):
        try:
            v = [float(x) for x in v.replace(",", " ").split()]
        except ValueError as e:
            raise InputError(f"{name}: expected three numbers like 0,1,0, got {v!r}") from e
    return np.asarray(v, dtype=float)


def load(path: str | Path, *, axis1: Any = None, axis2: Any = None, sto: dict[str, Any] | None = None) -> Recording:
    """Read a Recording from ``path`` (.npz, .csv, rig .mat, or OpenSense .sto).

    ``axis1``/``axis2`` (3,) override or supply the joint axes. ``sto``: keyword
    arguments of :func:`imujoint.opensim.load_sto` (``sensors``, ``world``).
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    ext = p.suffix.lower()
    a1, a2 = _axis_arg("axis1", axis1), _axis_arg("axis2", axis2)
    if ext == ".npz":
        return _load_npz(p, a1, a2)
    if ext == ".csv":
        return _load_csv(p, a1, a2)
    if ext == ".mat":
        return load_rig_mat(p, axis1=a1, axis2=a2)
    if ext == ".sto":  # OpenSense orientation table (imujoint.opensim)
        from .opensim import load_sto

        return load_sto(p, axis1=a1, axis2=a2, **(sto or {}))
    raise InputError(f'{p}: unknown file type "{ext}" (valid: {", ".join(FORMATS)})')


def _meta_json(p: Path, meta: dict[str, Any]) -> str:
    """``meta`` as JSON (arrays as lists); InputError naming a value JSON cannot hold."""
    def plain(v: Any) -> Any:
        return v.tolist() if isinstance(v, np.ndarray | np.generic) else v

    out = {}
    for k, v in meta.items():
        try:
            out[str(k)] = json.loads(json.dumps(plain(v)))
        except (TypeError, ValueError) as e:
            raise InputError(f"{p}: cannot store meta[{k!r}] ({type(v).__name__}): expected numbers, strings, "
                             f"lists or dicts of them") from e
    return json.dumps(out)


def _meta_from_json(p: Path, text: str) -> dict[str, Any]:
    try:
        meta = json.loads(text)
    except ValueError as e:
        raise InputError(f"{p}: expected the stored meta as JSON, got {text[:60]!r}") from e
    if not isinstance(meta, dict):
        raise InputError(f"{p}: expected the stored meta as a JSON object, got {type(meta).__name__}")
    return {**meta, "source": str(p)}


def save(path: str | Path, rec: Recording) -> None:
    """Write ``rec`` to ``path`` (.npz or .csv); ``meta`` is kept as JSON (arrays come back as lists)."""
    p = Path(path)
    ext = p.suffix.lower()
    if ext == ".npz":
        arrays: dict[str, np.ndarray] = {"t": rec.t, "meta_json": np.array(_meta_json(p, rec.meta))}
        for f in (*SIGNAL_FIELDS, "axis1", "axis2"):
            v = getattr(rec, f)
            if v is not None:
                arrays[f] = v
        if rec.truth is not None:
            for f in _TRUTH:
                v = getattr(rec.truth, f)
                if v is not None:
                    arrays[f"true_{f}"] = v
        with atomic_write(p, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    elif ext == ".csv":
        cols, names = [rec.t[:, None]], ["t"]
        for f, w in SIGNAL_FIELDS.items():
            v = getattr(rec, f)
            if v is not None:
                cols.append(v)
                names += [f"{f}_{c}" for c in _COMP[w]]
        if rec.truth is not None:
            for f in ("angle", "delta"):
                v = getattr(rec.truth, f)
                if v is not None and v.ndim == 1:
                    cols.append(v[:, None])
                    names.append(f"true_{f}")
        meta = _meta_json(p, rec.meta)
        with atomic_write(p, newline="") as fh:
            fh.write(f"# meta: {meta}\n")
            for f in ("axis1", "axis2"):
                v = getattr(rec, f)
                if v is not None:
                    fh.write(f"# {f}: {' '.join(repr(float(x)) for x in v)}\n")
            w = csv.writer(fh)
            w.writerow(names)
            w.writerows(np.hstack(cols).tolist())
    else:
        raise InputError(f'{p}: cannot write file type "{ext}" (valid: .npz, .csv)')


def _load_npz(p: Path, a1: np.ndarray | None, a2: np.ndarray | None) -> Recording:
    bad = (ValueError, OSError, EOFError, zipfile.BadZipFile)
    try:
        z = np.load(p, allow_pickle=False)
    except bad as e:
        raise InputError(f"{p}: not a valid .npz archive (expected a zip of arrays as written by numpy.savez)") from e
    if not hasattr(z, "files"):
        raise InputError(f"{p}: not a valid .npz archive (expected a zip of arrays, got a single .npy array)")
    d: dict[str, np.ndarray] = {}
    with z:
        for k in z.files:
            try:
                d[k] = z[k]
            except bad as e:
                raise InputError(f"{p}: expected numeric arrays, got array {k!r} that cannot be read ({e})") from e
    if "t" not in d:
        raise InputError(f"{p}: expected an array named 't', got arrays {sorted(d)}")
    meta = _meta_from_json(p, str(d.pop("meta_json"))) if "meta_json" in d else {"source": str(p)}
    known = {"t", *SIGNAL_FIELDS, "axis1", "axis2", *(f"true_{f}" for f in _TRUTH)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise InputError(f"{p}: unknown arrays {unknown} (valid: {', '.join(sorted(known))})")
    truth_kw = {f: d[f"true_{f}"] for f in _TRUTH if f"true_{f}" in d}
    kw = {f: d[f] for f in (*SIGNAL_FIELDS, "axis1", "axis2") if f in d}
    if a1 is not None:
        kw["axis1"] = a1
    if a2 is not None:
        kw["axis2"] = a2
    return Recording(t=d["t"], **kw, truth=Truth(**truth_kw) if truth_kw else None, meta=meta)


def _load_csv(p: Path, a1: np.ndarray | None, a2: np.ndarray | None) -> Recording:
    text = p.read_text()
    axes: dict[str, np.ndarray] = {}
    meta: dict[str, Any] = {"source": str(p)}
    body, lineno = [], []
    for i, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if s.startswith("#"):
            key, _, val = s[1:].partition(":")
            if key.strip() in ("axis1", "axis2"):
                axes[key.strip()] = _axis_arg(key.strip(), val)  # type: ignore[assignment]
            elif key.strip() == "meta":
                meta = _meta_from_json(p, val.strip())
        elif s:
            body.append(line)
            lineno.append(i)
    if not body:
        raise InputError(f"{p}: expected a header row and data rows, got none")
    reader = csv.reader(body)
    rows = [(lineno[reader.line_num - 1], r) for r in reader]
    header = [h.strip() for h in rows[0][1]]
    valid = ["t"] + [f"{f}_{c}" for f, w in SIGNAL_FIELDS.items() for c in _COMP[w]] + ["true_angle", "true_delta"]
    unknown = [h for h in header if h not in valid]
    if unknown:
        raise InputError(f"{p}: unknown columns {unknown} (valid: t, quat1_w..quat1_z, gyr1_x.., acc1_x.., mag1_x.., "
                         f"the same for sensor 2, true_angle, true_delta)")
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise InputError(f"{p}: expected each column once, got duplicated columns {dup}")
    if "t" not in header:
        raise InputError(f"{p}: expected a column 't', got columns {header}")
    if len(rows) < 2:
        raise InputError(f"{p}: expected data rows after the header, got none")
    data = np.empty((len(rows) - 1, len(header)))
    for i, (ln, r) in enumerate(rows[1:]):
        if len(r) != len(header):
            raise InputError(f"{p}: expected {len(header)} cells in every row (one per column), "
                             f"got {len(r)} on line {ln}")
        for j, x in enumerate(r):
            try:
                data[i, j] = float(x) if x.strip() else np.nan
            except ValueError as e:
                raise InputError(f"{p}: expected numbers in every cell, got {x!r} in column {header[j]} "
                                 f"on line {ln}") from e
    col = {h: data[:, i] for i, h in enumerate(header)}
    kw: dict[str, Any] = {}
    for f, w in SIGNAL_FIELDS.items():
        names = [f"{f}_{c}" for c in _COMP[w]]
        present = [n for n in names if n in col]
        if present and len(present) != w:
            raise InputError(f"{p}: field {f} needs columns {names}, got only {present}")
        if present:
            kw[f] = np.column_stack([col[n] for n in names])
    truth_kw = {f: col[f"true_{f}"] for f in ("angle", "delta") if f"true_{f}" in col}
    kw["axis1"] = a1 if a1 is not None else axes.get("axis1")
    kw["axis2"] = a2 if a2 is not None else axes.get("axis2")
    return Recording(t=col["t"], **kw, truth=Truth(**truth_kw) if truth_kw else None, meta=meta)


def load_rig_mat(path: str | Path, *, axis1: Any = None, axis2: Any = None) -> Recording:
    """Read a rig recording (Weygers & Kok 2020 format); see the module docstring.

    Default axes: sensor y for both IMUs (the 1-DOF rig's hinge). ``truth.angle``
    is the hinge angle of the optical orientations for those axes.
    """
    import scipy.io as sio

    p = Path(path)
    try:
        m = sio.loadmat(p, squeeze_me=True, struct_as_record=False)
    except Exception as e:  # scipy raises several types for non-MAT input
        raise InputError(f"{p}: not a readable MATLAB file ({e})") from e
    if "data" not in m or not hasattr(m["data"], "sensorData"):
        raise InputError(f"{p}: expected a struct 'data' with fields rate, sensorData, ref (the rig format)")
    d = m["data"]
    rate = float(d.rate)
    s = np.asarray(d.sensorData, dtype=float)
    ref = np.asarray(d.ref, dtype=float)
    if s.ndim != 2 or s.shape[1] != 12:
        raise InputError(f"{p}: expected sensorData of shape (N, 12), got {s.shape}")
    if ref.ndim != 2 or ref.shape[0] != s.shape[0] or ref.shape[1] < 8:
        raise InputError(f"{p}: expected ref of shape ({s.shape[0]}, >= 8), got {ref.shape}")
    n = s.shape[0]
    j1 = np.array([0.0, 1.0, 0.0]) if axis1 is None else _axis_arg("axis1", axis1)
    j2 = np.array([0.0, 1.0, 0.0]) if axis2 is None else _axis_arg("axis2", axis2)
    tq1, tq2 = ref[:, 0:4], ref[:, 4:8]
    tq1 = tq1 / np.linalg.norm(tq1, axis=1, keepdims=True)
    tq2 = tq2 / np.linalg.norm(tq2, axis=1, keepdims=True)
    meta: dict[str, Any] = {"source": str(p), "rate": rate, "format": "rig-mat"}
    if hasattr(d, "r_12"):
        meta["r_12"] = np.asarray(d.r_12, dtype=float)
        meta["r_21"] = np.asarray(d.r_21, dtype=float)
    return Recording(
        t=np.arange(n) / rate,
        acc1=s[:, 0:3], gyr1=s[:, 3:6], acc2=s[:, 6:9], gyr2=s[:, 9:12],
        axis1=j1, axis2=j2,
        truth=Truth(quat1=tq1, quat2=tq2, angle=joint_angle(tq1, tq2, j1, j2)),
        meta=meta,
    )
