"""Scalar quaternion and angle helpers for compiled (numba) kernels.

One definition each, shared by the compiled kernels of imujoint, factors and estimators; ``(w, x, y, z)``,
Hamilton product, as :mod:`imujoint.quat`.
"""

from __future__ import annotations

import math

import numba

__all__ = ["qmul", "rotate", "wrap", "wrap_mod", "exp_quat", "atan2_select", "wrap_near"]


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


# Cephes' double-precision arctangent (S. L. Moshier, "Methods and Programs for Mathematical Functions",
# 1989): argument reduction by tan(3 pi / 8) and tan(pi / 8), then a (4, 5) rational approximation;
# error below 2 ulp. glibc's atan2 is correctly rounded and several times slower; the outputs of the
# kernels that use this one agree with it to 1e-15 rad (tests/test_scalar.py).
_ATAN_P0, _ATAN_P1, _ATAN_P2, _ATAN_P3, _ATAN_P4 = (
    -8.750608600031904122785e-01, -1.615753718733365076637e01, -7.500855792314704667340e01,
    -1.228866684490136173410e02, -6.485021904942025371773e01)
_ATAN_Q0, _ATAN_Q1, _ATAN_Q2, _ATAN_Q3, _ATAN_Q4 = (
    2.485846490142306297962e01, 1.650270098316988542046e02, 4.328810604912902668951e02,
    4.853903996359136964868e02, 1.945506571482613964425e02)
_T3P8 = 2.41421356237309504880  # tan(3 pi / 8)
_MOREBITS = 6.123233995736765886130e-17  # pi / 2 - fl(pi / 2)


@numba.njit(cache=True, inline="always")
def _atan_reduced(x):  # pragma: no cover - compiled
    """Cephes' (4, 5) rational approximation of ``atan(x)`` for a reduced ``|x| <= 0.66``."""
    z = x * x
    p = (((_ATAN_P0 * z + _ATAN_P1) * z + _ATAN_P2) * z + _ATAN_P3) * z + _ATAN_P4
    q = ((((z + _ATAN_Q0) * z + _ATAN_Q1) * z + _ATAN_Q2) * z + _ATAN_Q3) * z + _ATAN_Q4
    return x * (z * p / q) + x


@numba.njit(cache=True, inline="always")
def atan_pos(x):  # pragma: no cover - compiled
    """``atan(x)`` for ``x >= 0`` (finite or +inf), Cephes' reduction and rational approximation."""
    if x > _T3P8:
        base = 0.5 * math.pi
        extra = _MOREBITS
        x = -1.0 / x
    elif x <= 0.66:
        base = 0.0
        extra = 0.0
    else:
        base = 0.25 * math.pi
        extra = 0.5 * _MOREBITS
        x = (x - 1.0) / (x + 1.0)
    return base + (_atan_reduced(x) + extra)


@numba.njit(cache=True, inline="always")
def atan2(y, x):  # pragma: no cover - compiled
    """``atan2(y, x)`` in [-pi, pi] by :func:`atan_pos` (NaN in, NaN out; ``atan2(0, 0) = 0``).

    ``y = +-0`` with ``x < 0`` gives ``+pi`` (libm: the sign of the zero); elsewhere within 2 ulp of libm.
    """
    ax = abs(x)
    ay = abs(y)
    if ay <= ax:
        a = atan_pos(ay / ax) if ax > 0.0 else 0.0
    else:
        a = 0.5 * math.pi - atan_pos(ax / ay)
    if x < 0.0:
        a = math.pi - a
    if y < 0.0:
        a = -a
    if math.isnan(x) or math.isnan(y):
        return math.nan
    return a


# Cephes' minimax polynomials of sin and cos on [-pi/4, pi/4] (sin.c: sincof, coscof); error below 1 ulp there.
_SIN0, _SIN1, _SIN2, _SIN3, _SIN4, _SIN5 = (
    1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
    -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1)
_COS0, _COS1, _COS2, _COS3, _COS4, _COS5 = (
    -1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
    2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2)


