"""Batch smoother of the whole relative orientation: heading offset, relative tilt, and the joint axes.

The heading smoother (:class:`~estimators.heading_smoother.HeadingSmoother`)
turns sensor 2 about the vertical only. What is left is the relative *tilt*
error of the two orientation estimates (about 1 deg on the rig recordings, from
the accelerometer corrections of each fusion), and it moves the hinge angle as
much as heading does (see docs/smoothers.md, "Why heading correction alone misses the rig targets").
The hinge constraint also sees that error: after the heading correction, the
joint axis in E1, ``jE1 = q1 j1``, and the corrected axis of sensor 2,
``jE2 = Rz(-delta) q2 j2``, still differ by the small relative rotation ``eps``
(rotation vector in E1) that would carry sensor 2 into the frame of sensor 1:
``exp(eps) jE2 = jE1``. This estimator

1. identifies the joint axes in both sensor frames from the data
   (:func:`hinge_axes`: the principal rotation axis of the relative orientation
   after a heading-smoother run with the given axes, ``axis_iterations`` rounds; the
   axes given in the recording are the starting point and define the angle's sign),
2. runs the heading smoother with those axes,
3. smooths ``eps(t)`` in one linear least-squares problem over the recording:
   the linearised hinge residual ``jE2 + eps x jE2 - jE1`` per sample (std
   ``sigma``) and a random walk of ``eps`` (densities ``tilt_q`` for the two
   horizontal components, ``heading_q`` for the vertical one), solved as a banded
   (block-tridiagonal) system in O(N); gtsam's elimination of the same Gaussian
   factor graph is the cross-check (``solver="gtsam"``),

and corrects sensor 2 by ``exp(eps) Rz(-delta)``. The hinge angle uses the
recording's axes, like every other estimator.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from imujoint import Estimate, Recording
from imujoint import quat as Q
from imujoint.angles import correct, joint_angle
from imujoint.checks import is_integer
from imujoint.plausibility import Finding, report
from imujoint.recording import InputError

from .base import check_params_field, checked_run, require_orientations
from .heading_smoother import HeadingSmoother

__all__ = ["RelativeSmootherParams", "RelativeSmoother", "hinge_axes", "smooth_relative_rotation"]

Array = NDArray[np.float64]

_SOLVERS = ("banded", "gtsam")


def _skew(v: Array) -> Array:
    s = np.zeros(v.shape[:-1] + (3, 3))
    s[..., 0, 1], s[..., 0, 2] = -v[..., 2], v[..., 1]
    s[..., 1, 0], s[..., 1, 2] = v[..., 2], -v[..., 0]
    s[..., 2, 0], s[..., 2, 1] = -v[..., 1], v[..., 0]
    return s


#: Least number of samples turned beyond ``min_rotation`` that the axis identification needs.
_AXIS_SAMPLES = 20


def hinge_axes(quat1: ArrayLike, quat2: ArrayLike, axis1: ArrayLike, axis2: ArrayLike,
               min_rotation: float = 0.3) -> tuple[Array, Array, int]:
    """Joint axes (3,), (3,) in the sensor frames from orientations in one common frame, and the samples used.

    For a hinge, ``q_rel = quat1^-1 quat2`` is a fixed mounting rotation ``R0`` times a
    rotation about the axis ``j2`` of sensor 2 by the joint angle. With ``q_m`` the
    chordal mean of ``q_rel`` (on the same one-parameter family), ``q_rel q_m^-1`` is a
    rotation about ``j1 = R0 j2`` alone: ``j1`` is the principal direction of those
    rotation vectors (samples turned by more than ``min_rotation`` rad from the mean),
    and ``j2 = q_rel^-1 j1`` averaged. ``axis1`` fixes the sign. Returns the given axes
    unchanged (and 0) if fewer than 20 samples turn that far.
    """
    q1, q2 = np.asarray(quat1, dtype=float), np.asarray(quat2, dtype=float)
    a1, a2 = np.asarray(axis1, dtype=float), np.asarray(axis2, dtype=float)
    ok = np.isfinite(q1).all(axis=1) & np.isfinite(q2).all(axis=1)
    qrel = Q.mul(Q.conj(q1[ok]), q2[ok])
    if qrel.shape[0] < _AXIS_SAMPLES:
        return a1 / np.linalg.norm(a1), a2 / np.linalg.norm(a2), 0
    w, v = np.linalg.eigh(qrel.T @ qrel)  # chordal mean: principal eigenvector of sum q q^T
    qm = v[:, -1]
    rv = Q.to_rotvec(Q.mul(qrel, Q.conj(qm)))  # rotations about j1 (sensor-1 frame) by the angle's deviation
    big = np.linalg.norm(rv, axis=1) > min_rotation
    if big.sum() < _AXIS_SAMPLES:
        return a1 / np.linalg.norm(a1), a2 / np.linalg.norm(a2), 0
    j1 = np.linalg.svd(rv[big], full_matrices=False)[2][0]
    j1 = j1 if j1 @ a1 >= 0 else -j1
    j2 = np.mean(Q.rotate(Q.conj(qrel), j1), axis=0)
    j2 /= np.linalg.norm(j2)
    return j1, j2, int(big.sum())


def _system(t: Array, jE1: Array, jE2: Array, sigma: float, tilt_q: float, heading_q: float,
            prior_std: float) -> tuple[Array, Array, Array, Array]:
    """Blocks of the linear problem: hinge rows (N, 3, 3) and targets (N, 3), drift whitening (N-1, 3), prior (3,)."""
    valid = np.isfinite(jE1).all(axis=1) & np.isfinite(jE2).all(axis=1)
    v = np.where(valid[:, None], jE2, 0.0)
    M = -_skew(v) / sigma  # eps x v = -[v]x eps; zero rows where there is no measurement
    y = np.where(valid[:, None], jE1 - v, 0.0) / sigma
    dt = np.diff(t)
    dens = np.array([tilt_q, tilt_q, heading_q])
    W = 1.0 / (dens[None, :] * np.sqrt(dt)[:, None])  # (N-1, 3) whitening of eps_{k+1} - eps_k
    return M, y, W, np.full(3, 1.0 / prior_std)


def smooth_relative_rotation(t: ArrayLike, jE1: ArrayLike, jE2: ArrayLike, *, sigma: float = 0.1,
                             tilt_q: float = 0.01, heading_q: float = 0.0003, prior_std: float = 0.1,
                             solver: str = "banded") -> Array:
    """The relative rotation ``eps`` (N, 3) rad (rotation vector in E1) with ``exp(eps) jE2 ~ jE1``.

    ``t`` (N,) s; ``jE1``, ``jE2`` (N, 3) the joint axis of each sensor in E1 (NaN rows:
    no measurement). Minimises ``sum |jE2 + eps x jE2 - jE1|^2 / sigma^2`` + the random
    walk of ``eps`` (``tilt_q`` for x, y, ``heading_q`` for z, rad/sqrt(s)) + a zero-mean
    prior of std ``prior_std`` rad on ``eps_0``. ``solver``: "banded" (scipy's banded
    Cholesky, O(N)) or "gtsam" (gtsam's sequential elimination of the same Gaussian
    factor graph; slow, the cross-check).
    """
    if solver not in _SOLVERS:
        raise ValueError(f'invalid solver "{solver}" (valid: {", ".join(_SOLVERS)})')
    tt = np.asarray(t, dtype=float)
    a, b = np.asarray(jE1, dtype=float), np.asarray(jE2, dtype=float)
    n = tt.size
    if a.shape != (n, 3) or b.shape != (n, 3):
        raise InputError(f"smooth_relative_rotation: expected jE1, jE2 of shape ({n}, 3), got {a.shape}, {b.shape}")
    M, y, W, P = _system(tt, a, b, sigma, tilt_q, heading_q, prior_std)
    if solver == "gtsam":
        return _solve_gtsam(M, y, W, P)
    # normal equations, block tridiagonal with 3x3 blocks: H = blkdiag(M^T M) + drift + prior
    D = np.einsum("kia,kib->kab", M, M)
    g = np.einsum("kia,ki->ka", M, y)
    w2 = W * W
    D[:-1] += np.einsum("ka,ab->kab", w2, np.eye(3))
    D[1:] += np.einsum("ka,ab->kab", w2, np.eye(3))
    D[0] += np.diag(P * P)
    # lower banded storage for solveh_banded: ab[u, j] = H[j + u, j], bandwidth 5 (3x3 blocks, tridiagonal)
    N3 = 3 * n
    ab = np.zeros((6, N3))
    for r in range(3):
        for c in range(r + 1):
            ab[r - c, np.arange(n) * 3 + c] = D[:, r, c]
    if n > 1:
        for c in range(3):  # off-diagonal blocks -diag(w2): H[3(k+1)+c, 3k+c]
            ab[3, np.arange(n - 1) * 3 + c] = -w2[:, c]
    x = scipy.linalg.solveh_banded(ab, g.reshape(-1), lower=True, check_finite=False)
    return x.reshape(n, 3)


def _solve_gtsam(M: Array, y: Array, W: Array, P: Array) -> Array:
    import gtsam

    n = M.shape[0]
    g = gtsam.GaussianFactorGraph()
    u3 = gtsam.noiseModel.Unit.Create(3)
    g.add(gtsam.JacobianFactor(0, np.diag(P), np.zeros(3), u3))
    for k in range(n):
        if np.any(M[k]):
            g.add(gtsam.JacobianFactor(k, M[k], y[k], u3))
        if k + 1 < n:
            g.add(gtsam.JacobianFactor(k, -np.diag(W[k]), k + 1, np.diag(W[k]), np.zeros(3), u3))
    ordering = gtsam.Ordering()
    for k in range(n):
        ordering.push_back(k)
    sol = g.eliminateSequential(ordering).optimize()
    return np.array([sol.at(k) for k in range(n)]).reshape(n, 3)


@dataclass(frozen=True, kw_only=True)
class RelativeSmootherParams:
    """Parameters of :class:`RelativeSmoother`.

    Attributes
    ----------
    tilt_q : float, rad/sqrt(s)
        Random-walk density of the relative tilt correction (x, y of ``eps``). Default
        0.01: a tilt error of about 1 deg (0.017 rad) that decorrelates over the fusion's
        accelerometer time constant (vqf: 3 s), 0.017 / sqrt(3 s).
    heading_q : float, rad/sqrt(s)
        Random-walk density of the residual heading correction (z of ``eps``), on top
        of the heading smoother. Default 0.0003.
    sigma : float, unitless (about rad)
        Std of each component of the linearised hinge residual. Default 0.1.
    prior_std : float, rad
        Std of the zero-mean prior on the first ``eps``. Default 0.1.
    identify_axes : bool
        Identify the joint axes from the data (:func:`hinge_axes`). Default True.
    axis_iterations : int
        Rounds of heading smoothing and axis identification. Default 1: the alternation has no
        fixed point that improves the axes (on the rig, more rounds drift away; docs/smoothers.md).
    min_rotation : float, rad
        Samples turned by more than this from the mean relative orientation enter the
        axis fit. Default 0.3.
    solver : {"banded", "gtsam"}
        Solver of the ``eps`` problem. Default "banded".
    heading : dict
        Parameters of the heading-smoother stage (:class:`HeadingSmoother`). Default: its defaults.
    """

    tilt_q: float = 0.01
    heading_q: float = 0.0003
    sigma: float = 0.1
    prior_std: float = 0.1
    identify_axes: bool = True
    axis_iterations: int = 1
    min_rotation: float = 0.3
    solver: str = "banded"
    heading: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("tilt_q", "heading_q", "sigma", "prior_std", "min_rotation"):
            check_params_field(name, getattr(self, name), 0.0, math.inf)
        if not isinstance(self.identify_axes, bool):
            raise ValueError(f"invalid identify_axes={self.identify_axes!r} (valid: True, False)")
        it = self.axis_iterations
        if not is_integer(it) or it < 1:
            raise ValueError(f"invalid axis_iterations={it!r} (valid: integer >= 1)")
        if self.solver not in _SOLVERS:
            raise ValueError(f'invalid solver "{self.solver}" (valid: {", ".join(_SOLVERS)})')
        if not isinstance(self.heading, dict):
            raise ValueError(f"invalid heading={self.heading!r} (valid: a dict of HeadingSmoother parameters)")
        HeadingSmoother(**self.heading)  # validates the stage's parameters now


class RelativeSmoother:
    """Batch smoother of heading offset and relative tilt under the hinge constraint, axes identified.

    ``run(rec)`` needs ``quat1, quat2, axis1, axis2`` (the given axes start the
    identification and define the angle); gyroscopes are used by the heading stage
    as by :class:`HeadingSmoother`. The estimate's ``delta`` is the heading part of
    the total correction of sensor 2, ``quat2`` the fully corrected orientation in E1;
    ``info``: ``axes`` (identified j1, j2), ``axis_samples``, ``eps`` (N, 3) rad,
    ``tilt_correction_deg`` (RMS of the tilt part), ``heading_estimate`` (the
    heading stage's Estimate), ``solve_time`` (s).
    """

    name = "smoother_rel"

    def __init__(self, **params: Any) -> None:
        self.params = RelativeSmootherParams(**params)

    @checked_run
    def run(self, rec: Recording) -> Estimate:
        t0 = time.perf_counter()
        q1, q2, a1, a2 = require_orientations(rec, "RelativeSmoother")
        p = self.params
        j1, j2, used = np.array(a1), np.array(a2), 0
        stage = HeadingSmoother(**p.heading)
        staged = rec  # the recording the heading stage sees: with the axes identified so far
        if p.identify_axes:
            for _ in range(p.axis_iterations):
                d = stage.run(staged).delta
                j1, j2, used = hinge_axes(q1, correct(q2, d), a1, a2, p.min_rotation)
                if not used:
                    report([Finding(code="axis_identification", field="quat2", figure=0.0, threshold=_AXIS_SAMPLES,
                                    severity="warning", message=f"RelativeSmoother: too little joint motion to "
                                    f"identify the axes (fewer than {_AXIS_SAMPLES} samples turn more than "
                                    f"min_rotation={p.min_rotation:g} rad from the mean); the given axes are used")],
                           stacklevel=4)
                staged = rec.replace(axis1=j1, axis2=j2)
        head = stage.run(staged)
        q2c = correct(q2, head.delta)
        eps = smooth_relative_rotation(rec.t, Q.rotate(q1, j1), Q.rotate(q2c, j2), sigma=p.sigma, tilt_q=p.tilt_q,
                                       heading_q=p.heading_q, prior_std=p.prior_std, solver=p.solver)
        C = Q.from_rotvec(eps)
        q2f = Q.mul(C, q2c)
        delta = Q.wrap_to_pi(head.delta - 2.0 * np.arctan2(C[:, 3], C[:, 0]))
        angle = joint_angle(q1, q2f, a1, a2)
        tilt = float(np.degrees(np.sqrt(np.mean(np.sum(eps[:, :2] ** 2, axis=1))))) if rec.n else math.nan
        info = {"method": self.name, "params": dataclasses.asdict(p), "axes": (j1, j2), "axis_samples": used,
                "eps": eps, "tilt_correction_deg": tilt, "heading_estimate": head,
                "solve_time": time.perf_counter() - t0}
        return Estimate(t=rec.t, angle=angle, delta=delta, quat1=np.array(q1), quat2=q2f, delta_std=head.delta_std,
                        info=info)
