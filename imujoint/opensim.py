"""OpenSim / OpenSense files: orientation tables (``.sto``) in, joint angles (``.mot``) out.

Orientation table (``.sto``, as OpenSense's IMU readers write ``*_orientations.sto``)::

    DataRate=100.000000
    DataType=Quaternion
    version=3
    OpenSimVersion=4.1
    endheader
    time	femur_r_imu	tibia_r_imu
    0.00	1.0,0.0,0.0,0.0	0.99,0.0,0.14,0.0
    ...

Header lines ``key=value`` up to ``endheader``; then a tab-separated table: ``time``
(s) and one column per IMU whose cells are quaternions ``w,x,y,z`` (scalar first, as
SimTK's Quaternion), each the orientation of the IMU (sensor -> world). A cell of NaNs
is a dropout.

Frames. OpenSense's orientation files hold each IMU's orientation in the IMU's own
world frame, which for the common IMUs (and for this library) is z up. OpenSim's
ground frame is y up; OpenSense turns the data into it with
``sensor_to_opensim_rotations`` (default ``-pi/2, 0, 0``: a rotation of -90 deg about
x, taking z up to y up), applied as ``q_ground = Rx(-90 deg) * q_world``. This
library needs z up (heading is the rotation about z, eq. 8 of the paper), so:

- ``world="z-up"`` (default): the file's quaternions are taken as they are, sensor -> z-up earth;
- ``world="y-up"``: the file is in OpenSim's ground frame (already rotated), and is turned back:
  ``q_earth = Rx(+90 deg) * q_ground``.

Either way the sensor frames are unchanged (the joint axes stay in sensor coordinates).

Joint angles (``.mot``): the OpenSim motion format, degrees, ``inDegrees=yes``::

    imujoint
    version=1
    nRows=3
    nColumns=3
    inDegrees=yes
    endheader
    time	hinge_angle	heading_offset
    0.00	12.5	0.3

``hinge_angle`` is this library's hinge angle (rotation of sensor 2 relative to
sensor 1 about the joint axis, right-hand rule); to drive a model coordinate, name
the column after it (``columns=``) and mind its sign and zero: a model whose
coordinate turns the other way needs the joint axes given with the opposite sign.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from . import quat as Q
from .recording import InputError, Recording

__all__ = ["load_sto", "read_table", "write_mot", "read_mot", "WORLDS", "Y_UP_TO_Z_UP"]

#: Valid ``world`` values of :func:`load_sto`.
WORLDS = ("z-up", "y-up")
#: Rotation taking OpenSim ground (y up) to the z-up earth frame: Rx(+90 deg), the inverse of OpenSense's default
#: ``sensor_to_opensim_rotations``.
Y_UP_TO_Z_UP = Q.from_axis_angle(np.array([1.0, 0.0, 0.0]), math.pi / 2)


def read_table(path: str | Path) -> tuple[dict[str, str], list[str], list[list[str]]]:
    """An OpenSim storage file split into ``(header {key: value}, column labels, rows of cells)``.

    InputError naming the file and line if there is no ``endheader`` or a row has the wrong number of cells.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    lines = p.read_text().splitlines()
    header: dict[str, str] = {}
    for i, line in enumerate(lines):
        s = line.strip()
        if s.lower() == "endheader":
            body = [(j + 1, ln) for j, ln in enumerate(lines[i + 1:], i + 1) if ln.strip()]
            break
        key, eq, val = s.partition("=")
        if eq:
            header[key.strip()] = val.strip()
    else:
        raise InputError(f"{p}: expected an OpenSim storage file (header lines, then 'endheader'), got no 'endheader'")
    if not body:
        raise InputError(f"{p}: expected a row of column labels after 'endheader', got none")
    labels = [c.strip() for c in body[0][1].split("\t")]
    rows = []
    for ln, line in body[1:]:
        cells = line.split("\t")
        if len(cells) != len(labels):
            raise InputError(f"{p}: expected {len(labels)} tab-separated cells (one per column), got {len(cells)} "
                             f"on line {ln}")
        rows.append(cells)
    if not rows:
        raise InputError(f"{p}: expected data rows after the column labels, got none")
    return header, labels, rows


def _quat_cell(p: Path, cell: str, label: str, row: int) -> list[float]:
    parts = cell.split(",")
    try:
        q = [float(x) for x in parts]
    except ValueError:
        q = []
    if len(q) != 4:
        raise InputError(f"{p}: expected a quaternion w,x,y,z in every cell of column {label}, got {cell.strip()!r} "
                         f"in data row {row}")
    return q