@numba.njit(cache=True, inline="always")
def half_angle(a):  # pragma: no cover - compiled
    """``(cos(a / 2), sin(a / 2))`` for ``a`` in [-pi, pi], without a libm call.

    ``x = a / 4`` lies in [-pi/4, pi/4], where Cephes' polynomials give ``sin x``, ``cos x``; then the
    double-angle formulas. Within 4e-16 of ``math.cos``/``math.sin`` (tests/test_scalar.py).
    """
    x = 0.25 * a
    z = x * x
    s = x + x * z * (((((_SIN0 * z + _SIN1) * z + _SIN2) * z + _SIN3) * z + _SIN4) * z + _SIN5)
    c = 1.0 - 0.5 * z + z * z * (((((_COS0 * z + _COS1) * z + _COS2) * z + _COS3) * z + _COS4) * z + _COS5)
    return (c - s) * (c + s), 2.0 * s * c


@numba.njit(cache=True, inline="always")
def exp_quat(r0, r1, r2):  # pragma: no cover - compiled
    """Unit quaternion ``(w, x, y, z)`` of the rotation vector ``(r0, r1, r2)`` rad, by the formula of
    :func:`imujoint.quat.from_rotvec` (``sin(a/2) / a`` with its series below 1e-8; NaN in, NaN out)."""
    ang = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    half = 0.5 * ang
    k = math.sin(half) / ang if ang > 1e-8 else 0.5 - ang * ang / 48.0
    return math.cos(half), k * r0, k * r1, k * r2


@numba.njit(cache=True, inline="always")
def log_quat(w, x, y, z):  # pragma: no cover - compiled
    """Rotation vector ``(r0, r1, r2)`` rad (angle in [0, pi]) of the unit quaternion ``(w, x, y, z)``, by the
    formula of :func:`imujoint.quat.to_rotvec` (the representative with ``w >= 0``, ``w`` clipped to [-1, 1],
    ``2 u / w`` below ``|u| = 1e-12``); the inverse of :func:`exp_quat`."""
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    w = min(max(w, -1.0), 1.0)
    s = math.sqrt(x * x + y * y + z * z)
    k = 2.0 * math.atan2(s, w) / s if s > 1e-12 else 2.0 / (w if w != 0.0 else 1.0)
    return k * x, k * y, k * z


# Branch-free forms (every case computed, one chosen by selects): loops of them compile to SIMD code, which the
# branches of the forms above prevent. Same operations in the same order as those, so bitwise the same results.


@numba.njit(cache=True, inline="always")
def atan_pos_select(x):  # pragma: no cover - compiled
    """:func:`atan_pos` without branches (bitwise equal to it)."""
    big = x > _T3P8
    small = x <= 0.66
    base = 0.5 * math.pi if big else (0.0 if small else 0.25 * math.pi)
    extra = _MOREBITS if big else (0.0 if small else 0.5 * _MOREBITS)
    xb = -1.0 / (x if big else 1.0)  # no division by zero, under numba's python error model too
    xm = (x - 1.0) / (x + 1.0)
    x = xb if big else (x if small else xm)
    return base + (_atan_reduced(x) + extra)


@numba.njit(cache=True, inline="always")
def atan2_select(y, x):  # pragma: no cover - compiled
    """:func:`atan2` without branches (bitwise equal to it, NaN and zeros included)."""
    ax = abs(x)
    ay = abs(y)
    swap = ay > ax
    num = ax if swap else ay
    den = ay if swap else ax
    r = atan_pos_select(num / (den if den > 0.0 else 1.0))  # ax = ay = 0: r not chosen below
    a = 0.5 * math.pi - r if swap else (r if ax > 0.0 else 0.0)
    a = math.pi - a if x < 0.0 else a
    a = -a if y < 0.0 else a
    return math.nan if (math.isnan(x) or math.isnan(y)) else a


@numba.njit(cache=True, inline="always")
def wrap_near(x):  # pragma: no cover - compiled
    """:func:`wrap` for ``-3 pi < x <= 3 pi`` (e.g. twice an ``atan2``), without branches; bitwise equal there."""
    shifted = x - 2.0 * math.pi if x > math.pi else x + 2.0 * math.pi
    return x if (x > -math.pi and x <= math.pi) else shifted
