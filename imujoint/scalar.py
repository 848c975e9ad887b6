"""Scalar quaternion and angle helpers for compiled (numba) kernels.

One definition each, shared by the compiled kernels of imujoint, factors and estimators; ``(w, x, y, z)``,
Hamilton product, as :mod:`imujoint.quat`.
"""

from __future__ import annotations

import math

import numba

__all__ = ["qmul", "rotate", "wrap", "wrap_mod"]


@numba.njit(cache=True, inline="always")
def qmul(a0, a1, a2, a3, b0, b1, b2, b3):  # pragma: no cover - compiled
    """Hamilton product ``a * b`` of two quaternions given by components."""
    return (
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
    )


@numba.njit(cache=True, inline="always")
def rotate(q0, q1, q2, q3, v0, v1, v2):  # pragma: no cover - compiled
    """``q * v * q^-1`` for a unit quaternion ``q`` and a vector ``v``, by components."""
    t0 = 2.0 * (q2 * v2 - q3 * v1)
    t1 = 2.0 * (q3 * v0 - q1 * v2)
    t2 = 2.0 * (q1 * v1 - q2 * v0)
    return (
        v0 + q0 * t0 + (q2 * t2 - q3 * t1),
        v1 + q0 * t1 + (q3 * t0 - q1 * t2),
        v2 + q0 * t2 + (q1 * t1 - q2 * t0),
    )


@numba.njit(cache=True, inline="always")
def wrap_mod(x):  # pragma: no cover - compiled
    """Wrap to (-pi, pi] by the formula of :func:`imujoint.quat.wrap_to_pi`."""
    r = math.pi - ((math.pi - x) % (2.0 * math.pi))
    return r + 2.0 * math.pi if r <= -math.pi else r  # mod may round up to 2 pi just above +pi


@numba.njit(cache=True, inline="always")
def wrap(x):  # pragma: no cover - compiled
    """Wrap to (-pi, pi]; exact (returns ``x``) inside, one 2 pi shift for |x| < 3 pi, else :func:`wrap_mod`."""
    if -math.pi < x <= math.pi:
        return x
    if -3.0 * math.pi < x <= 3.0 * math.pi:
        return x - 2.0 * math.pi if x > math.pi else x + 2.0 * math.pi
    return wrap_mod(x)
