"""Batch heading smoother: the whole recording as one factor graph over the heading offset.

One state per sample (``[delta]`` for the random-walk drift model, ``[delta, rate]``
for the constant-velocity model), a hinge factor per valid sample
(:mod:`factors.hinge`: information ``~ |h1||h2| / sigma^2``, vanishing as the joint
axis becomes vertical), a drift factor per interval (:mod:`factors.drift`) and a weak
prior on the first state. Unlike the causal filter of the paper, the smoother
interpolates ``delta`` across singular periods from both sides.

``delta`` is a scalar, unwrapped; it is initialised from the paper's filter
(:class:`~estimators.heading_filter.HeadingFilter`, unwrapped), which fixes the 2 pi
branch; the hinge residual is 2 pi periodic. Reported ``delta`` is wrapped to
(-pi, pi]; ``info["delta_unwrapped"]`` keeps the continuous one.

References
----------
D. Laidig, P. Schauer, T. Seel, "Exploiting Kinematic Constraints to Compensate
Magnetic Disturbances when Calculating Joint Angles of Approximate Hinge Joints
from Orientation Estimates of Inertial Sensors", IEEE ICORR 2017, 971-976,
doi:10.1109/ICORR.2017.8009375.

F. Dellaert and GTSAM contributors, "borglab/gtsam", https://github.com/borglab/gtsam;
F. Dellaert, M. Kaess, "Factor Graphs for Robot Perception", 2017,
doi:10.1561/2300000043.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from factors.drift import DRIFT_MODELS, Q_DELTA_DEFAULT, Q_DELTA_ODOMETRY, Q_RATE_DEFAULT
from factors.hinge import ROBUST_LOSSES, horizontal_projections
from factors.odometry import odometry_path, tilt_scale
from imujoint import Estimate, Recording
from imujoint import quat as Q
from imujoint.angles import correct, joint_angle
from imujoint.checks import is_integer
from imujoint.quat import wrap_to_pi

from ._graph import SOLVERS, GraphSpec, solve
from .base import check_params_field, checked_run, require_orientations
from .heading_filter import HeadingFilter

__all__ = ["HeadingGraphParams", "HeadingSmootherParams", "HeadingSmoother", "initial_delta", "graph_inputs",
           "uses_odometry"]

Array = NDArray[np.float64]
_ANGLE_METHODS = ("eq13", "eq11")
_ODOMETRY = ("auto", "on", "off")

#: Default hinge residual standard deviation (unitless; about rad of joint-axis direction error).
SIGMA_DEFAULT = 0.1


@dataclass(frozen=True, kw_only=True)
class HeadingGraphParams:
    """Factor-graph parameters shared by :class:`HeadingSmoother` and the fixed-lag smoother.

    Attributes
    ----------
    sigma : float, unitless (about rad)
        Standard deviation of each component of the hinge residual
        ``Rz(-delta) h2 - h1``: how far the joint axis may deviate from the
        measured one (sensor-to-segment error, joint play, inclination error).
        Default 0.1. The per-sample heading information is ``|h1||h2| / sigma^2``.
    robust : {"none", "huber", "cauchy"}
        M-estimator on the hinge residual for approximate hinges and outliers.
        Default "huber".
    robust_k : float or None, whitened units
        Threshold of the M-estimator; None: 1.345 (Huber) or 2.3849 (Cauchy), the
        95 %-efficiency values. Default None.
    drift : {"constant_velocity", "random_walk"}
        Process model of ``delta`` (:mod:`factors.drift`). Default "constant_velocity".
    q_delta : float or None, rad/sqrt(s)
        White-noise density of ``delta`` (random walk part); with gyroscope odometry,
        of ``delta - U``. Default None: 0.001 with odometry
        (:data:`factors.drift.Q_DELTA_ODOMETRY`), 0.05 without
        (:data:`factors.drift.Q_DELTA_DEFAULT`).
    q_rate : float, rad/s/sqrt(s)
        White-noise density of the drift rate (constant-velocity model only; must be
        > 0 there). Default 0.001 (gyroscope-bias estimate errors of a few tenths of
        a deg/s changing over ~30 s).
    delta0_std : float, rad
        Standard deviation of the prior on the first ``delta`` (mean: the
        per-sample offset of eq. 8 at the first sample, 0 if that is a dropout).
        Default pi (weak; it only keeps the problem well posed).
    rate0_std : float, rad/s
        Standard deviation of the zero-mean prior on the first drift rate. Default 0.02.
    max_iter : int
        Gauss-Newton iteration limit. Default 50.
    tol : float, rad
        Convergence: largest state change of an iteration below ``tol``. Default 1e-10.
    angle_method : {"eq13", "eq11"}
        Hinge-angle formula (paper eq. 13 or ISB Euler eq. 11). Default "eq13".
    gyro_odometry : {"auto", "on", "off"}
        Use the gyroscopes' odometry of ``delta`` (:mod:`factors.odometry`): the drift
        model then carries only the slow bias-difference term, and ``delta`` may
        follow a disturbance as fast as the orientation estimates do. "auto"
        (default): when the recording has ``gyr1`` and ``gyr2`` (they must be the
        samples the orientations were computed from; ``bias1``/``bias2``, the
        bias estimates the orientation stage subtracted, are used where present).
    tilt_sigma : float, unitless (about rad)
        Inclination error of the orientations, entering the hinge residual as
        ``tilt_sigma |j_z|`` per sensor (:func:`factors.odometry.tilt_scale`); 0
        switches the weighting off. Default 0.1.
    q_delta_gap : float or None, rad/sqrt(s)
        With gyroscope odometry: white-noise density of ``delta - U`` over intervals
        without an odometry increment (a dropout of a gyroscope or an orientation),
        where the heading offset may change unobserved. Default None: 0.05, the
        orientation-only density (:data:`factors.drift.Q_DELTA_DEFAULT`).
    """

    sigma: float = SIGMA_DEFAULT
    robust: str = "huber"
    robust_k: float | None = None
    drift: str = "constant_velocity"
    q_delta: float | None = None
    q_rate: float = Q_RATE_DEFAULT
    delta0_std: float = math.pi
    rate0_std: float = 0.02
    max_iter: int = 50
    tol: float = 1e-10
    angle_method: str = "eq13"
    gyro_odometry: str = "auto"
    tilt_sigma: float = 0.1
    q_delta_gap: float | None = None

    def __post_init__(self) -> None:
        check_params_field("sigma", self.sigma, 0.0, math.inf)
        if self.gyro_odometry not in _ODOMETRY:
            raise ValueError(f'invalid gyro_odometry "{self.gyro_odometry}" (valid: {", ".join(_ODOMETRY)})')
        check_params_field("tilt_sigma", self.tilt_sigma, 0.0, math.inf, lo_open=False)
        if self.robust not in ROBUST_LOSSES:
            raise ValueError(f'invalid robust "{self.robust}" (valid: {", ".join(ROBUST_LOSSES)})')
        if self.robust_k is not None:
            check_params_field("robust_k", self.robust_k, 0.0, math.inf)
        if self.drift not in DRIFT_MODELS:
            raise ValueError(f'invalid drift "{self.drift}" (valid: {", ".join(DRIFT_MODELS)})')
        if self.q_delta is not None:
            check_params_field("q_delta", self.q_delta, 0.0, math.inf)
        if self.q_delta_gap is not None:
            check_params_field("q_delta_gap", self.q_delta_gap, 0.0, math.inf)
        if self.drift == "constant_velocity":
            check_params_field("q_rate", self.q_rate, 0.0, math.inf)
        else:
            check_params_field("q_rate", self.q_rate, 0.0, math.inf, lo_open=False)
        check_params_field("delta0_std", self.delta0_std, 0.0, math.inf)
        check_params_field("rate0_std", self.rate0_std, 0.0, math.inf)
        if not is_integer(self.max_iter) or self.max_iter < 1:
            raise ValueError(f"invalid max_iter={self.max_iter!r} (valid: integer >= 1)")
        check_params_field("tol", self.tol, 0.0, math.inf)
        if self.angle_method not in _ANGLE_METHODS:
            raise ValueError(f'invalid angle_method "{self.angle_method}" (valid: {", ".join(_ANGLE_METHODS)})')

    def graph_spec(self, odometry: bool = False) -> GraphSpec:
        """Coefficients derived once from the parameters (``odometry``: whether gyroscope odometry is used)."""
        dim = DRIFT_MODELS[self.drift]
        k = ROBUST_LOSSES[self.robust] if self.robust_k is None or self.robust == "none" else float(self.robust_k)
        qd = self.q_delta if self.q_delta is not None else (Q_DELTA_ODOMETRY if odometry else Q_DELTA_DEFAULT)
        qg = self.q_delta_gap if self.q_delta_gap is not None else Q_DELTA_DEFAULT
        return GraphSpec(dim=dim, sigma=float(self.sigma), robust=self.robust, k=k, q_delta=float(qd),
                         q_rate=float(self.q_rate), prior_std=(float(self.delta0_std), float(self.rate0_std))[:dim],
                         max_iter=int(self.max_iter), tol=float(self.tol), q_delta_gap=float(qg))


@dataclass(frozen=True, kw_only=True)
class HeadingSmootherParams(HeadingGraphParams):
    """Parameters of :class:`HeadingSmoother`: those of :class:`HeadingGraphParams` and

    Attributes
    ----------
    solver : {"banded", "gtsam", "gtsam_lm"}
        ``"banded"`` (default): Gauss-Newton on the vectorised linearisation, block-
        tridiagonal elimination compiled with numba (O(N)); ``"gtsam"``: the same
        Gauss-Newton, each linear system a gtsam GaussianFactorGraph of built-in
        JacobianFactors; ``"gtsam_lm"``: gtsam Levenberg-Marquardt with the hinge as a
        CustomFactor (reference, slow). All give the same solution; see
        docs/smoothers.md for the measured speeds.
    """

    solver: str = "banded"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.solver not in SOLVERS:
            raise ValueError(f'invalid solver "{self.solver}" (valid: {", ".join(SOLVERS)})')


def uses_odometry(rec: Recording, setting: str, who: str) -> bool:
    """Whether gyroscope odometry applies to ``rec`` under ``setting`` ("auto", "on", "off").

    "auto": when both gyroscopes are present with at least one valid (non-NaN) row each.
    """
    have = rec.gyr1 is not None and rec.gyr2 is not None
    if setting == "on" and not have:
        rec.require("gyr1", "gyr2", who=f'{who}(gyro_odometry="on")')
    if setting == "auto" and have:
        assert rec.gyr1 is not None and rec.gyr2 is not None
        have = bool(np.isfinite(rec.gyr1[:, 0]).any() and np.isfinite(rec.gyr2[:, 0]).any())
    return have and setting != "off"


def graph_inputs(rec: Recording, params: HeadingGraphParams, who: str,
                 odometry: bool) -> tuple[Array, Array, Array, Array, NDArray[np.bool_] | None]:
    """``h1, h2`` (N, 2) of the hinge factor, the odometry path ``U`` (N,) rad, sensor-2 orientations in
    the odometry frame ``Rz(-U) quat2`` (N, 4), and the odometry's gaps (N-1,) bool (None without odometry).

    The graph estimates ``eps = delta - U``; with odometry off, ``U = 0``. ``h1``, ``h2``
    carry the inclination weighting when ``tilt_sigma > 0``.
    """
    q1, q2, j1, j2 = require_orientations(rec, who)
    gaps = None
    if odometry:
        U, gaps = odometry_path(q1, rec.gyr1, q2, rec.gyr2, rec.t, rec.bias1, rec.bias2)
        q2e = correct(q2, U)
    else:
        U, q2e = np.zeros(rec.n), np.asarray(q2)
    h1, h2 = horizontal_projections(q1, q2e, j1, j2)
    if params.tilt_sigma > 0:
        s = tilt_scale(Q.rotate(q1, j1)[:, 2], Q.rotate(q2e, j2)[:, 2], params.sigma, params.tilt_sigma)
        h1 = np.ascontiguousarray(h1 * s[:, None])
        h2 = np.ascontiguousarray(h2 * s[:, None])
    return h1, h2, U, q2e, gaps


def initial_delta(rec: Recording, raw_first: float) -> Array:
    """Unwrapped initial ``delta`` (N,) rad: the paper's filter, gaps filled, unwrapped.

    Samples before the filter's first update take its first value; a recording
    without any valid sample gets ``raw_first`` (0 if NaN).
    """
    d = np.array(HeadingFilter().run(rec).delta, dtype=float)
    ok = np.isfinite(d)
    if not ok.any():
        return np.full(rec.n, 0.0 if not math.isfinite(raw_first) else raw_first)
    first = int(np.flatnonzero(ok)[0])
    d[:first] = d[first]
    idx = np.maximum.accumulate(np.where(np.isfinite(d), np.arange(d.size), 0))
    d = d[idx]
    return np.unwrap(d)


def raw_delta_first(h1: Array, h2: Array) -> float:
    """Eq. (8) at the first sample (rad), 0 if that sample is a dropout or the axis is vertical."""
    a, b = h1[0], h2[0]
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        return 0.0
    return float(wrap_to_pi(math.atan2(b[1], b[0]) - math.atan2(a[1], a[0])))


class HeadingSmoother:
    """Batch smoother of the heading offset ``delta(t)`` on a factor graph.

    Parameters
    ----------
    **params
        Keyword parameters of :class:`HeadingSmootherParams` (``sigma``, ``robust``,
        ``robust_k``, ``drift``, ``q_delta``, ``q_rate``, ``delta0_std``, ``rate0_std``,
        ``max_iter``, ``tol``, ``angle_method``, ``solver``).

    Notes
    -----
    Needs ``quat1, quat2, axis1, axis2``. Dropout rows (NaN quaternions) get no
    hinge factor; the drift factors bridge them, ``delta`` is estimated there and the
    angle is NaN. ``Estimate.delta_std`` is the marginal standard deviation of
    ``delta`` (rad) from the Gauss-Newton information at the solution (with the
    robust weights). ``info``: ``iterations``, ``solve_time`` (s, graph solve),
    ``total_time`` (s), ``final_error`` (cost as gtsam's ``graph.error``),
    ``converged``, ``solver``, ``delta_unwrapped`` (N,), ``rate`` (N,) rad/s or None,
    ``information`` (N,) per-sample hinge information ``|h1||h2| / sigma^2`` (1/rad^2).

    Examples
    --------
    >>> est = HeadingSmoother().run(rec)                      # doctest: +SKIP
    >>> est = HeadingSmoother(drift="random_walk", q_delta=0.05).run(rec)  # doctest: +SKIP
    """

    name = "smoother"

    def __init__(self, **params: object) -> None:
        self.params = HeadingSmootherParams(**params)  # type: ignore[arg-type]
        self._spec = self.params.graph_spec()

    @checked_run
    def run(self, rec: Recording) -> Estimate:
        """Smooth a whole recording; returns an :class:`imujoint.Estimate`."""
        t_start = time.perf_counter()
        q1, q2, j1, j2 = require_orientations(rec, "HeadingSmoother")
        odo = uses_odometry(rec, self.params.gyro_odometry, "HeadingSmoother")
        self._spec = self.params.graph_spec(odo)
        h1, h2, U, q2e, gaps = graph_inputs(rec, self.params, "HeadingSmoother", odo)
        raw0 = raw_delta_first(h1, h2)
        init = initial_delta(rec if q2e is q2 else rec.replace(quat2=q2e), raw0)
        dim = self._spec.dim
        x0 = np.zeros((rec.n, dim))
        x0[:, 0] = init
        x, std, info = solve(rec.t, h1, h2, x0, raw0, self._spec, self.params.solver, gaps=gaps)
        du = x[:, 0] + U
        delta = wrap_to_pi(du)
        angle = joint_angle(q1, q2, j1, j2, delta, method=self.params.angle_method)
        info.update({
            "method": self.name, "params": self.params, "delta_unwrapped": du,
            "rate": x[:, 1].copy() if dim == 2 else None, "odometry": U,
            "information": np.nan_to_num(np.hypot(h1[:, 0], h1[:, 1]) * np.hypot(h2[:, 0], h2[:, 1]))
            / self._spec.sigma**2,
            "total_time": time.perf_counter() - t_start,
        })
        return Estimate(t=rec.t, angle=angle, delta=delta, quat1=np.array(q1), quat2=correct(q2, delta),
                        delta_std=std, info=info)
