"""Heading offset (eqs. 6-8), trust rating (eq. 14) and hinge angles (eqs. 11, 13).

Segment frames: each sensor frame is turned onto a segment frame whose local z
axis is the joint axis, by the shortest-arc rotation ``r_i`` from z onto
``axis_i`` (:func:`axis_to_z`). The hinge angle is then the rotation of segment 2
relative to segment 1 about z. Its zero is where both sensors' shortest-arc
segment frames coincide; for two sensors mounted alike (``axis1 == axis2``) that
is where the two sensor frames coincide.

The hinge angle of one sample is defined once, in the compiled kernels
:func:`correct_row`, :func:`relative_row`, :func:`angle_row` and :func:`joint_angle_row`;
the array functions below and the fixed-lag smoother's compiled kernel call them.
(The paper filter's kernel keeps its own speed-tuned form of eqs. 8, 9 and 13; its
tests compare it with :func:`joint_angle` to 1e-14 rad.)
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import quat as Q
from .scalar import atan2, atan2_select, half_angle, qmul, wrap, wrap_near

__all__ = [
    "ANGLE_METHODS",
    "axis_to_z",
    "axes_in_earth",
    "heading_offset",
    "heading_offset_row",
    "rating",
    "rating_row",
    "correct",
    "relative_segment_quat",
    "hinge_angle_eq13",
    "hinge_angle_eq11",
    "joint_angle",
    "correct_row",
    "relative_row",
    "angle_row",
    "joint_angle_row",
]

Array = NDArray[np.float64]
_EZ = np.array([0.0, 0.0, 1.0])

#: Hinge-angle formulas of :func:`joint_angle`: the paper's eq. (13), the ISB Euler angle eq. (11).
ANGLE_METHODS = ("eq13", "eq11")


def axis_to_z(axis: ArrayLike) -> Array:
    """Segment-to-sensor quaternion (4,): shortest arc turning local z onto ``axis``.

    ``q_segment = q_sensor * axis_to_z(axis)`` has the joint axis as its local z.
    For ``axis = -z`` it is the rotation by pi about x.
    """
    return Q.from_two_vectors(_EZ, axis)


def axes_in_earth(quat1: ArrayLike, quat2: ArrayLike, axis1: ArrayLike, axis2: ArrayLike) -> tuple[Array, Array]:
    """Joint axis in E1 and in E2 (eqs. 6-7), each (N, 3)."""
    return Q.rotate(quat1, axis1), Q.rotate(quat2, axis2)


@numba.njit(cache=True, inline="always")
def heading_offset_row(h1x, h1y, h2x, h2y):  # pragma: no cover - compiled
    """Heading offset (eq. 8) of one sample from the horizontal parts of the joint axis in E1, E2, rad in (-pi, pi].

    The difference of the two headings as one angle, that of ``h2 * conj(h1)`` in complex form (one ``atan2``);
    a zero projection (axis exactly vertical) contributes heading 0, as in ``atan2(h2) - atan2(h1)``. Written
    with selects instead of branches (each case's arguments chosen, one :func:`imujoint.scalar.atan2_select`,
    :func:`~imujoint.scalar.wrap_near`, both bitwise equal to ``atan2`` and ``wrap``), so that a loop over
    samples compiles to SIMD code (:mod:`estimators.heading_filter`).
    """
    zero1 = (h1x == 0.0) & (h1y == 0.0)
    zero2 = (h2x == 0.0) & (h2y == 0.0)
    y = h2y if zero1 else (h1y if zero2 else h2y * h1x - h2x * h1y)
    x = h2x if zero1 else (h1x if zero2 else h2x * h1x + h2y * h1y)
    a = atan2_select(y, x)
    return wrap_near(-a if (zero2 and not zero1) else a)


@numba.njit(cache=True)
def _heading_offset_rows(a, b, out):  # pragma: no cover - compiled
    for i in range(a.shape[0]):
        out[i] = heading_offset_row(a[i, 0], a[i, 1], b[i, 0], b[i, 1])


def _pairwise(rows_kernel, j1e: ArrayLike, j2e: ArrayLike) -> Array:
    """Apply a per-sample kernel of the horizontal parts of two vectors (..., >= 2) to every sample."""
    a, b = np.asarray(j1e, dtype=float), np.asarray(j2e, dtype=float)
    shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    aa = np.ascontiguousarray(np.broadcast_to(a[..., :2], shape + (2,)).reshape(-1, 2))
    bb = np.ascontiguousarray(np.broadcast_to(b[..., :2], shape + (2,)).reshape(-1, 2))
    out = np.empty(aa.shape[0])
    rows_kernel(aa, bb, out)
    return out.reshape(shape)


def heading_offset(j1e: ArrayLike, j2e: ArrayLike) -> Array:
    """Per-sample heading offset of E2 relative to E1 (eq. 8), (N,) rad in (-pi, pi] (:func:`heading_offset_row`).

    ``j1e``, ``j2e`` (..., >= 2): the joint axis in E1, E2 (only the horizontal part is used).
    """
    return _pairwise(_heading_offset_rows, j1e, j2e)


@numba.njit(cache=True, inline="always")
def rating_row(h1x, h1y, h2x, h2y):  # pragma: no cover - compiled
    """Trust rating (eq. 14) of one sample: the smaller norm of the two horizontal projections (one ``sqrt`` of
    the smaller squared norm: ``sqrt`` is monotone and correctly rounded, so this is the smaller norm exactly)."""
    return math.sqrt(min(h1x * h1x + h1y * h1y, h2x * h2x + h2y * h2y))


@numba.njit(cache=True)
def _rating_rows(a, b, out):  # pragma: no cover - compiled
    for i in range(a.shape[0]):
        out[i] = rating_row(a[i, 0], a[i, 1], b[i, 0], b[i, 1])


def rating(j1e: ArrayLike, j2e: ArrayLike) -> Array:
    """Trust rating (eq. 14): the smaller horizontal-projection norm, (N,) in [0, 1] (:func:`rating_row`)."""
    return _pairwise(_rating_rows, j1e, j2e)


@numba.njit(cache=True, inline="always")
def correct_row(q, delta):  # pragma: no cover - compiled
    """``Rz(-delta) * q`` of one quaternion ``q`` (4,) as a 4-tuple (sensor 2 expressed in E1).

    ``cos``/``sin(delta / 2)`` by :func:`imujoint.scalar.half_angle` (no libm call) of ``delta`` less its
    whole turns ``n``, the sign flipped for odd ``n``: an unwrapped offset keeps its quaternion sign."""
    n = math.floor(delta / (2.0 * math.pi) + 0.5)
    c, s = half_angle(delta - n * (2.0 * math.pi))
    sign = 1.0 - 2.0 * (n - 2.0 * math.floor(0.5 * n))
    return qmul(sign * c, 0.0, 0.0, -sign * s, q[0], q[1], q[2], q[3])


@numba.njit(cache=True, inline="always")
def relative_row(a0, a1, a2, a3, b0, b1, b2, b3, r1, r2):  # pragma: no cover - compiled
    """Joint orientation ``(q1 r1)^-1 (q2 r2)`` (eq. 10) of ``q1 = a``, ``q2 = b`` (E1) and the segment
    rotations ``r1``, ``r2`` (4,) of :func:`axis_to_z`, as a 4-tuple."""
    s1 = qmul(a0, a1, a2, a3, r1[0], r1[1], r1[2], r1[3])
    s2 = qmul(b0, b1, b2, b3, r2[0], r2[1], r2[2], r2[3])
    return qmul(s1[0], -s1[1], -s1[2], -s1[3], s2[0], s2[1], s2[2], s2[3])


@numba.njit(cache=True, inline="always")
def angle_eq13_row(w, x, y, z):  # pragma: no cover - compiled
    """Hinge angle (rad, (-pi, pi]) of a joint orientation by eq. (13), ``2 atan2(z, w)``; branch-free
    (:func:`imujoint.scalar.atan2_select`, :func:`~imujoint.scalar.wrap_near`, bitwise equal to ``atan2``,
    ``wrap``), so that a loop over samples compiles to SIMD code."""
    return wrap_near(2.0 * atan2_select(z, w))


@numba.njit(cache=True, inline="always")
def angle_row(w, x, y, z, method):  # pragma: no cover - compiled
    """Hinge angle (rad, (-pi, pi]) of a joint orientation: ``method`` 0 eq. (13) (:func:`angle_eq13_row`),
    1 eq. (11) the first z-x'-y'' Euler angle (ISB)."""
    if method == 0:
        return angle_eq13_row(w, x, y, z)
    return wrap(atan2(2.0 * z * w - 2.0 * y * x, w * w + y * y - x * x - z * z))


