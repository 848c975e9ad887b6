"""Hypothesis strategies for valid and invalid Recordings, and the properties every estimator must keep.

Used by ``tests/test_fuzz.py`` (a short profile in CI) and ``scripts/fuzz.py`` (the long
run, 10,000 examples per property, results in docs/reliability.md). Hypothesis draws the
structure of a recording (length, rate, motion, dropout pattern, units, which fields,
axes); the arrays follow from a drawn seed through ``numpy.random.default_rng``, so every
example is reproducible and shrinks on its structure.

Properties
----------
- ``recording_errors``: constructing a Recording from corrupted input raises
  :class:`imujoint.InputError` (never another type), with a one-line message.
- ``estimator_properties`` (per estimator): only documented errors (``InputError``,
  including :class:`~imujoint.plausibility.ImplausibleInputError`); for input that is
  accepted: no NaN angle, heading offset or orientation outside dropout samples (the
  angle is finite wherever both orientations are), finite ``delta_std`` where given,
  and the same numbers bit for bit from a second run (determinism).
"""

from __future__ import annotations

import collections
import math
import warnings
from typing import Any

import numpy as np
from hypothesis import strategies as st

from imujoint import InputError, Recording, Truth
from imujoint import quat as Q
from imujoint.plausibility import ImplausibleInputError

__all__ = ["recordings", "corrupted", "recording_errors", "estimator_properties", "vertical_axis", "OUTCOMES"]

#: Outcome counts per property (filled as examples run; ``scripts/fuzz.py`` reports them).
OUTCOMES: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)

RATES = (0.5, 1.0, 5.0, 50.0, 100.0, 400.0, 1000.0, 2e4, 1e5, 1e6)
MOTIONS = ("hinge", "hinge", "hinge", "static", "vertical", "unrelated", "spin", "sign_flips", "huge_rate")
DROPOUTS = ("none", "none", "random", "block", "leading", "trailing", "all", "alternate", "per_field")


def vertical_axis(n: int = 300) -> Recording:
    """A hinge whose axis is the earth's z throughout (both sensors turn about it): heading unobservable.

    100 Hz; joint angle ``0.8 sin(2 t)``, heading offset 0.5 rad, both sensors yawing at 0.3 rad/s;
    gyroscopes and accelerometers consistent with that.
    """
    t = np.arange(n) * 0.01
    alpha = 0.8 * np.sin(2 * t)
    yaw = 0.3 * t
    q1 = Q.from_axis_angle([0.0, 0.0, 1.0], yaw)
    q2 = Q.mul(Q.rot_z(np.full(n, 0.5)), Q.from_axis_angle([0.0, 0.0, 1.0], yaw + alpha))
    w2 = np.c_[np.zeros((n, 2)), 0.3 + np.gradient(alpha, t)]
    acc = np.tile([0.0, 0.0, 9.81], (n, 1))
    return Recording(t=t, quat1=q1, quat2=q2, gyr1=np.tile([0.0, 0.0, 0.3], (n, 1)), gyr2=w2, acc1=acc,
                     acc2=acc + 0.01, axis1=[0, 0, 1], axis2=[0, 0, 1])


def _smooth_rates(rng: np.random.Generator, t: np.ndarray, amp: float) -> np.ndarray:
    """(N, 3) angular rate, rad/s: a sum of three random sinusoids per axis, amplitude ``amp``."""
    f = rng.uniform(0.1, 3.0, (3, 3))
    ph = rng.uniform(0, 2 * np.pi, (3, 3))
    a = rng.normal(0, amp / 2, (3, 3))
    return np.stack([np.sum(a[i] * np.sin(2 * np.pi * f[i] * t[:, None] + ph[i]), axis=1) for i in range(3)], -1)


