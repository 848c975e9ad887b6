"""Plausibility of a recording: the wrong-but-well-formed input real exports contain.

:class:`~imujoint.Recording` checks what is malformed (shapes, partly-NaN rows,
infinities, non-increasing time, non-unit quaternions). This module checks what
is well formed but physically wrong: quaternions stored ``x, y, z, w``, a
gyroscope in deg/s, an accelerometer in g, time stamps in milliseconds,
irregular sampling, one sensor's data repeated in the other, a recording too
short for what is asked of it. Each detector is a pure function returning
:class:`Finding` objects that carry their evidence (the field, the figure that
gave it away and the threshold it crossed); :func:`check_plausibility` runs
them all, and :func:`report` turns findings into an
:class:`ImplausibleInputError` (where a result would be meaningless) or
:class:`ImplausibleInputWarning` warnings. The command line and every
estimator's ``run`` call :func:`check_plausibility` once; constructing a
``Recording`` stays cheap and checks nothing of this.

Every detector looks at no more than :data:`MAX_SAMPLES` evenly spread samples
(or sample pairs), so its cost is bounded whatever the length of the recording.

Thresholds and their physical reasons are in each function's docstring and in
docs/reliability.md.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from . import quat as Q
from .recording import InputError, Recording
from .scalar import qmul, rotate
from .stats import median

__all__ = [
    "Finding",
    "ImujointWarning",
    "ImplausibleInputWarning",
    "ImplausibleInputError",
    "UnobservableWarning",
    "check_plausibility",
    "report",
    "time_findings",
    "quaternion_order_findings",
    "gyroscope_unit_findings",
    "accelerometer_unit_findings",
    "magnetometer_unit_findings",
    "repeated_sensor_findings",
    "too_short",
    "observability",
    "G",
    "MAX_SAMPLES",
]

Array = NDArray[np.float64]

#: Standard gravity, m/s^2.
G = 9.80665
#: Largest number of samples (or consecutive-sample pairs) a detector looks at: 5,000 pairs decide an
#: agreement or a scale to about 1/sqrt(5000) = 1.4 % of its spread, far finer than any threshold here.
MAX_SAMPLES = 5_000


class ImujointWarning(UserWarning):
    """Base category of the warnings imujoint emits about its input or its results."""


class ImplausibleInputWarning(ImujointWarning):
    """The input is well formed but something in it looks physically wrong (the message gives the evidence)."""


class UnobservableWarning(ImujointWarning):
    """The recording does not determine what is estimated (joint axis vertical throughout, no motion)."""


class ImplausibleInputError(InputError):
    """Well-formed input for which a result would be meaningless (the message gives the evidence)."""


@dataclass(frozen=True, kw_only=True)
class Finding:
    """One piece of evidence that the input is wrong.

    Attributes
    ----------
    code : str
        Short identifier of the check, e.g. ``"quat_order"``, ``"gyr_unit"``.
    field : str
        Recording field it concerns, e.g. ``"quat1"``, ``"t"``.
    figure : float
        The measured figure that gave it away (its meaning is in ``message``).
    threshold : float
        The threshold that figure crossed.
    severity : {"error", "warning"}
        ``"error"`` where any result would be meaningless.
    message : str
        One line naming the field, the figure, what was expected and what to do.
    """

    code: str
    field: str
    figure: float
    threshold: float
    severity: str
    message: str

    def __post_init__(self) -> None:
        if self.severity not in ("error", "warning"):
            raise ValueError(f'invalid severity "{self.severity}" (valid: error, warning)')


@functools.lru_cache(maxsize=64)
def _spread(n: int, cap: int = MAX_SAMPLES) -> NDArray[np.intp]:
    """At most ``cap`` indices evenly spread over ``range(n)`` (read-only; the same array for the same ``n``)."""
    k = np.arange(n) if n <= cap else np.linspace(0, n - 1, cap).astype(np.intp)  # strictly increasing for n > cap
    k.flags.writeable = False
    return k


def _pairs(n: int, cap: int = MAX_SAMPLES) -> NDArray[np.intp]:
    """At most ``cap`` indices ``k`` evenly spread over ``range(n - 1)`` (pairs ``k, k + 1``)."""
    return _spread(max(n - 1, 0), cap)


def _finite_rows(*arrays: Array) -> NDArray[np.bool_]:
    """Rows finite in every array. A :class:`Recording`'s rows are all finite or all NaN (it rejects
    anything else), and so are rows computed from them row by row: the first column decides."""
    ok = np.isfinite(arrays[0][:, 0])
    for a in arrays[1:]:
        ok &= np.isfinite(a[:, 0])
    return ok


def _row_norms(a: Array) -> Array:
    """Euclidean norm of each row of ``a`` (N, k) (as ``np.linalg.norm(a, axis=1)``, without its slow
    reduction over a short axis)."""
    return np.sqrt(np.einsum("ij,ij->i", a, a))


# --- time ------------------------------------------------------------------------

#: Sampling rates of inertial sensors recording motion, Hz: below 0.5 Hz (intervals above 2 s) no body
#: motion is resolved (voluntary movement has content up to about 10 Hz; even slow trackers sample at 1 Hz
#: or faster), above 100 kHz no MEMS IMU delivers data (their output rates end at a few tens of kHz).
RATE_RANGE = (0.5, 100_000.0)
#: Largest relative standard deviation of the sample interval accepted without a warning.
JITTER_MAX = 0.05
#: An interval longer than this many median intervals is a gap (samples missing without NaN rows).
GAP_FACTOR = 1.5


@numba.njit(cache=True)
def _interval_stats(t, limit):  # pragma: no cover - compiled
    """Of the intervals ``dt = np.diff(t)``: the number of regular ones (``dt <= limit``), their standard deviation
    (as ``np.std``: the mean first, then the mean squared deviation; NaN for none) and the number of the others
    (gaps), without the array of intervals."""
    n = 0
    total = 0.0
    for i in range(t.size - 1):
        d = t[i + 1] - t[i]
        if d <= limit:
            n += 1
            total += d
    mean = total / n if n else math.nan
    ss = 0.0
    for i in range(t.size - 1):
        d = t[i + 1] - t[i]
        if d <= limit:
            ss += (d - mean) * (d - mean)
    return n, (math.sqrt(ss / n) if n else math.nan), t.size - 1 - n


def time_findings(t: Array) -> list[Finding]:
    """Time stamps in the wrong unit, irregular sampling and gaps.

    - Unit: the median interval must give a rate within :data:`RATE_RANGE` (0.5 Hz to
      100 kHz). Below 0.5 Hz no IMU records body motion, so a median interval of 10 "s"
      is 10 ms stored as milliseconds: an error naming the unit (ms or us) whose
      conversion gives a rate in 10 Hz - 10 kHz. Above 100 kHz: a warning. (Milliseconds
      at 500 Hz or faster give 0.5 Hz or more and pass here; the gyroscope's scale
      against the orientations, :func:`gyroscope_unit_findings`, then shows the factor
      1000.)
    - Jitter: the standard deviation of the intervals (gaps excluded) relative to
      the median interval. Above :data:`JITTER_MAX` = 5 %: a warning. Reason: an
      orientation fusion that assumes a fixed rate (vqf) integrates each interval's
      timing error ``e dt`` into a rotation error ``|w| e dt``; with true interval
      jitter this random-walks as ``|w| e dt sqrt(N)``, which at 5 % and 100 Hz reaches
      1 deg after about 40 s of 1 rad/s motion. Resample when asked
      (:func:`imujoint.resample.resample`), never silently.
    - Gaps: intervals longer than :data:`GAP_FACTOR` = 1.5 median intervals (a
      missing sample at least) are samples dropped without NaN rows: a warning with
      their number and the longest.
    """
    out: list[Finding] = []
    if t.size < 3:
        return out
    k = _spread(t.size - 1)
    med = float(np.median(t[k + 1] - t[k]))  # the intervals at k, as np.diff(t)[k]
    rate = 1.0 / med
    lo, hi = RATE_RANGE
    if rate < lo:
        hint = ""
        for unit, f in (("milliseconds", 1e-3), ("microseconds", 1e-6), ("nanoseconds", 1e-9)):
            if 10.0 <= 1.0 / (med * f) <= 10_000.0:
                hint = f"; as {unit} they give {1.0 / (med * f):.4g} Hz: divide t by {1 / f:g}"
                break
        out.append(Finding(code="t_unit", field="t", figure=med, threshold=1.0 / lo, severity="error",
                           message=f"t: median sample interval {med:.4g} s ({rate:.3g} Hz) is longer than the "
                                   f"{1.0 / lo:g} s of the slowest IMU recording motion (expected seconds){hint}"))
        return out
    if rate > hi:
        out.append(Finding(code="t_unit", field="t", figure=med, threshold=1.0 / hi, severity="warning",
                           message=f"t: median sample interval {med:.3g} s ({rate:.4g} Hz) is faster than any IMU "
                                   f"(<= {hi:g} Hz); expected seconds"))
    n_regular, std, n_gaps = _interval_stats(t, GAP_FACTOR * med)
    if n_regular >= 2:
        jitter = float(std / med)
        if jitter > JITTER_MAX:
            dt = np.diff(t)
            regular = dt <= GAP_FACTOR * med
            out.append(Finding(
                code="t_jitter", field="t", figure=jitter, threshold=JITTER_MAX, severity="warning",
                message=f"t: irregular sampling, interval jitter {100 * jitter:.1f} % of the median {med * 1e3:.4g} ms "
                        f"(std {np.std(dt[regular]) * 1e3:.3g} ms, range {dt[regular].min() * 1e3:.4g}-"
                        f"{dt[regular].max() * 1e3:.4g} ms; warned above {100 * JITTER_MAX:g} %); orientation fusion "
                        f"assumes a fixed rate: resample if that matters (imujoint estimate --resample linear)"))
    if n_gaps:
        dt = np.diff(t)
        gaps = ~(dt <= GAP_FACTOR * med)
        longest = float(dt[gaps].max())
        out.append(Finding(
            code="t_gap", field="t", figure=longest, threshold=GAP_FACTOR * med, severity="warning",
            message=f"t: {int(gaps.sum())} gap(s) without samples, longest {longest:.4g} s = {longest / med:.1f} "
                    f"median intervals (more than {GAP_FACTOR:g}); mark dropouts as NaN rows, or resample "
                    f"(imujoint estimate --resample linear) for orientation fusion, which assumes a fixed rate"))
    return out


# --- quaternion order -----------------------------------------------------------

#: Agreement (weighted mean cosine) above which a quaternion order explains the gyroscope or gravity.
AGREE = 0.8
#: Agreement below which the stored order does not explain them (an error if another order does).
DISAGREE = 0.7
#: Agreement below which, with no order explaining the signals, the quaternions seem to belong elsewhere.
FOREIGN = 0.5
#: Least gyroscope rate, rad/s, of a sample pair used in the rate comparison (well above gyroscope noise
#: of about 0.005 rad/s and residual bias of about 0.01 rad/s).
MIN_RATE = 0.2
#: Least number of sample pairs (or samples) a comparison needs to decide.
MIN_EVIDENCE = 20

_ORDERS = {
    "x, y, z, w (scalar last)": lambda q: q[:, [3, 0, 1, 2]],
    "earth -> sensor (conjugate)": lambda q: q * np.array([1.0, -1.0, -1.0, -1.0]),
}


def _pair_motion(t: Array, q: Array, gyr: Array) -> tuple[Array, Array, Array, Array, Array]:
    """Over at most MAX_SAMPLES spread sample pairs with finite data: the sensor-frame rotation vector of
    each interval ``to_rotvec(q_k^-1 q_k+1)`` (P, 3) and its angle (P,), the mean gyroscope rate (P, 3)
    and its norm (P,), the interval (P,) s. Shared by the rate agreement and the rate scale.

    Two compiled passes around numpy's ``arctan2``: the rotation vector is that of
    :func:`imujoint.quat.to_rotvec` to the last bit (tests/test_fast_paths.py)."""
    k = _pairs(t.size)
    u, w, s, g, dt = np.empty((k.size, 3)), np.empty(k.size), np.empty(k.size), np.empty((k.size, 3)), \
        np.empty(k.size)
    m = _pair_rows(np.ascontiguousarray(t), np.ascontiguousarray(q), np.ascontiguousarray(gyr), k, u, w, s, g, dt)
    ang, gn = 2.0 * np.arctan2(s[:m], w[:m]), np.empty(m)
    rv = u[:m]
    _rotvec_rows(rv, w[:m], s[:m], ang, g[:m], gn)
    return rv, ang, g[:m], gn, dt[:m]


@numba.njit(cache=True)
def _pair_rows(t, q, gyr, k, u, w, s, g, dt):  # pragma: no cover - compiled
    """For the pairs ``k_i, k_i + 1`` with finite data (in order): ``q_k^-1 q_k+1`` as
    :func:`imujoint.quat.to_rotvec` takes it (the representative with ``w >= 0``), its vector part into ``u``,
    ``w`` clipped to [-1, 1] into ``w``, the norm of ``u`` into ``s``; the mean gyroscope rate into ``g``, the
    interval into ``dt``. Returns their number."""
    m = 0
    for i in range(k.size):
        a, b = k[i], k[i] + 1
        g0 = 0.5 * (gyr[a, 0] + gyr[b, 0])
        if not (math.isfinite(q[a, 0]) and math.isfinite(q[b, 0]) and math.isfinite(g0)):
            continue  # rows are all finite or all NaN (a Recording's rule)
        d0, d1, d2, d3 = qmul(q[a, 0], -q[a, 1], -q[a, 2], -q[a, 3], q[b, 0], q[b, 1], q[b, 2], q[b, 3])
        if d0 < 0.0:
            d0, d1, d2, d3 = -d0, -d1, -d2, -d3
        u[m, 0], u[m, 1], u[m, 2] = d1, d2, d3
        w[m] = min(max(d0, -1.0), 1.0)
        s[m] = math.sqrt(d1 * d1 + d2 * d2 + d3 * d3)
        g[m, 0] = g0
        g[m, 1] = 0.5 * (gyr[a, 1] + gyr[b, 1])
        g[m, 2] = 0.5 * (gyr[a, 2] + gyr[b, 2])
        dt[m] = t[b] - t[a]
        m += 1
    return m


@numba.njit(cache=True)
def _rotvec_rows(u, w, s, ang, g, gn):  # pragma: no cover - compiled
    """In place: ``u`` (P, 3) becomes the rotation vector ``u * ang / s`` (``2 u / w`` below ``s = 1e-12``, as
    :func:`imujoint.quat.to_rotvec`), ``ang`` (P,) its norm; ``gn`` the norms of ``g``."""
    for i in range(ang.size):
        f = ang[i] / (s[i] if s[i] > 0.0 else 1.0) if s[i] > 1e-12 else 2.0 / (w[i] if w[i] != 0.0 else 1.0)
        u[i, 0], u[i, 1], u[i, 2] = f * u[i, 0], f * u[i, 1], f * u[i, 2]
        ang[i] = math.sqrt(u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1] + u[i, 2] * u[i, 2])
        gn[i] = math.sqrt(g[i, 0] * g[i, 0] + g[i, 1] * g[i, 1] + g[i, 2] * g[i, 2])


def _rate_agreement(t: Array, q: Array, gyr: Array,
                    motion: tuple[Array, Array, Array, Array, Array] | None = None) -> tuple[float, int]:
    """Weighted mean cosine between the rate implied by ``q`` and ``gyr``, and the pairs used
    (``motion``: :func:`_pair_motion` of the same arguments, if computed already)."""
    rv, ang, g, gn, dt = _pair_motion(t, q, gyr) if motion is None else motion
    num, den, used = _agreement_sums(rv, ang, g, gn, dt, MIN_RATE)  # moving, the rotation not aliased
    if used < MIN_EVIDENCE:
        return math.nan, used
    return (num / den if den > 0 else math.nan), used


@numba.njit(cache=True)
def _agreement_sums(rv, ang, g, gn, dt, min_rate):  # pragma: no cover - compiled
    """Over the pairs with ``gn > min_rate`` and ``ang < 1``: the sums of ``w . g`` and ``|w| |g|`` with
    ``w = rv / dt`` (the implied rate), and the number of those pairs (:func:`_rate_agreement`)."""
    num = 0.0
    den = 0.0
    used = 0
    for i in range(ang.size):
        if not (gn[i] > min_rate and ang[i] < 1.0):
            continue
        w0, w1, w2 = rv[i, 0] / dt[i], rv[i, 1] / dt[i], rv[i, 2] / dt[i]
        num += w0 * g[i, 0] + w1 * g[i, 1] + w2 * g[i, 2]
        den += math.sqrt(w0 * w0 + w1 * w1 + w2 * w2) * gn[i]
        used += 1
    return num, den, used


def _gravity_agreement(q: Array, acc: Array) -> tuple[float, int]:
    """Weighted mean cosine between the specific force turned into the earth frame by ``q`` and up (+z)."""
    k = _spread(q.shape[0])
    qq, a = q[k], acc[k]
    ok = _finite_rows(qq, a)
    qq, a = qq[ok], a[ok]
    n = np.linalg.norm(a, axis=1)
    use = n > 0
    if use.sum() < MIN_EVIDENCE:
        return math.nan, int(use.sum())
    up = Q.rotate(qq[use], a[use])[:, 2]
    return float(np.sum(up) / np.sum(n[use])), int(use.sum())


def quaternion_order_findings(rec: Recording, *, _motion: dict | None = None) -> list[Finding]:
    """Quaternions stored in another order or convention than (w, x, y, z), sensor -> earth.

    For each sensor with ``quat`` and a gyroscope or an accelerometer, two figures,
    each a weighted mean cosine in [-1, 1] (1 = perfect agreement):

    - rate: the angular rate implied by consecutive orientations,
      ``to_rotvec(q_k^-1 q_k+1) / dt`` (sensor frame), against the gyroscope, over
      sample pairs turning faster than :data:`MIN_RATE` = 0.2 rad/s; direction only,
      so a gyroscope in deg/s does not disturb it;
    - gravity: the specific force turned into the earth frame, ``q a q^-1``, against
      up (+z); linear accelerations lower it (0.83 for BROAD's hand-held IMU).

    A figure agrees above :data:`AGREE` = 0.8 (about 37 deg) and disagrees below
    :data:`DISAGREE` = 0.7 (46 deg). Measured for the stored order: 0.94-1.00 on
    simulations (finger and knee, vqf 9D and 6D), on BROAD's optical orientations of a
    hand-held IMU 0.999 (rate) and 0.83-0.88 (gravity, with translations). For wrong
    orders: -0.7 to 0.47 for the rate figure, but up to 0.87 for the conjugate's
    gravity figure of a sensor that stays near level (a rotation and its inverse tilt
    alike). Hence: a figure that disagrees while the same figure of another order
    (``x, y, z, w``, or the conjugate earth -> sensor) agrees is an error naming that
    order, whatever the other figure says. A figure below :data:`FOREIGN` = 0.5 (60
    deg) with no alternative explaining it and no figure agreeing is a warning (the
    frames of the quaternions and the raw signals differ, or a z-down earth frame);
    fast motion alone lowers the gravity figure but not that far. Without a gyroscope,
    a conjugate of a near-level sensor can go unnoticed. Each comparison needs
    :data:`MIN_EVIDENCE` = 20 samples (pairs), else it is not made.
    """
    out: list[Finding] = []
    for i in ("1", "2"):
        q = getattr(rec, f"quat{i}")
        if q is None:
            continue
        tests = []
        gyr, acc = getattr(rec, f"gyr{i}"), getattr(rec, f"acc{i}")
        if gyr is not None and rec.n > 1:
            def rate(qq: Array, g: Array = gyr, stored: Array = q, i: str = i) -> tuple[float, int]:
                return _stored_agreement(rec, i, _motion) if qq is stored else _rate_agreement(rec.t, qq, g)
            tests.append((f"gyr{i}", "implied angular rate against", rate))
        if acc is not None:
            tests.append((f"acc{i}", "gravity direction against", lambda qq, a=acc: _gravity_agreement(qq, a)))
        given = [(name, what, fn, fn(q)[0]) for name, what, fn in tests]
        bad = [g for g in given if np.isfinite(g[3]) and g[3] < DISAGREE]
        found = None
        for name, what, fn, s in bad:  # a figure that disagrees, explained by another order: an error
            for order, conv in _ORDERS.items():
                alt = fn(conv(q))[0]
                if np.isfinite(alt) and alt > AGREE:
                    found = Finding(
                        code="quat_order", field=f"quat{i}", figure=float(s), threshold=DISAGREE, severity="error",
                        message=f"quat{i}: {what} {name} agree to {s:.2f} as stored (w, x, y, z) but to {alt:.2f} "
                                f"read as {order} (weighted mean cosine; expected > {AGREE:g}): store quaternions "
                                f"scalar first, sensor -> earth")
                    break
            if found:
                break
        foreign = [g for g in bad if g[3] < FOREIGN]
        if found is None and foreign and not any(g[3] > AGREE for g in given):
            name, what, _, s = foreign[0]
            found = Finding(
                code="quat_frame", field=f"quat{i}", figure=float(s), threshold=FOREIGN, severity="warning",
                message=f"quat{i}: {what} {name} agree only to {s:.2f} (weighted mean cosine; expected > {AGREE:g}), "
                        f"and no other order or convention does better: are the quaternions of this sensor, in its "
                        f"frame, sensor -> earth with z up?")
        if found is not None:
            out.append(found)
    return out


# --- units -------------------------------------------------------------------------

#: Least correlation of the gravity-turning fit for its scale to be used (see gyroscope_unit_findings).
TILT_FIT = 0.8
#: Largest plausible gyroscope reading in rad/s: 2000 deg/s, the widest common MEMS range.
GYR_MAX = math.radians(2000.0)
#: Factor of disagreement in scale between a gyroscope and the rate of its orientations that is warned about.
SCALE_TOL = 2.0


def _rate_scale(t: Array, q: Array, gyr: Array,
                motion: tuple[Array, Array, Array, Array, Array] | None = None) -> tuple[float, int]:
    """Least-squares scale ``s`` of ``gyr ~ s * (rate implied by q)``, and the pairs used
    (``motion``: :func:`_pair_motion` of the same arguments, if computed already)."""
    rv, ang, g, _, dt = _pair_motion(t, q, gyr) if motion is None else motion
    num, den, used = _scale_sums(rv, ang, g, dt)
    if used < MIN_EVIDENCE:
        return math.nan, used
    return num / den, used


@numba.njit(cache=True)
def _scale_sums(rv, ang, g, dt):  # pragma: no cover - compiled
    """Over the pairs with ``1e-3 < ang < 1``: the sums of ``w . g`` and ``w . w`` with ``w = rv / dt``, and
    the number of those pairs (:func:`_rate_scale`)."""
    num = 0.0
    den = 0.0
    used = 0
    for i in range(ang.size):
        if not (ang[i] > 1e-3 and ang[i] < 1.0):
            continue
        w0, w1, w2 = rv[i, 0] / dt[i], rv[i, 1] / dt[i], rv[i, 2] / dt[i]
        num += w0 * g[i, 0] + w1 * g[i, 1] + w2 * g[i, 2]
        den += w0 * w0 + w1 * w1 + w2 * w2
        used += 1
    return num, den, used


def _tilt_scale(t: Array, acc: Array, gyr: Array) -> tuple[float, float, float]:
    """Scale ``s`` of ``gyr`` fitted to the turning of gravity in the sensor frame, evidence (rad), fit correlation.

    Gravity fixed in the earth frame turns in the sensor frame as ``d(a/|a|)/dt = -w x a/|a|``;
    ``s`` minimises ``|d(a/|a|) + s (g x a/|a|) dt|^2`` over sample pairs whose specific force is within
    10 % of its median norm (little linear acceleration). The sums in two compiled passes
    (:func:`_tilt_pairs`, :func:`_tilt_sums`).
    """
    k = np.ascontiguousarray(_pairs(t.size))
    acc, gyr = np.ascontiguousarray(acc, dtype=float), np.ascontiguousarray(gyr, dtype=float)
    sel, n0 = _tilt_pairs(acc, gyr, k)
    if n0.size < MIN_EVIDENCE:
        return math.nan, 0.0, 0.0
    used, mm, dd, dm, evidence = _tilt_sums(np.ascontiguousarray(t, dtype=float), acc, gyr, sel, median(n0))
    if used < MIN_EVIDENCE or mm == 0.0:
        return math.nan, 0.0, 0.0
    s = -dm / mm
    fit = -dm / math.sqrt(mm * dd) if dd > 0 else 0.0  # correlation of the fit
    return s, evidence, fit  # evidence: the total turning of gravity seen, rad


@numba.njit(cache=True)
def _tilt_pairs(acc, gyr, k):  # pragma: no cover - compiled
    """Of :func:`_tilt_scale`: the pairs ``k, k + 1`` finite in ``acc`` and ``gyr`` (their ``k``) and ``|acc_k|``."""
    sel = np.empty(k.size, dtype=np.intp)
    n0 = np.empty(k.size)
    m = 0
    for i in range(k.size):
        a, b = k[i], k[i] + 1
        if not (np.isfinite(acc[a, 0]) and np.isfinite(acc[b, 0]) and np.isfinite(gyr[a, 0] + gyr[b, 0])):
            continue
        sel[m] = a
        n0[m] = math.sqrt(acc[a, 0] * acc[a, 0] + acc[a, 1] * acc[a, 1] + acc[a, 2] * acc[a, 2])
        m += 1
    return sel[:m], n0[:m]


@numba.njit(cache=True)
def _tilt_sums(t, acc, gyr, sel, med):  # pragma: no cover - compiled
    """Of :func:`_tilt_scale`, over the pairs ``sel`` whose norms are within 10 % of ``med``: their count, the sums
    ``m.m``, ``d.d``, ``d.m`` and ``|d|`` of ``d = u1 - u0``, ``m = (g x (u0 + u1) / 2) dt`` (``u`` the unit specific
    forces, ``g`` the pair's mean rate)."""
    used = 0
    mm = dd = dm = ev = 0.0
    for i in range(sel.size):
        a, b = sel[i], sel[i] + 1
        n0 = math.sqrt(acc[a, 0] * acc[a, 0] + acc[a, 1] * acc[a, 1] + acc[a, 2] * acc[a, 2])
        n1 = math.sqrt(acc[b, 0] * acc[b, 0] + acc[b, 1] * acc[b, 1] + acc[b, 2] * acc[b, 2])
        if not (abs(n0 - med) < 0.1 * med and abs(n1 - med) < 0.1 * med and n0 > 0):
            continue
        used += 1
        dt = t[b] - t[a]
        u0, u1, u2 = acc[a, 0] / n0, acc[a, 1] / n0, acc[a, 2] / n0
        v0, v1, v2 = acc[b, 0] / n1, acc[b, 1] / n1, acc[b, 2] / n1
        g0, g1, g2 = 0.5 * (gyr[a, 0] + gyr[b, 0]), 0.5 * (gyr[a, 1] + gyr[b, 1]), 0.5 * (gyr[a, 2] + gyr[b, 2])
        c0, c1, c2 = 0.5 * (u0 + v0), 0.5 * (u1 + v1), 0.5 * (u2 + v2)
        m0, m1, m2 = (g1 * c2 - g2 * c1) * dt, (g2 * c0 - g0 * c2) * dt, (g0 * c1 - g1 * c0) * dt
        d0, d1, d2 = v0 - u0, v1 - u1, v2 - u2
        mm += m0 * m0 + m1 * m1 + m2 * m2
        dd += d0 * d0 + d1 * d1 + d2 * d2
        dm += d0 * m0 + d1 * m1 + d2 * m2
        ev += math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return used, mm, dd, dm, ev


def _stored_motion(rec: Recording, i: str, cache: dict | None) -> tuple[Array, Array, Array, Array, Array]:
    """:func:`_pair_motion` of sensor ``i``'s stored quaternions and gyroscope, computed once per ``cache``."""
    if cache is None:
        return _pair_motion(rec.t, getattr(rec, f"quat{i}"), getattr(rec, f"gyr{i}"))
    if i not in cache:
        cache[i] = _pair_motion(rec.t, getattr(rec, f"quat{i}"), getattr(rec, f"gyr{i}"))
    return cache[i]


def _stored_agreement(rec: Recording, i: str, cache: dict | None) -> tuple[float, int]:
    """:func:`_rate_agreement` of sensor ``i``'s stored quaternions and gyroscope, computed once per ``cache``."""
    if cache is None:
        return _rate_agreement(rec.t, getattr(rec, f"quat{i}"), getattr(rec, f"gyr{i}"))
    key = ("agreement", i)
    if key not in cache:
        cache[key] = _rate_agreement(rec.t, getattr(rec, f"quat{i}"), getattr(rec, f"gyr{i}"),
                                     _stored_motion(rec, i, cache))
    return cache[key]


def gyroscope_unit_findings(rec: Recording, *, _motion: dict | None = None) -> list[Finding]:
    """A gyroscope in deg/s (expected rad/s), by its scale against independent evidence.

    In order of preference, for each sensor with ``gyr``:

    1. with ``quat`` of the same sensor (in the stored order, if that agrees with the
       gyroscope): the least-squares scale ``s`` of the gyroscope against the rate
       implied by consecutive orientations. ``s`` near 180/pi = 57.3 (nearer it than to 1
       on a log scale) is deg/s: an error. Other ``s`` off 1 by more than a factor
       :data:`SCALE_TOL` = 2: a warning (units or time base of the two disagree).
    2. else with ``acc``: the scale fitted to the turning of gravity in the sensor
       frame (``d(a/|a|)/dt = -w x a/|a|``) over samples without much linear
       acceleration, if gravity turned by at least 1 rad in total; near pi/180 is deg/s.
       Linear acceleration spoils this fit: it is used only where it explains the
       turning well (correlation at least :data:`TILT_FIT` = 0.8; measured 0.94-0.98 at
       finger scale, 0.16-0.59 at knee scale, 0.0-0.2 for BROAD's hand-held IMU), and
       even then only to tell deg/s from rad/s (a factor 57), never to warn of another
       scale.
    3. else: readings above :data:`GYR_MAX` (2000 deg/s in rad/s, the widest common
       MEMS range, ten times the fastest human segment rotation) cannot be rad/s.
    """
    out: list[Finding] = []
    deg = 180.0 / math.pi
    _motion = {} if _motion is None else _motion
    for i in ("1", "2"):
        gyr = getattr(rec, f"gyr{i}")
        if gyr is None or rec.n < 2:
            continue
        q, acc = getattr(rec, f"quat{i}"), getattr(rec, f"acc{i}")
        s, basis = math.nan, ""
        if q is not None and not (_stored_agreement(rec, i, _motion)[0] < DISAGREE):
            s, _ = _rate_scale(rec.t, q, gyr, _stored_motion(rec, i, _motion))
            basis = f"the angular rate of quat{i}"
        coarse = False
        if not np.isfinite(s) and acc is not None:
            s, evidence, fit = _tilt_scale(rec.t, acc, gyr)
            s = s if evidence >= 1.0 and fit >= TILT_FIT else math.nan
            s = 1.0 / s if np.isfinite(s) and s > 0 else math.nan  # as a ratio gyroscope / true rate
            basis, coarse = f"the turning of gravity in acc{i}", True
        if np.isfinite(s) and s > 0:
            if abs(math.log(s / deg)) < abs(math.log(s)):
                out.append(Finding(
                    code="gyr_unit", field=f"gyr{i}", figure=s, threshold=math.sqrt(deg), severity="error",
                    message=f"gyr{i}: reads {s:.3g} times {basis} (expected 1 for rad/s; 57.3 is deg/s): "
                            f"convert to rad/s (multiply by pi/180)"))
            elif abs(math.log(s)) > math.log(SCALE_TOL) and not coarse:
                out.append(Finding(
                    code="gyr_scale", field=f"gyr{i}", figure=s, threshold=SCALE_TOL, severity="warning",
                    message=f"gyr{i}: reads {s:.3g} times {basis} (expected 1 for rad/s, warned beyond a factor "
                            f"{SCALE_TOL:g}): check the gyroscope unit and the time stamps"))
            continue
        peak = float(np.nanmax(np.abs(gyr))) if np.isfinite(gyr).any() else 0.0
        if peak > GYR_MAX:
            out.append(Finding(
                code="gyr_unit", field=f"gyr{i}", figure=peak, threshold=GYR_MAX, severity="error",
                message=f"gyr{i}: peak reading {peak:.4g} exceeds {GYR_MAX:.1f} rad/s (2000 deg/s, the widest "
                        f"gyroscope range): deg/s? convert to rad/s (multiply by pi/180)"))
    return out


def _median_norm(x: Array | None) -> float:
    """Median row norm of ``x`` (N, 3) over at most MAX_SAMPLES finite rows; NaN if absent or < MIN_EVIDENCE rows."""
    if x is None:
        return math.nan
    a = x[_spread(x.shape[0])]
    a = a[np.isfinite(a).all(axis=1)]
    return median(np.linalg.norm(a, axis=1)) if a.shape[0] >= MIN_EVIDENCE else math.nan


#: Accepted band of the median specific-force norm in m/s^2: half to twice gravity.
ACC_BAND = (0.5 * G, 2.0 * G)


def accelerometer_unit_findings(rec: Recording) -> list[Finding]:
    """An accelerometer in g or mg (expected m/s^2), by the median norm.

    On Earth a body in everyday motion measures a specific force whose median norm
    is gravity, 9.81 m/s^2: linear accelerations average out and free fall is rare,
    so the median stays within :data:`ACC_BAND` = 0.5 g - 2 g. A median norm in
    0.5 - 2 is g (error: multiply by 9.80665), in 500 - 2000 is mg (error); elsewhere
    a warning (an unknown unit or an uncalibrated sensor). Needs 20 finite samples.
    """
    out: list[Finding] = []
    lo, hi = ACC_BAND
    for i in ("1", "2"):
        med = _median_norm(getattr(rec, f"acc{i}"))
        if not np.isfinite(med) or lo <= med <= hi:
            continue
        for unit, f in (("g", G), ("mg", G / 1000.0)):
            if lo <= med * f <= hi:
                out.append(Finding(
                    code="acc_unit", field=f"acc{i}", figure=med, threshold=lo, severity="error",
                    message=f"acc{i}: median norm {med:.4g} (expected about {G:.2f} m/s^2, {lo:.1f}-{hi:.1f}); "
                            f"it is in {unit}: multiply by {f:g}"))
                break
        else:
            out.append(Finding(
                code="acc_unit", field=f"acc{i}", figure=med, threshold=lo if med < lo else hi, severity="warning",
                message=f"acc{i}: median norm {med:.4g} is outside {lo:.1f}-{hi:.1f} m/s^2 (gravity {G:.2f}) and "
                        f"matches neither g nor mg: check the unit and the calibration"))
    return out


#: Bands of the Earth's field magnitude (22-67 uT at the surface) in common units, widened by a factor 2 for
#: indoor disturbance: name -> (low, high).
MAG_UNITS = {"uT": (10.0, 130.0), "G": (0.1, 1.3), "mG": (100.0, 1300.0), "nT": (1e4, 1.3e5)}
#: Largest accepted ratio of the two magnetometers' median norms (both sense one field at one place).
MAG_RATIO = 3.0


def magnetometer_unit_findings(rec: Recording) -> list[Finding]:
    """Magnetometer units: any unit is accepted, but the norm must be one of the Earth's field.

    The Earth's field at the surface is 22-67 uT (0.22-0.67 G). A median norm
    inside none of :data:`MAG_UNITS` (each widened by 2 for indoor disturbance) is a
    warning, as is a ratio of the two sensors' median norms above :data:`MAG_RATIO`
    = 3: two sensors a few centimetres apart sense one field, so their norms differ
    by the local disturbance at most; a factor 3 is a different unit (10 for mG and
    uT, 100 for uT and G) or an uncalibrated sensor. Vector-based fusion uses only the
    field's direction, so these are warnings, not errors.
    """
    out: list[Finding] = []
    med = {}
    for i in ("1", "2"):
        m = _median_norm(getattr(rec, f"mag{i}"))
        if not np.isfinite(m):
            continue
        med[i] = m
        if not any(lo <= med[i] <= hi for lo, hi in MAG_UNITS.values()):
            bands = ", ".join(f"{lo:g}-{hi:g} {u}" for u, (lo, hi) in MAG_UNITS.items())
            out.append(Finding(
                code="mag_unit", field=f"mag{i}", figure=med[i], threshold=math.nan, severity="warning",
                message=f"mag{i}: median norm {med[i]:.4g} matches no unit of the Earth's field ({bands}): "
                        f"check the unit and the calibration"))
    if len(med) == 2 and min(med.values()) > 0:
        r = max(med.values()) / min(med.values())
        if r > MAG_RATIO:
            out.append(Finding(
                code="mag_ratio", field="mag2", figure=r, threshold=MAG_RATIO, severity="warning",
                message=f"mag1, mag2: median norms {med['1']:.4g} and {med['2']:.4g} differ by a factor {r:.3g} "
                        f"(expected below {MAG_RATIO:g} for one field): different units or calibrations?"))
    return out


# --- repeated data ---------------------------------------------------------------

#: Fraction of samples identical in both sensors above which one sensor's data is a copy of the other's.
REPEATED_MAX = 0.5


@numba.njit(cache=True)
def _repeated_rows(a, b, k):  # pragma: no cover - compiled
    """Over the rows ``k`` finite in both ``a`` and ``b`` (N, c): their number, the number of them equal in
    every column, and whether those equal rows vary (any entry differs from the first equal row's)."""
    n_ok = 0
    n_same = 0
    first = -1
    varies = False
    for i in range(k.size):
        r = k[i]
        if not (math.isfinite(a[r, 0]) and math.isfinite(b[r, 0])):
            continue  # rows are all finite or all NaN (a Recording's rule)
        n_ok += 1
        same = True
        for c in range(a.shape[1]):
            if a[r, c] != b[r, c]:
                same = False
                break
        if not same:
            continue
        n_same += 1
        if first < 0:
            first = r
        elif not varies:
            for c in range(a.shape[1]):
                if a[r, c] != a[first, c]:
                    varies = True
                    break
    return n_ok, n_same, varies


def repeated_sensor_findings(rec: Recording) -> list[Finding]:
    """One sensor's data repeated in the other (a copy-and-paste export error).

    Two physical sensors never deliver identical samples: each has its own noise
    (about 0.005 rad/s and 0.02 m/s^2 RMS), so even at rest equal rows are rare
    coincidences of quantisation. A field whose finite rows are bit-identical in
    both sensors in more than :data:`REPEATED_MAX` = 50 % of the samples, with a
    signal that varies, is a copy: an error for the raw signals (the joint would
    seem rigid and any result meaningless), a warning for quaternions (identical
    orientations also come from a simulation of a locked joint).
    """
    out: list[Finding] = []
    for f in ("gyr", "acc", "mag", "quat"):
        a, b = getattr(rec, f"{f}1"), getattr(rec, f"{f}2")
        if a is None or b is None:
            continue
        n_ok, n_same, varies = _repeated_rows(np.ascontiguousarray(a), np.ascontiguousarray(b), _spread(rec.n))
        if n_ok < 2:
            continue
        frac = float(n_same) / n_ok
        if frac > REPEATED_MAX and varies:  # ... and the signal varies
            out.append(Finding(
                code="repeated", field=f"{f}2", figure=frac, threshold=REPEATED_MAX,
                severity="warning" if f == "quat" else "error",
                message=f"{f}2: identical to {f}1 in {100 * frac:.0f} % of the samples (two sensors never agree "
                        f"exactly; expected below {100 * REPEATED_MAX:g} %): one sensor's data repeated in the other"))
    return out


def too_short(rec: Recording, seconds: float, what: str, *, severity: str = "warning") -> list[Finding]:
    """A finding if ``rec`` lasts less than ``seconds`` (s), the duration ``what`` needs (e.g. an estimator window).

    ``what`` completes "shorter than ...", e.g. ``"the 1 s window (lag) of FixedLagSmoother"``.
    """
    duration = float(rec.t[-1] - rec.t[0])
    if duration >= seconds:
        return []
    return [Finding(code="too_short", field="t", figure=duration, threshold=float(seconds), severity=severity,
                    message=f"t: the recording lasts {duration:.4g} s ({rec.n} samples), shorter than {what}")]


# --- all of them -------------------------------------------------------------------

def check_plausibility(rec: Recording, *, emit: bool = True) -> list[Finding]:
    """Run every detector on ``rec``; with ``emit``, :func:`report` the findings.

    Returns the findings (errors first). With ``emit`` (default), an error raises
    :class:`ImplausibleInputError` and warnings go through :func:`warnings.warn`
    as :class:`ImplausibleInputWarning`.
    """
    if not isinstance(rec, Recording):
        raise InputError(f"check_plausibility: expected an imujoint.Recording, got {type(rec).__name__}")
    findings = [*time_findings(rec.t)]
    if not any(f.code == "t_unit" and f.severity == "error" for f in findings):
        motion: dict = {}  # the pair rotations of each sensor, shared by the two detectors
        findings += quaternion_order_findings(rec, _motion=motion)
        findings += gyroscope_unit_findings(rec, _motion=motion)
    findings += accelerometer_unit_findings(rec)
    findings += magnetometer_unit_findings(rec)
    findings += repeated_sensor_findings(rec)
    findings.sort(key=lambda f: f.severity != "error")
    if emit:
        report(findings)
    return findings


def report(findings: Iterable[Finding], *, stacklevel: int = 3) -> None:
    """Raise :class:`ImplausibleInputError` with the first error (others appended); warn for the rest."""
    fs: Sequence[Finding] = list(findings)
    errors = [f for f in fs if f.severity == "error"]
    if errors:
        more = f" (and {len(errors) - 1} more: {'; '.join(f.message for f in errors[1:])})" if len(errors) > 1 else ""
        raise ImplausibleInputError(errors[0].message + more)
    for f in fs:
        warnings.warn(f.message, ImplausibleInputWarning, stacklevel=stacklevel)


# --- observability -------------------------------------------------------------------

#: Joint-axis inclination from vertical (deg) below which it carries no heading information.
VERTICAL_DEG = 5.0
#: Largest rotation (deg) of a sensor from its first orientation below which it has not moved.
STILL_DEG = 2.0
#: Gyroscope rate (rad/s) below which a sensor without orientations counts as still (99th percentile).
STILL_RATE = 0.05


@numba.njit(cache=True)
def _pose_rows(q1, q2, k, j1, j2, axes, dq, r):  # pragma: no cover - compiled
    """Over the samples ``k`` where both orientations are finite (in order): of each sensor's rotation from its
    first such sample, ``q_first^-1 q``, the norm of the vector part and ``|w|`` into ``dq[0]``, ``dq[1]`` (the
    arguments of :func:`imujoint.quat.angle`'s ``arctan2``), and (``axes``) the rating
    ``min(|(q1 j1)_xy|, |(q2 j2)_xy|)`` into ``r``. Returns their number."""
    m = 0
    f1 = f2 = -1
    for i in range(k.size):
        c = k[i]
        if not (math.isfinite(q1[c, 0]) and math.isfinite(q2[c, 0])):
            continue  # rows are all finite or all NaN (a Recording's rule)
        if f1 < 0:
            f1, f2 = c, c
        for s, q, f in ((0, q1, f1), (1, q2, f2)):
            w, x, y, z = qmul(q[f, 0], -q[f, 1], -q[f, 2], -q[f, 3], q[c, 0], q[c, 1], q[c, 2], q[c, 3])
            dq[s, m, 0] = math.sqrt(x * x + y * y + z * z)  # as np.linalg.norm of the vector part, bitwise
            dq[s, m, 1] = abs(w)
        if axes:
            a0, a1, _ = rotate(q1[c, 0], q1[c, 1], q1[c, 2], q1[c, 3], j1[0], j1[1], j1[2])
            b0, b1, _ = rotate(q2[c, 0], q2[c, 1], q2[c, 2], q2[c, 3], j2[0], j2[1], j2[2])
            r[m] = min(math.hypot(a0, a1), math.hypot(b0, b1))
        m += 1
    return m


def observability(rec: Recording) -> dict[str, object]:
    """What the recording can determine: the heading offset (joint axis off vertical) and any motion at all.

    - Heading: the hinge constraint fixes the heading offset through the horizontal
      projection of the joint axis (eq. 14's rating ``r = min(|j1 E1 xy|, |j2 E2 xy|)``,
      the sine of the axis inclination). Where ``r < sin(VERTICAL_DEG)`` = sin 5 deg =
      0.087, a tilt error of 1 deg in the orientations becomes a heading error of more
      than 11 deg: no usable information. If that holds for every sample, the heading
      offset (and so the hinge angle) is unobservable.
    - Motion: neither sensor turning more than :data:`STILL_DEG` = 2 deg from its first
      orientation (above the drift of a resting fusion, below any deliberate movement)
      is no motion: the offset rests on one pose and the joint axes can be neither
      checked nor identified. Without orientations: the 99th percentile of the
      gyroscope norm below :data:`STILL_RATE` = 0.05 rad/s (noise and bias stay under
      0.02 rad/s); the inclination then comes from the accelerometer (up in the sensor
      frame).

    Orientations come from ``quat1/quat2`` where present; at most :data:`MAX_SAMPLES`
    evenly spread samples are used.

    Returns
    -------
    dict
        ``rating`` (fraction of samples whose axis inclination exceeds 5 deg, in [0, 1];
        NaN without the fields), ``heading_rating_max``, ``heading_observable`` (bool),
        ``motion_deg`` (largest rotation from the first orientation, deg) or
        ``motion_rate`` (rad/s, without orientations), ``moving`` (bool), ``warnings``
        (list of messages, empty when both are fine).
    """
    k = _spread(rec.n)
    thr = math.sin(math.radians(VERTICAL_DEG))
    out: dict[str, object] = {"rating": math.nan, "heading_rating_max": math.nan, "heading_observable": None,
                              "moving": None, "warnings": []}
    msgs: list[str] = []
    r = None
    if rec.quat1 is not None and rec.quat2 is not None:
        axes = rec.axis1 is not None and rec.axis2 is not None
        dq, rr = np.empty((2, k.size, 2)), np.empty(k.size)
        m = _pose_rows(np.ascontiguousarray(rec.quat1), np.ascontiguousarray(rec.quat2), k,
                       rec.axis1 if axes else np.zeros(3), rec.axis2 if axes else np.zeros(3), axes, dq, rr)
        if m:
            if axes:
                r = rr[:m]
            norm, w = np.ascontiguousarray(dq[:, :m, 0]), np.ascontiguousarray(dq[:, :m, 1])
            motion = float(np.max(2.0 * np.arctan2(norm, w)))  # imujoint.quat.angle, on contiguous arrays as there
            out["motion_deg"] = math.degrees(motion)
            out["moving"] = bool(math.degrees(motion) >= STILL_DEG)
            if not out["moving"]:
                msgs.append(f"no motion: neither sensor turns more than {math.degrees(motion):.2g} deg (still below "
                            f"{STILL_DEG:g} deg); the heading offset rests on one pose and the joint axes cannot be "
                            f"checked or identified")
    elif rec.gyr1 is not None and rec.gyr2 is not None:
        g1, g2 = rec.gyr1[k], rec.gyr2[k]
        ok = _finite_rows(g1, g2)
        if ok.any():
            rate = float(np.percentile(np.maximum(np.linalg.norm(g1[ok], axis=1), np.linalg.norm(g2[ok], axis=1)),
                                       99))
            out["motion_rate"] = rate
            out["moving"] = bool(rate >= STILL_RATE)
            if not out["moving"]:
                msgs.append(f"no motion: the gyroscopes stay below {rate:.2g} rad/s (99th percentile; still below "
                            f"{STILL_RATE:g}); the joint axes cannot be checked or identified")
        if rec.acc1 is not None and rec.acc2 is not None and rec.axis1 is not None and rec.axis2 is not None:
            a1, a2 = rec.acc1[k], rec.acc2[k]
            n1, n2 = np.linalg.norm(a1, axis=1), np.linalg.norm(a2, axis=1)
            ok = _finite_rows(a1, a2) & (n1 > 0) & (n2 > 0)
            if ok.any():
                c1 = np.abs(a1[ok] @ rec.axis1) / n1[ok]
                c2 = np.abs(a2[ok] @ rec.axis2) / n2[ok]
                r = np.sqrt(np.clip(1.0 - np.maximum(c1, c2) ** 2, 0.0, 1.0))
    if r is not None and r.size:
        rmax = float(np.max(r))
        out["rating"] = float(np.mean(r >= thr))
        out["heading_rating_max"] = rmax
        out["heading_observable"] = bool(rmax >= thr)
        if not out["heading_observable"]:
            msgs.append(f"heading offset unobservable: the joint axis stays within "
                        f"{math.degrees(math.asin(min(rmax, 1.0))):.2g} deg of vertical for the whole recording "
                        f"(unobservable below {VERTICAL_DEG:g} deg); the joint angle rests on the orientations' own "
                        f"headings and is not corrected")
    out["warnings"] = msgs
    return out