@numba.njit(cache=True)
def joint_angle_row(q1, q2, r1, r2, delta, method):  # pragma: no cover - compiled
    """Hinge angle (rad) of one sample: sensor 2 corrected by ``delta`` (:func:`correct_row`), eq. (10), then
    :func:`angle_row`. ``q1``, ``q2`` (4,); ``r1``, ``r2`` (4,) from :func:`axis_to_z`; NaN in, NaN out."""
    b = correct_row(q2, delta)
    w, x, y, z = relative_row(q1[0], q1[1], q1[2], q1[3], b[0], b[1], b[2], b[3], r1, r2)
    return angle_row(w, x, y, z, method)


@numba.njit(cache=True)
def _correct_rows(q, delta, out):  # pragma: no cover - compiled
    for i in range(q.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = correct_row(q[i], delta[i])


@numba.njit(cache=True)
def _relative_rows(q1, q2, r1, r2, out):  # pragma: no cover - compiled
    for i in range(q1.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = relative_row(q1[i, 0], q1[i, 1], q1[i, 2], q1[i, 3], q2[i, 0],
                                                                  q2[i, 1], q2[i, 2], q2[i, 3], r1, r2)


@numba.njit(cache=True)
def _angle_rows(q, method, out):  # pragma: no cover - compiled
    for i in range(q.shape[0]):
        out[i] = angle_row(q[i, 0], q[i, 1], q[i, 2], q[i, 3], method)


@numba.njit(cache=True)
def _joint_angle_rows(q1, q2, r1, r2, delta, method, out):  # pragma: no cover - compiled
    for i in range(q1.shape[0]):
        out[i] = joint_angle_row(q1[i], q2[i], r1, r2, delta[i], method)


def _rows(q: ArrayLike, shape: tuple[int, ...]) -> Array:
    return np.ascontiguousarray(np.broadcast_to(np.asarray(q, dtype=float), shape + (4,)).reshape(-1, 4))


def _method_code(method: str) -> int:
    if method not in ANGLE_METHODS:
        raise ValueError(f'invalid angle method "{method}" (valid: {", ".join(ANGLE_METHODS)})')
    return ANGLE_METHODS.index(method)


def correct(quat2: ArrayLike, delta: ArrayLike) -> Array:
    """Sensor-2 orientation expressed in E1: ``Rz(-delta) * quat2``, (N, 4) (:func:`correct_row`)."""
    q = np.asarray(quat2, dtype=float)
    d = np.asarray(delta, dtype=float)
    shape = np.broadcast_shapes(q.shape[:-1], d.shape)
    out = np.empty((int(np.prod(shape)), 4))
    _correct_rows(_rows(q, shape), np.ascontiguousarray(np.broadcast_to(d, shape).reshape(-1)), out)
    return out.reshape(shape + (4,))


def relative_segment_quat(quat1: ArrayLike, quat2_in_e1: ArrayLike, axis1: ArrayLike, axis2: ArrayLike) -> Array:
    """Joint orientation ``q_rel = (q1 r1)^-1 (q2 r2)`` with segment z = joint axis (eq. 10, :func:`relative_row`)."""
    a, b = np.asarray(quat1, dtype=float), np.asarray(quat2_in_e1, dtype=float)
    shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    out = np.empty((int(np.prod(shape)), 4))
    _relative_rows(_rows(a, shape), _rows(b, shape), axis_to_z(axis1), axis_to_z(axis2), out)
    return out.reshape(shape + (4,))


def _angles(q_rel: ArrayLike, method: int) -> Array:
    q = np.asarray(q_rel, dtype=float)
    shape = q.shape[:-1]
    out = np.empty(int(np.prod(shape)))
    _angle_rows(_rows(q, shape), method, out)
    return out.reshape(shape)


def hinge_angle_eq13(q_rel: ArrayLike) -> Array:
    """Hinge angle ``2 atan2(qz, qw)`` (eq. 13) wrapped to (-pi, pi], rad (:func:`angle_row`)."""
    return _angles(q_rel, 0)


def hinge_angle_eq11(q_rel: ArrayLike) -> Array:
    """Hinge angle as the first z-x'-y'' Euler angle (eq. 11, ISB), rad (:func:`angle_row`)."""
    return _angles(q_rel, 1)


def joint_angle(
    quat1: ArrayLike, quat2: ArrayLike, axis1: ArrayLike, axis2: ArrayLike, delta: ArrayLike = 0.0,
    method: str = "eq13",
) -> Array:
    """Hinge angle (N,) rad after applying heading offset ``delta`` (N,) or scalar (:func:`joint_angle_row`).

    ``method``: ``"eq13"`` (the paper's choice) or ``"eq11"`` (ISB Euler angle).
    """
    code = _method_code(method)
    a, b = np.asarray(quat1, dtype=float), np.asarray(quat2, dtype=float)
    d = np.asarray(delta, dtype=float)
    shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1], d.shape)
    out = np.empty(int(np.prod(shape)))
    _joint_angle_rows(_rows(a, shape), _rows(b, shape), axis_to_z(axis1), axis_to_z(axis2),
                      np.ascontiguousarray(np.broadcast_to(d, shape).reshape(-1)), code, out)
    return out.reshape(shape)
