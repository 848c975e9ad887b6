"""Heading offset (eqs. 6-8), trust rating (eq. 14) and hinge angles (eqs. 11, 13).

Segment frames: each sensor frame is turned onto a segment frame whose local z
axis is the joint axis, by the shortest-arc rotation ``r_i`` from z onto
``axis_i`` (:func:`axis_to_z`). The hinge angle is then the rotation of segment 2
relative to segment 1 about z. Its zero is where both sensors' shortest-arc
segment frames coincide; for two sensors mounted alike (``axis1 == axis2``) that
is where the two sensor frames coincide.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import quat as Q

__all__ = [
    "axis_to_z",
    "axes_in_earth",
    "heading_offset",
    "rating",
    "correct",
    "relative_segment_quat",
    "hinge_angle_eq13",
    "hinge_angle_eq11",
    "joint_angle",
]

Array = NDArray[np.float64]
_EZ = np.array([0.0, 0.0, 1.0])


def axis_to_z(axis: ArrayLike) -> Array:
    """Segment-to-sensor quaternion (4,): shortest arc turning local z onto ``axis``.

    ``q_segment = q_sensor * axis_to_z(axis)`` has the joint axis as its local z.
    For ``axis = -z`` it is the rotation by pi about x.
    """
    return Q.from_two_vectors(_EZ, axis)


def axes_in_earth(quat1: ArrayLike, quat2: ArrayLike, axis1: ArrayLike, axis2: ArrayLike) -> tuple[Array, Array]:
    """Joint axis in E1 and in E2 (eqs. 6-7), each (N, 3)."""
    return Q.rotate(quat1, axis1), Q.rotate(quat2, axis2)


def heading_offset(j1e: ArrayLike, j2e: ArrayLike) -> Array:
    """Per-sample heading offset of E2 relative to E1 (eq. 8), (N,) rad in (-pi, pi]."""
    return Q.wrap_to_pi(Q.heading(j2e) - Q.heading(j1e))


def rating(j1e: ArrayLike, j2e: ArrayLike) -> Array:
    """Trust rating (eq. 14): the smaller horizontal-projection norm, (N,) in [0, 1]."""
    a, b = np.asarray(j1e), np.asarray(j2e)
    return np.minimum(np.hypot(a[..., 0], a[..., 1]), np.hypot(b[..., 0], b[..., 1]))


def correct(quat2: ArrayLike, delta: ArrayLike) -> Array:
    """Sensor-2 orientation expressed in E1: ``Rz(-delta) * quat2``, (N, 4)."""
    return Q.mul(Q.rot_z(-np.asarray(delta, dtype=float)), quat2)


def relative_segment_quat(quat1: ArrayLike, quat2_in_e1: ArrayLike, axis1: ArrayLike, axis2: ArrayLike) -> Array:
    """Joint orientation ``q_rel = (q1 r1)^-1 (q2 r2)`` with segment z = joint axis (eq. 10)."""
    s1 = Q.mul(quat1, axis_to_z(axis1))
    s2 = Q.mul(quat2_in_e1, axis_to_z(axis2))
    return Q.mul(Q.conj(s1), s2)


def hinge_angle_eq13(q_rel: ArrayLike) -> Array:
    """Hinge angle ``2 atan2(qz, qw)`` (eq. 13) wrapped to (-pi, pi], rad."""
    q = np.asarray(q_rel, dtype=float)
    return Q.wrap_to_pi(2.0 * np.arctan2(q[..., 3], q[..., 0]))


def hinge_angle_eq11(q_rel: ArrayLike) -> Array:
    """Hinge angle as the first z-x'-y'' Euler angle (eq. 11, ISB), rad."""
    q = np.asarray(q_rel, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return Q.wrap_to_pi(np.arctan2(2 * z * w - 2 * y * x, w * w + y * y - x * x - z * z))


def joint_angle(
    quat1: ArrayLike, quat2: ArrayLike, axis1: ArrayLike, axis2: ArrayLike, delta: ArrayLike = 0.0,
    method: str = "eq13",
) -> Array:
    """Hinge angle (N,) rad after applying heading offset ``delta`` (N,) or scalar.

    ``method``: ``"eq13"`` (the paper's choice) or ``"eq11"`` (ISB Euler angle).
    """
    fns = {"eq13": hinge_angle_eq13, "eq11": hinge_angle_eq11}
    if method not in fns:
        raise ValueError(f'invalid angle method "{method}" (valid: {", ".join(fns)})')
    q2c = correct(quat2, np.broadcast_to(np.asarray(delta, dtype=float), np.shape(quat2)[:-1]))
    return fns[method](relative_segment_quat(quat1, q2c, axis1, axis2))