def load_sto(path: str | Path, *, sensors: Sequence[str] | None = None, world: str = "z-up", axis1: Any = None,
             axis2: Any = None) -> Recording:
    """A Recording with ``quat1``/``quat2`` from an OpenSense orientation table (module docstring).

    Parameters
    ----------
    path : str or Path
    sensors : (str, str), optional
        Column labels of sensor 1 and sensor 2; default: the two IMU columns of a file that has exactly two.
    world : {"z-up", "y-up"}
        Frame of the file's quaternions: each IMU's z-up world (as OpenSense's readers write them), or
        OpenSim ground (y up, after ``sensor_to_opensim_rotations``), turned here by ``Rx(+90 deg)``.
    axis1, axis2 : (3,), optional
        Joint axes in sensor coordinates.
    """
    p = Path(path)
    if world not in WORLDS:
        raise ValueError(f'invalid world="{world}" (valid: {", ".join(WORLDS)})')
    header, labels, rows = read_table(p)
    kind = header.get("DataType", "Quaternion")
    if kind.lower() != "quaternion":
        raise InputError(f"{p}: expected DataType=Quaternion (an orientation table), got DataType={kind}")
    if not labels or labels[0].lower() != "time":
        raise InputError(f"{p}: expected 'time' as the first column, got {labels[:1]}")
    imus = labels[1:]
    if sensors is None:
        if len(imus) != 2:
            raise InputError(f"{p}: expected exactly two IMU columns or sensors=(name1, name2), got columns {imus}")
        sensors = imus
    sensors = list(sensors)
    missing = [s for s in sensors if s not in imus]
    if len(sensors) != 2 or missing:
        raise InputError(f"{p}: expected two of the IMU columns {imus} as sensors, got {sensors}")
    try:
        t = np.array([float(r[0]) for r in rows])
    except ValueError as e:
        raise InputError(f"{p}: expected numbers in the time column ({e})") from e
    quats = []
    for s in sensors:
        j = labels.index(s)
        q = np.array([_quat_cell(p, r[j], s, i + 1) for i, r in enumerate(rows)])
        ok = np.isfinite(q).all(axis=1)
        q[ok] /= np.linalg.norm(q[ok], axis=1, keepdims=True)  # the file's 6-7 digits; Recording checks unit norm
        if world == "y-up":
            q[ok] = Q.mul(Y_UP_TO_Z_UP, q[ok])
        quats.append(q)
    meta: dict[str, Any] = {"source": str(p), "format": "opensense-sto", "sensors": sensors, "world": world}
    if "DataRate" in header:
        try:
            meta["rate"] = float(header["DataRate"])
        except ValueError as e:
            raise InputError(f"{p}: expected a number in DataRate, got {header['DataRate']!r}") from e
    from .io import _axis_arg

    return Recording(t=t, quat1=quats[0], quat2=quats[1], axis1=_axis_arg("axis1", axis1),
                     axis2=_axis_arg("axis2", axis2), meta=meta)


def write_mot(path: str | Path, t: ArrayLike, columns_deg: Mapping[str, ArrayLike], *, name: str = "imujoint") -> Path:
    """Write joint angles (degrees) as an OpenSim motion file: ``time`` then one column per entry.

    ``t`` (N,) s; each column (N,) deg. NaN (dropouts) is written as ``NaN``, which OpenSim reads.
    """
    p = Path(path)
    tt = np.asarray(t, float)
    cols = {k: np.asarray(v, float) for k, v in columns_deg.items()}
    bad = [k for k, v in cols.items() if v.shape != tt.shape or "\t" in k or not k]
    if bad:
        raise ValueError(f"write_mot: expected columns of shape {tt.shape} with tab-free names, got {bad[0]!r}")
    lines = [name, "version=1", f"nRows={tt.size}", f"nColumns={len(cols) + 1}", "inDegrees=yes", "endheader",
             "\t".join(["time", *cols])]
    data = np.column_stack([tt, *cols.values()]) if cols else tt[:, None]
    lines += ["\t".join("NaN" if not np.isfinite(x) else repr(float(x)) for x in row) for row in data]
    from .io import atomic_write_text  # io reads .sto through this module: imported here, not at the top

    return atomic_write_text(p, "\n".join(lines) + "\n")


def read_mot(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, str]]:
    """An OpenSim motion file as ``(t (N,) s, {column: (N,) values as stored}, header)``."""
    p = Path(path)
    header, labels, rows = read_table(p)
    try:
        data = np.array([[float(x) for x in r] for r in rows])
    except ValueError as e:
        raise InputError(f"{p}: expected numbers in every cell ({e})") from e
    return data[:, 0], {k: data[:, i] for i, k in enumerate(labels) if i}, header