def _integrate(q0: np.ndarray, t: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Orientations from ``q0`` (4,) under body rates ``w`` (N, 3) rad/s (sensor -> earth)."""
    q = np.empty((t.size, 4))
    q[0] = q0
    dt = np.diff(t)
    for k in range(1, t.size):
        q[k] = Q.mul(q[k - 1], Q.from_rotvec(w[k - 1] * dt[k - 1]))
    return Q.normalize(q)


def _body_rates(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The gyroscope an ideal sensor would give for orientations ``q``: rotvec(q_k^-1 q_k+1) / dt."""
    if t.size < 2:
        return np.zeros((t.size, 3))
    rv = Q.to_rotvec(Q.mul(Q.conj(q[:-1]), q[1:])) / np.diff(t)[:, None]
    return np.vstack([rv, rv[-1:]])


@st.composite
def recordings(draw: st.DrawFn) -> dict[str, Any]:
    """Keyword arguments of a Recording: valid structure, physically anything from ordinary to degenerate."""
    n = draw(st.integers(1, 120))
    rate = draw(st.sampled_from(RATES) | st.floats(1.0, 2000.0))
    motion = draw(st.sampled_from(MOTIONS))
    if motion == "huge_rate":
        rate = 1e7
    dropout = draw(st.sampled_from(DROPOUTS))
    jitter = draw(st.sampled_from((0.0, 0.0, 0.0, 0.01, 0.3)))
    often = st.sampled_from((True,) * 9 + (False,))  # a missing field now and then: the estimator must say so
    fields = draw(st.fixed_dictionaries({"quat": often, "gyr": st.sampled_from((True, True, False)),
                                         "acc": st.booleans(), "mag": st.booleans(), "axes": often}))
    axis_kind = draw(st.sampled_from(("y", "y", "random", "z", "tiny", "opposite")))
    gyr_unit = draw(st.sampled_from((1.0, 1.0, 1.0, 180 / math.pi, 1e-6, 1e9)))
    acc_unit = draw(st.sampled_from((1.0, 1.0, 1.0, 1 / 9.80665, 1e6)))
    mag_unit = draw(st.sampled_from((50.0, 0.5, 5e4, 1e-12, 1e12)))
    noise = draw(st.sampled_from((0.0, 0.01, 1.0)))
    seed = draw(st.integers(0, 2**32 - 1))
    truth = draw(st.booleans())
    rng = np.random.default_rng(seed)

    dt = 1.0 / rate
    steps = dt * (1.0 + jitter * rng.uniform(-1, 1, max(n - 1, 0)))
    t = rng.uniform(-100, 100) + np.concatenate([[0.0], np.cumsum(steps)])
    t = t[np.concatenate([[True], np.diff(t) > 0])] if t.size > 1 else t
    n = t.size
    j = {"y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0]), "random": rng.normal(size=3),
         "tiny": 1e-7 * rng.normal(size=3), "opposite": np.array([0.0, -1.0, 0.0])}[axis_kind]
    ju = j / np.linalg.norm(j) if np.linalg.norm(j) > 0 else np.array([0.0, 1.0, 0.0])
    alpha = rng.uniform(0.2, 1.5) * np.sin(2 * np.pi * rng.uniform(0.1, 2.0) * (t - t[0]))
    delta = rng.uniform(-np.pi, np.pi)
    if motion in ("hinge", "sign_flips", "huge_rate", "spin"):
        amp = {"spin": 200.0}.get(motion, rng.uniform(0.1, 5.0))
        q1 = _integrate(Q.random((), rng), t, _smooth_rates(rng, t - t[0], amp))
        q2 = Q.mul(Q.rot_z(np.full(n, delta)), Q.mul(q1, Q.from_axis_angle(ju, alpha)))
    elif motion == "static":
        q1 = np.tile(Q.random((), rng), (n, 1))
        q2 = Q.mul(Q.rot_z(np.full(n, delta)), q1)
    elif motion == "vertical":
        up = Q.from_two_vectors(ju, np.array([0.0, 0.0, 1.0]))
        yaw = rng.uniform(-1, 1) * (t - t[0])
        q1 = Q.mul(Q.rot_z(yaw), np.tile(up, (n, 1)))
        q2 = Q.mul(Q.rot_z(yaw + alpha + delta), np.tile(up, (n, 1)))
    else:  # unrelated
        q1 = _integrate(Q.random((), rng), t, _smooth_rates(rng, t - t[0], 2.0))
        q2 = _integrate(Q.random((), rng), t, _smooth_rates(rng, t - t[0], 2.0))
    if motion == "sign_flips":  # the same rotations, the quaternion sign flipped on random rows
        s = np.where(rng.random(n) < 0.5, -1.0, 1.0)[:, None]
        q1, q2 = q1 * s, q2 * s[::-1]
    kw: dict[str, Any] = {"t": t}
    if fields["quat"]:
        kw["quat1"], kw["quat2"] = q1, q2
    for i, q in (("1", q1), ("2", q2)):
        if fields["gyr"]:
            kw[f"gyr{i}"] = gyr_unit * (_body_rates(t, q) + noise * 0.01 * rng.normal(size=(n, 3)))
        if fields["acc"]:
            kw[f"acc{i}"] = acc_unit * (Q.rotate(Q.conj(q), [0.0, 0.0, 9.81]) + noise * rng.normal(size=(n, 3)))
        if fields["mag"]:
            kw[f"mag{i}"] = mag_unit * (Q.rotate(Q.conj(q), [0.0, 0.4, -0.8]) + noise * 0.05 * rng.normal(size=(n, 3)))
    if fields["axes"]:
        kw["axis1"], kw["axis2"] = j, j
    if truth:
        kw["truth"] = Truth(angle=alpha, delta=np.full(n, delta))
    signals = [k for k in kw if k[:-1] in ("quat", "gyr", "acc", "mag")]

    def mask() -> np.ndarray:
        if dropout == "random" or dropout == "per_field":
            return rng.random(n) < rng.uniform(0.05, 0.6)
        if dropout == "block":
            m = np.zeros(n, dtype=bool)
            a = int(rng.integers(0, n))
            m[a:a + int(rng.integers(1, max(2, n // 2)))] = True
            return m
        if dropout == "leading":
            return np.arange(n) < int(rng.integers(1, max(2, n)))
        if dropout == "trailing":
            return np.arange(n) >= int(rng.integers(min(1, n - 1), n))
        if dropout == "all":
            return np.ones(n, dtype=bool)
        if dropout == "alternate":
            return np.arange(n) % 2 == 1
        return np.zeros(n, dtype=bool)

    common = mask()
    for k in signals:
        m = mask() if dropout == "per_field" else common
        a = np.array(kw[k], dtype=float)
        a[m] = np.nan
        kw[k] = a
    return kw


CORRUPTIONS = ("drop_column", "extra_row", "transpose", "flat", "partial_nan", "inf", "t_decreasing", "t_duplicate",
               "t_nan", "t_2d", "t_empty", "quat_norm", "axis_zero", "axis_shape", "axis_nan", "strings", "complex",
               "bool", "object", "datetime", "truth_shape", "truth_type", "meta_type", "ragged")


@st.composite
def corrupted(draw: st.DrawFn) -> tuple[str, dict[str, Any]]:
    """A corruption name and the keyword arguments of a Recording with that one thing wrong."""
    kw = draw(recordings())
    what = draw(st.sampled_from(CORRUPTIONS))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    sig = [k for k in kw if k[:-1] in ("quat", "gyr", "acc", "mag")]
    n = kw["t"].size
    if sig:
        f = sig[int(rng.integers(len(sig)))]
        a = np.array(kw[f])
        r = int(rng.integers(n))
        if what == "drop_column":
            kw[f] = a[:, :-1]
        elif what == "extra_row":
            kw[f] = np.vstack([a, a[:1]])
        elif what == "transpose":
            kw[f] = a.T
        elif what == "flat":
            kw[f] = a.ravel()
        elif what == "partial_nan":
            a[r] = 0.5
            a[r, int(rng.integers(a.shape[1]))] = np.nan
            kw[f] = a
        elif what == "inf":
            a[r, int(rng.integers(a.shape[1]))] = float(rng.choice([np.inf, -np.inf]))
            kw[f] = a
        elif what == "quat_norm" and f.startswith("quat"):
            a[r] = [1.5, 0.0, 0.0, 0.0]
            kw[f] = a
        elif what == "strings":
            kw[f] = a.astype(str)
        elif what == "complex":
            kw[f] = a.astype(complex)
        elif what == "bool":
            kw[f] = a > 0
        elif what == "object":
            kw[f] = a.astype(object)
        elif what == "ragged":
            kw[f] = [list(row) for row in a[:-1]] + [[1.0]]
    t = np.array(kw["t"])
    if what == "t_decreasing" and n > 1:
        r = int(rng.integers(1, n))
        t[r] = t[r - 1] - abs(rng.normal())
    elif what == "t_duplicate" and n > 1:
        r = int(rng.integers(1, n))
        t[r] = t[r - 1]
    elif what == "t_nan":
        t[int(rng.integers(n))] = np.nan
    elif what == "t_2d":
        t = t[:, None]
    elif what == "t_empty":
        t = t[:0]
    elif what == "datetime":
        t = np.datetime64("2020-01-01") + (t * 1e3).astype("timedelta64[ms]")
    kw["t"] = t
    if what == "axis_zero":
        kw["axis1"] = np.zeros(3)
    elif what == "axis_shape":
        kw["axis2"] = np.ones(4)
    elif what == "axis_nan":
        kw["axis1"] = np.array([np.nan, 1.0, 0.0])
    elif what == "truth_shape":
        kw["truth"] = Truth(angle=np.zeros(n + 1))
    elif what == "truth_type":
        kw["truth"] = {"angle": np.zeros(n)}
    elif what == "meta_type":
        kw["meta"] = ["not", "a", "dict"]
    return what, kw


def recording_errors(case: tuple[str, dict[str, Any]]) -> None:
    """Property: a corrupted Recording raises InputError with a one-line message (or is accepted)."""
    what, kw = case
    try:
        Recording(**kw)
    except InputError as e:
        assert "\n" not in str(e) and str(e), f"{what}: message {str(e)!r}"
        OUTCOMES["recording_errors"]["InputError"] += 1
        return
    OUTCOMES["recording_errors"]["accepted"] += 1  # the corruption did not apply (e.g. no signal field to spoil)


def _same(a: Any, b: Any) -> bool:
    if a is None or b is None:
        return a is b
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)


def estimator_properties(name: str, kw: dict[str, Any]) -> None:
    """Properties of estimator ``name`` (registry) on the Recording of ``kw``; see the module docstring."""
    from estimators.registry import make

    counts = OUTCOMES[name]
    try:
        rec = Recording(**kw)
    except InputError:
        counts["invalid recording"] += 1
        return
    results = []
    for _ in range(2):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                results.append(make(name).run(rec))
            except InputError as e:  # documented; anything else propagates and fails the property
                assert "\n" not in str(e)
                results.append(e)
    first, second = results
    if isinstance(first, Exception):
        assert type(second) is type(first) and str(second) == str(first), "not deterministic"
        counts[type(first).__name__] += 1
        if isinstance(first, ImplausibleInputError):  # the estimator itself, past the checks: no undocumented error
            from estimators.base import unchecked

            with warnings.catch_warnings(), unchecked():
                warnings.simplefilter("ignore")
                try:
                    make(name).run(rec)
                    counts["implausible, unchecked run: returned"] += 1
                except InputError:
                    counts["implausible, unchecked run: InputError"] += 1
        return
    est = first
    # the samples outside dropouts of the signals the estimator reads (declared ``inputs``; else the orientations)
    fields = getattr(make(name).inner, "inputs", ("quat1", "quat2"))
    ok = np.logical_and.reduce([np.isfinite(getattr(rec, f)).reshape(rec.n, -1).all(axis=1) for f in fields])
    ang = np.asarray(est.angle)
    assert ang.shape[0] == rec.n and est.delta.shape == (rec.n,)
    bad = ok & ~np.isfinite(ang.reshape(rec.n, -1)).all(axis=1)
    assert not bad.any(), f"NaN/inf angle at {int(bad.sum())} samples outside dropouts (first {np.flatnonzero(bad)[0]})"
    # delta is the offset against the recording's own orientations: a raw-signal recording has none to be against
    has_q = (np.isfinite(rec.quat1).all(axis=1) & np.isfinite(rec.quat2).all(axis=1)) if rec.quat1 is not None \
        and rec.quat2 is not None else np.zeros(rec.n, bool)
    fin_delta = np.isfinite(est.delta) | ~has_q
    bad = ok & ~(fin_delta & np.isfinite(est.quat2).all(axis=1) & np.isfinite(est.quat1).all(axis=1))
    assert not bad.any(), f"NaN/inf delta or quaternion at {int(bad.sum())} samples outside dropouts"
    if est.delta_std is not None:
        assert not (ok & ~np.isfinite(est.delta_std)).any(), "NaN/inf delta_std outside dropouts"
    for f in ("angle", "delta", "quat1", "quat2", "delta_std"):
        assert _same(getattr(est, f), getattr(second, f)), f"{f} differs between two runs"
    counts["finite estimate" if ok.any() else "all dropouts"] += 1
