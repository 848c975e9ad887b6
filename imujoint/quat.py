"""Vectorised quaternion math.

Convention (as in qmt): scalar first ``(w, x, y, z)``, Hamilton product, a
quaternion ``q`` maps sensor coordinates to earth coordinates
(``v_E = q * v_S * q^-1``). Every function accepts arrays of shape ``(..., 4)``
(and ``(..., 3)`` for vectors), broadcasts over the leading dimensions and keeps
the input shape.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "mul",
    "conj",
    "inv",
    "normalize",
    "rotate",
    "from_axis_angle",
    "from_rotvec",
    "to_rotvec",
    "angle",
    "rot_z",
    "heading",
    "from_two_vectors",
    "slerp",
    "from_matrix",
    "to_matrix",
    "wrap_to_pi",
    "canonical",
    "random",
]

Array = NDArray[np.float64]


def _q(q: ArrayLike) -> Array:
    a = np.asarray(q, dtype=float)
    if a.shape[-1:] != (4,):
        raise ValueError(f"expected quaternions of shape (..., 4), got shape {a.shape}")
    return a


def _v(v: ArrayLike) -> Array:
    a = np.asarray(v, dtype=float)
    if a.shape[-1:] != (3,):
        raise ValueError(f"expected vectors of shape (..., 3), got shape {a.shape}")
    return a


def mul(q1: ArrayLike, q2: ArrayLike) -> Array:
    """Hamilton product ``q1 * q2``, shapes (..., 4), broadcast."""
    a, b = _q(q1), _q(q2)
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def conj(q: ArrayLike) -> Array:
    """Conjugate ``(w, -x, -y, -z)``; the inverse of a unit quaternion."""
    a = _q(q)
    return a * np.array([1.0, -1.0, -1.0, -1.0])


def inv(q: ArrayLike) -> Array:
    """Inverse ``conj(q) / |q|^2`` (equals :func:`conj` for unit quaternions)."""
    a = _q(q)
    return conj(a) / np.sum(a * a, axis=-1, keepdims=True)


def normalize(q: ArrayLike) -> Array:
    """Scale to unit norm along the last axis."""
    a = np.asarray(q, dtype=float)
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def rotate(q: ArrayLike, v: ArrayLike) -> Array:
    """Rotate vectors: ``q * v * q^-1`` for unit ``q`` (..., 4), ``v`` (..., 3)."""
    a, b = _q(q), _v(v)
    w = a[..., :1]
    u = a[..., 1:]
    t = 2.0 * np.cross(u, b)
    return b + w * t + np.cross(u, t)


def from_axis_angle(axis: ArrayLike, angle: ArrayLike) -> Array:
    """Quaternion of a rotation by ``angle`` (rad, (...,)) about unit ``axis`` (..., 3)."""
    ax = normalize(_v(axis))
    half = 0.5 * np.asarray(angle, dtype=float)[..., None]
    vec = np.sin(half) * ax
    w = np.broadcast_to(np.cos(half), vec.shape[:-1] + (1,))
    q = np.concatenate([w, vec], axis=-1)
    return np.where(np.isnan(q).any(axis=-1, keepdims=True), np.nan, q)  # a NaN input gives an all-NaN row


def from_rotvec(rv: ArrayLike) -> Array:
    """Quaternion from a rotation vector (..., 3), rad (exponential map)."""
    r = _v(rv)
    ang = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * ang
    # sin(a/2)/a, with its series near 0
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(ang > 1e-8, np.sin(half) / np.where(ang > 0, ang, 1.0), 0.5 - ang**2 / 48.0)
    return np.concatenate([np.cos(half), k * r], axis=-1)


def to_rotvec(q: ArrayLike) -> Array:
    """Rotation vector (..., 3), rad, angle in [0, pi] (logarithmic map)."""
    a = canonical(_q(q))
    w = np.clip(a[..., :1], -1.0, 1.0)
    u = a[..., 1:]
    s = np.linalg.norm(u, axis=-1, keepdims=True)
    ang = 2.0 * np.arctan2(s, w)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(s > 1e-12, ang / np.where(s > 0, s, 1.0), 2.0 / np.where(w != 0, w, 1.0))
    return k * u


def angle(q: ArrayLike) -> Array:
    """Rotation angle (...,) in [0, pi], rad."""
    a = _q(q)
    return 2.0 * np.arctan2(np.linalg.norm(a[..., 1:], axis=-1), np.abs(a[..., 0]))


def rot_z(angle: ArrayLike) -> Array:
    """Quaternion of a rotation about the vertical (earth z) axis, ``angle`` (...,) rad."""
    half = 0.5 * np.asarray(angle, dtype=float)
    z = 0.0 * half  # NaN where the angle is NaN: an all-NaN row
    return np.stack([np.cos(half), z, z, np.sin(half)], axis=-1)


def heading(v: ArrayLike) -> Array:
    """Heading ``atan2(y, x)`` (...,) rad of vectors (..., 3) in the horizontal plane."""
    a = _v(v)
    return np.arctan2(a[..., 1], a[..., 0])


def from_two_vectors(a: ArrayLike, b: ArrayLike) -> Array:
    """Shortest-arc rotation (..., 4) that turns direction ``a`` onto ``b`` (..., 3).

    For antiparallel vectors the rotation is by pi about an axis perpendicular to
    ``a``: the direction of ``a x e_y``, or of ``a x e_x`` when ``a`` is along y
    (so ``-z`` is reached from ``z`` by pi about x).
    """
    a = normalize(_v(a))
    b = normalize(_v(b))
    a, b = np.broadcast_arrays(a, b)
    c = np.cross(a, b)
    d = np.sum(a * b, axis=-1, keepdims=True)
    sn = np.linalg.norm(c, axis=-1, keepdims=True)
    half = 0.5 * np.arctan2(sn, d)  # half the angle, accurate near 0 and near pi (unlike 1 + a.b)
    with np.errstate(invalid="ignore", divide="ignore"):
        axis = np.where(sn > 0, c / np.where(sn > 0, sn, 1.0), 0.0)
    q = np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)
    anti = (d[..., 0] < 0.0) & (sn[..., 0] == 0.0)  # exactly antiparallel: no axis from the cross product
    if np.any(anti):
        ex = np.broadcast_to([1.0, 0.0, 0.0], a.shape)
        ey = np.broadcast_to([0.0, 1.0, 0.0], a.shape)
        perp = np.cross(a, ey)
        small = np.linalg.norm(perp, axis=-1, keepdims=True) < 1e-6
        perp = np.where(small, np.cross(a, ex), perp)
        q = np.where(anti[..., None], np.concatenate([np.zeros_like(d), perp], axis=-1), q)
    return normalize(q)


def slerp(q0: ArrayLike, q1: ArrayLike, s: ArrayLike) -> Array:
    """Spherical linear interpolation, ``s`` (...,) in [0, 1], shortest path."""
    a, b = _q(q0), _q(q1)
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0, -b, b)
    rel = mul(conj(a), b)
    return normalize(mul(a, from_rotvec(np.asarray(s, dtype=float)[..., None] * to_rotvec(rel))))


def to_matrix(q: ArrayLike) -> Array:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4)."""
    w, x, y, z = np.moveaxis(_q(q), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def from_matrix(m: ArrayLike) -> Array:
    """Unit quaternions (..., 4), w >= 0, of rotation matrices (..., 3, 3).

    Shepperd's method: of the four candidates ``4 w q``, ``4 x q``, ``4 y q``, ``4 z q`` the one of the
    largest of ``tr, r00, r11, r22`` (the best conditioned), normalised; NaN in, NaN out.
    """
    r = np.asarray(m, dtype=float)
    if r.shape[-2:] != (3, 3):
        raise ValueError(f"expected matrices of shape (..., 3, 3), got shape {r.shape}")
    flat = np.ascontiguousarray(r.reshape(-1, 3, 3))
    return _from_matrix_rows(flat).reshape(r.shape[:-2] + (4,))


@numba.njit(cache=True)
def _from_matrix_rows(r):  # pragma: no cover - compiled
    out = np.empty((r.shape[0], 4))
    for i in range(r.shape[0]):
        r00, r11, r22 = r[i, 0, 0], r[i, 1, 1], r[i, 2, 2]
        tr = r00 + r11 + r22
        a = r[i, 2, 1] - r[i, 1, 2]  # 4 w x
        b = r[i, 0, 2] - r[i, 2, 0]  # 4 w y
        c = r[i, 1, 0] - r[i, 0, 1]  # 4 w z
        xy = r[i, 0, 1] + r[i, 1, 0]
        xz = r[i, 0, 2] + r[i, 2, 0]
        yz = r[i, 1, 2] + r[i, 2, 1]
        best, big = 0, tr  # the first largest, NaN counting as largest (as numpy's argmax)
        for j, d in ((1, r00), (2, r11), (3, r22)):
            if big == big and (d > big or d != d):
                best, big = j, d
        if best == 0:
            q0, q1, q2, q3 = 1.0 + tr, a, b, c
        elif best == 1:
            q0, q1, q2, q3 = a, 1.0 + 2.0 * r00 - tr, xy, xz
        elif best == 2:
            q0, q1, q2, q3 = b, xy, 1.0 + 2.0 * r11 - tr, yz
        else:
            q0, q1, q2, q3 = c, xz, yz, 1.0 + 2.0 * r22 - tr
        n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        if q0 / n < 0.0:
            n = -n
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = q0 / n, q1 / n, q2 / n, q3 / n
    return out


def canonical(q: ArrayLike) -> Array:
    """The representative with ``w >= 0`` (q and -q are the same rotation)."""
    a = _q(q)
    return np.where(a[..., :1] < 0, -a, a)


def wrap_to_pi(x: ArrayLike) -> Array:
    """Wrap angles (rad) to (-pi, pi]."""
    a = np.asarray(x, dtype=float)
    r = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    return np.where(r <= -np.pi, r + 2.0 * np.pi, r)  # mod may round up to 2 pi just above +pi


def random(shape: tuple[int, ...] | int, rng: np.random.Generator) -> Array:
    """Uniformly distributed random unit quaternions of shape ``shape + (4,)``."""
    shp = (shape,) if isinstance(shape, int) else tuple(shape)
    return canonical(normalize(rng.standard_normal(shp + (4,))))
