"""Raw-IMU joint factor graph: both orientations, both gyroscope biases and the joint in one problem.

Every other estimator corrects the output of each sensor's own orientation fusion; its accuracy is
capped by what the two fusions got wrong independently. This one estimates both orientations from
the raw gyroscope and accelerometer signals with the joint as a factor between them.

Variables: ``R1_k``, ``R2_k`` (rotation matrices, sensor -> common earth frame, z up) at keyframes
every ``keyframe_stride`` samples (tangent dimension 6 per keyframe, right perturbations) and the
constant gyroscope biases ``b1``, ``b2`` (6 global variables). Sample ``i`` between keyframes
``k`` and ``k+1`` has the orientation ``R_k D_i(b)`` from the gyroscope integrated since the keyframe
(:func:`factors.imu.preintegrate`), so every accelerometer and hinge sample is a factor on its
keyframe and the bias. Factors (:mod:`factors.imu`, :mod:`factors.joint`):

- gyroscope between consecutive keyframes, density ``gyro_density``;
- gravity direction per sample and sensor, density ``acc_density``, down-weighted by the measured
  linear acceleration ``||f|/g - 1|`` with ``g`` each sensor's median ``|f|``, robust (Huber);
- hinge ``R1 j1 = R2 j2`` per sample (axes identified from the gyroscopes where well determined,
  :func:`estimators.axes.estimate_hinge_axes`), robust (Huber), its density estimated per recording from the
  hinge residual of the initial orientations (:func:`factors.joint.residual_density`: robust scale
  times the square root of twice the residual's correlation time), unless given;
- the joint-centre acceleration agreement with lever arms (``lever1``, ``lever2``, the recording's, or
  identified from the raw signals: :func:`estimators.joint_centre.estimate_joint_centre`);
- a prior on the heading of ``R1_0`` (the global heading gauge) and a weak zero-mean bias prior.

Noise is given as densities, so the keyframe spacing and the sampling rate do not change the weights.
Solved by Levenberg-Marquardt on the block-tridiagonal-plus-border normal equations of
:mod:`estimators.graph`; ``solver="gtsam"`` builds the same graph from gtsam ``CustomFactor``s that
call the same kernels and optimises it with gtsam's ``LevenbergMarquardtOptimizer`` (slow; the
cross-check).

Initial values: the vqf orientations (computed with ``orientation`` when the recording has none)
with sensor 2 turned by the :class:`~estimators.heading_smoother.HeadingSmoother`'s heading offset;
the biases: the median of vqf's bias estimates.

References
----------
D. Weygers, M. Kok et al., "Drift-Free Inertial Sensor-Based Joint Kinematics for Long-Term
Arbitrary Movements", IEEE Sensors Journal 20(14), 2020, doi:10.1109/JSEN.2020.2982459.
C. Forster et al., "On-Manifold Preintegration for Real-Time Visual-Inertial Odometry",
IEEE T-RO 33(1), 2017, doi:10.1109/TRO.2016.2597321.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from factors import imu as FI
from factors import joint as FJ
from factors.hinge import ROBUST_LOSSES
from factors.robust import robust_code
from imujoint import Estimate, Recording, orient
from imujoint import quat as Q
from imujoint.angles import correct, joint_angle
from imujoint.checks import is_integer
from imujoint.orientation import METHODS as ORIENTATIONS
from imujoint.orientation import heading_difference, uniform_sample_time
from imujoint.recording import InputError
from imujoint.scalar import rotate
from imujoint.stats import median, nanmedian

from . import joint_graph_factors as JF
from .acc_bias import fit_acc_bias
from .base import check_params_field, checked_run, with_axes
from .graph import NormalEquations, optimize
from .graph.threads import pair
from .heading_smoother import HeadingSmoother

__all__ = ["JointGraphParams", "JointGraphSmoother", "JointGraphProblem", "GraphState", "heading_prior_rows"]

Array = NDArray[np.float64]
SOLVERS = ("fast", "gtsam")
_CENTRE = ("auto", "on", "estimate", "off")
_AXES = ("identify", "given")
_ACC_BIAS = ("estimate", "off")
#: Iterations over which the ``cost_rtol`` rule averages the cost decrease: one, as the convergence is fast
_COST_WINDOW = 1
#: Initial Levenberg-Marquardt damping (relative to diag H). Small: the chain's low-frequency modes (many
#: keyframes turning together) have a curvature far below each keyframe's diagonal, so a damping of 1e-8
#: already shortened their steps and the decrease grew for 5 iterations at an hour of data (12 iterations,
#: against 3 with 1e-12); the full Gauss-Newton step is accepted nearly always here
_INITIAL_DAMPING = 1e-12
#: Samples from which a graph evaluation uses a second thread (``threads``): below, handing the work over
#: (tens of microseconds) costs more than it saves (a fixed-lag window, a short recording)
THREAD_MIN_SAMPLES = 1000


@dataclass(frozen=True, kw_only=True)
class JointGraphParams:
    """Parameters of :class:`JointGraphSmoother`.

    Attributes
    ----------
    gyro_density : float, rad/s/sqrt(Hz)
        Gyroscope rate noise density of the integration factors, covering white noise and the
        unmodelled scale and misalignment errors of a consumer MEMS gyroscope. Default 3e-3.
    acc_density : float, rad sqrt(s)
        Density of the gravity-direction residual (per-sample std ``acc_density / sqrt(dt)``).
        Default 1e-2.
    hinge_density : float or None, sqrt(s)
        Density of the hinge residual ``R1 j1 - R2 j2``; None (default): estimated per recording
        from the residual at the initial orientations.
    hinge_scale : float
        Factor on the estimated hinge density. Default 1.
    density_rounds : int
        Rounds of re-estimating the estimated densities (hinge, joint centre) from the residuals at
        the solution and solving again (a fixed-point estimate of the residual scale). Default 2.
    round_iterations : int
        Gauss-Newton iterations before each re-estimation. Default 1: the convergence is fast here (the
        agreement residuals in sensor 1's frame, :func:`factors.joint.agreement_row`; linear only through
        the Huber weights, at a rate of 0.02-0.05) and the first step takes nearly all of the decrease; 2
        give the same rig mean to 5e-4 deg and no better simulated figures
        (docs/joint_graph.md, ``python -m eval.joint_graph_variants``).
    joint_centre : {"auto", "on", "estimate", "off"}
        Joint-centre acceleration factor: "auto" (default) with the lever arms given (``lever1``,
        ``lever2``) or carried by the recording's ``meta`` (rig files: ``r_12``, ``r_21``), else with
        lever arms identified from the raw signals (:func:`estimators.joint_centre.estimate_joint_centre`)
        where that is well determined (relative uncertainty below ``centre_max_uncertainty``); "on" only
        with given lever arms (an error without); "estimate" always identified (given ones ignored).
    centre_max_uncertainty : float
        Largest uncertainty of identified lever arms, relative to their length (either sensor), that
        "auto" uses. Default 0.1: beyond it the rotational part of the transported acceleration
        (``w x (w x r) + dw x r``) is wrong by more than 10 %. Measured: rig 0.01, simulated knee 0.02-0.06,
        finger 0.26 with a true hinge (too little excitation for 2 cm lever arms; the factor then cost
        0.03 deg) and 0.08 with joint play.
    axes : {"identify", "given"}
        Joint axes of the hinge factor: "identify" (default) from the gyroscopes
        (:func:`estimators.axes.estimate_hinge_axes`, method "gyro", Seel et al. 2012) where their
        uncertainty is below ``axes_max_uncertainty``, else (or when that fit warns: too little
        excitation, an undetermined sign) the recording's axes; "given": the recording's ``axis1``,
        ``axis2``. The angle is always computed with the recording's axes (which define it).
        Measured on the rig: the nominal sensor-y axes are 0.5-0.8 deg off, identified axes bring the
        mean from 0.374 to 0.337 deg.
    axes_max_uncertainty : float, deg
        Largest uncertainty (either axis) of identified axes that replace the given ones. Default 0.5
        deg: below the typical misplacement of a mounted sensor (the rig's nominal axes are 0.5-0.8 deg
        off), so identified axes within it carry more information than the given ones. Measured: rig
        0.03-0.08 deg, simulated hinges 0.01-0.08, simulated joint play (EJ = 5 deg) 0.6-1.6.
    acc_bias : {"estimate", "off"}
        Constant accelerometer biases: "estimate" (default) from the joint-centre residual at each
        re-estimation of the densities (:func:`estimators.acc_bias.fit_acc_bias`: a closed-form robust
        least-squares step at the current orientations, the combination a hinge cannot see held at zero,
        a zero-mean prior of 0.5 m/s^2 per component, the zero-g offset of an uncalibrated consumer MEMS
        accelerometer), removed from both the gravity and the joint-centre factors' specific forces; only
        with the joint-centre factor (without it they stay zero). "off": none. Every real accelerometer
        has a bias (0.05-0.2 m/s^2 after calibration), and one of 0.1 m/s^2 tilts a gravity direction by
        0.6 deg. Measured (docs/joint_graph.md, "Accelerometer bias"): rig, every trial better (mean
        0.337 -> 0.315 deg; the biases the same on every trial); simulated biases of 0.15 m/s^2: 0.10 ->
        0.05 deg (horizontal axis), 0.81 -> 0.36 (knee, joint play, lever arms identified with the
        biases, :mod:`estimators.joint_centre`); simulation without biases: at most 0.02 deg worse.
    lever1, lever2 : (3,) m or None
        Lever arms from each sensor to the joint centre, sensor frame.
    centre_density : float or None, m/s^2 sqrt(s)
        Density of the joint-centre residual; None (default): estimated per recording from the
        residual at the initial orientations, as the hinge density.
    keyframe_stride : int
        Samples per keyframe. Default 10 (0.2 s at 50 Hz, 0.1 s at 100 Hz). Every sample stays a factor of its
        own, attached to its keyframe through the gyroscope integrated since it; within an interval the
        orientations follow the gyroscope, whose white noise over 0.2 s (MEMS, 1e-4 rad/s/sqrt(Hz)) is
        4e-5 rad: strides of 5, 10 and 20 give the same RMSEs to 0.001 deg (rig, simulation;
        docs/joint_graph.md, ``python -m eval.joint_graph_variants``).
    robust : {"huber", "cauchy", "none"}
        M-estimator of the gravity, hinge and joint-centre factors. Default "huber".
    robust_k : float or None, whitened units
        Its threshold; None: the 95 %-efficiency value (1.345 Huber). Default None.
    gap_density : float, rad/sqrt(s)
        Extra orientation random walk over gyroscope dropouts (bridged by holding the last rate).
        Default 1: a held rate says little about the motion in a gap (a 0.6 s gap of a 2 rad/s
        motion gets a std of 0.8 rad, so it does not bend the solution around it).
    bias_std : float, rad/s
        Std of the zero-mean prior on each bias component. Default 0.1 (weak).
    heading_std : float, rad
        Std of the prior on the heading of ``R1_0`` (the gauge). Default 1e-3.
    max_iter : int
        Levenberg-Marquardt iteration limit. Default 50.
    tol : float, rad
        Convergence: largest step component below ``tol``. Default 1e-8 (6e-7 deg).
    cost_rtol : float
        Convergence also when the last iteration decreased the cost by less than ``cost_rtol``
        (relative), or the next step's predicted decrease is below it (that step not taken;
        :func:`estimators.graph.optimize`, ``cost_rtol``, ``model_rtol``). Default 1e-6: Gauss-Newton
        converges fast here (the next iteration's decrease is 1e-8 to 1e-9), and past that point
        no sample's angle moves by more than 1.0e-3 deg (simulation: horizontal-axis, knee and
        finger scenarios, with and without joint play) and no rig RMSE by more than 3e-4 deg
        (against a solve to a relative decrease of 1e-12, 6-14 iterations).
    solver : {"fast", "gtsam"}
        The compiled block solver (default) or gtsam's LM on the same graph (slow; cross-check).
    orientation : str
        Orientation stage for the initial values when the recording has no ``quat1``/``quat2``.
        Default "vqf6d".
    heading : dict
        Parameters of the heading-smoother stage of the initialisation. Default: its defaults.
    threads : int
        Threads of a graph evaluation: with 2 (default), the hinge and joint-centre factors and one
        sensor's preintegration run in a second thread (:func:`estimators.graph.threads.pair`) from
        :data:`THREAD_MIN_SAMPLES` samples on; 1: all in the calling thread. The results are bitwise the
        same either way.
    """

    gyro_density: float = 3e-3
    acc_density: float = 1e-2
    hinge_density: float | None = None
    hinge_scale: float = 1.0
    density_rounds: int = 2
    round_iterations: int = 1
    joint_centre: str = "auto"
    lever1: tuple[float, float, float] | None = None
    lever2: tuple[float, float, float] | None = None
    centre_density: float | None = None
    centre_max_uncertainty: float = 0.1
    acc_bias: str = "estimate"
    axes: str = "identify"
    axes_max_uncertainty: float = 0.5
    keyframe_stride: int = 10
    robust: str = "huber"
    robust_k: float | None = None
    gap_density: float = 1.0
    bias_std: float = 0.1
    heading_std: float = 1e-3
    max_iter: int = 50
    tol: float = 1e-8
    cost_rtol: float = 1e-6
    solver: str = "fast"
    orientation: str = "vqf6d"
    heading: dict[str, Any] = field(default_factory=dict)
    threads: int = 2

    def __post_init__(self) -> None:
        for name in ("gyro_density", "acc_density", "hinge_scale", "gap_density", "bias_std", "heading_std", "tol",
                     "cost_rtol", "centre_max_uncertainty", "axes_max_uncertainty"):
            check_params_field(name, getattr(self, name), 0.0, math.inf)
        for name in ("hinge_density", "centre_density"):
            if getattr(self, name) is not None:
                check_params_field(name, getattr(self, name), 0.0, math.inf)
        if self.robust_k is not None:
            check_params_field("robust_k", self.robust_k, 0.0, math.inf)
        if self.robust not in ROBUST_LOSSES:
            raise ValueError(f'invalid robust "{self.robust}" (valid: {", ".join(ROBUST_LOSSES)})')
        if self.axes not in _AXES:
            raise ValueError(f'invalid axes "{self.axes}" (valid: {", ".join(_AXES)})')
        if self.acc_bias not in _ACC_BIAS:
            raise ValueError(f'invalid acc_bias "{self.acc_bias}" (valid: {", ".join(_ACC_BIAS)})')
        if self.joint_centre not in _CENTRE:
            raise ValueError(f'invalid joint_centre "{self.joint_centre}" (valid: {", ".join(_CENTRE)})')
        for name in ("lever1", "lever2"):
            v = getattr(self, name)
            if v is not None:
                a = np.asarray(v, dtype=float) if not isinstance(v, str) else np.zeros(0)
                if a.shape != (3,) or not np.all(np.isfinite(a)):
                    raise ValueError(f"invalid {name}={v!r} (valid: None or 3 finite numbers, m)")
        if (self.lever1 is None) != (self.lever2 is None):
            raise ValueError("invalid lever1/lever2: give both lever arms or neither")
        for name in ("keyframe_stride", "max_iter", "threads", "round_iterations"):
            v = getattr(self, name)
            if not is_integer(v) or v < 1:
                raise ValueError(f"invalid {name}={v!r} (valid: integer >= 1)")
        if not is_integer(self.density_rounds) or self.density_rounds < 0:
            raise ValueError(f"invalid density_rounds={self.density_rounds!r} (valid: integer >= 0)")
        if self.solver not in SOLVERS:
            raise ValueError(f'invalid solver "{self.solver}" (valid: {", ".join(SOLVERS)})')
        if self.orientation not in ORIENTATIONS:
            raise ValueError(f'invalid orientation "{self.orientation}" (valid: {", ".join(ORIENTATIONS)})')
        if not isinstance(self.heading, dict):
            raise ValueError(f"invalid heading={self.heading!r} (valid: a dict of HeadingSmoother parameters)")
        HeadingSmoother(**self.heading)

    @property
    def k(self) -> float:
        """Threshold of the M-estimator in whitened units."""
        return ROBUST_LOSSES[self.robust] if self.robust_k is None or self.robust == "none" else float(self.robust_k)


@dataclass(frozen=True)
class GraphState:
    """Keyframe orientations ``R`` (K, 2, 3, 3) and biases ``b`` (6,) rad/s (b1, b2)."""

    R: Array
    b: Array


#: ``[e_j]x`` of the unit vectors (3, 3, 3)
_SKEW_BASIS = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
                        [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]],
                        [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])


def heading_prior_rows(R: Array, R_ref: Array, inv_sigma: float) -> tuple[Array, Array]:
    """Whitened heading residual of ``R`` (3, 3) against ``R_ref``, ``atan2(M10 - M01, M00 + M11) * inv_sigma`` of
    ``M = R R_ref^T`` (the twist about earth z), and its Jacobian (3,) for ``R Exp(d)``."""
    M = R @ R_ref.T
    a, c = M[1, 0] - M[0, 1], M[0, 0] + M[1, 1]
    psi = math.atan2(a, c)
    # R Exp(d) R_ref^T = M R_ref Exp(d) R_ref^T ~ M (I + [R_ref d]x): the derivative along u = R_ref d
    dM = M @ _SKEW_BASIS  # (3, 3, 3): M [e_j]x for j = 0, 1, 2
    da, dc = dM[:, 1, 0] - dM[:, 0, 1], dM[:, 0, 0] + dM[:, 1, 1]
    g = (c * da - a * dc) / (a * a + c * c)
    return np.array([psi * inv_sigma]), (g @ R_ref) * inv_sigma


class JointGraphProblem:
    """The joint graph of one recording (constant inputs), for :func:`estimators.graph.optimize`.

    Parameters
    ----------
    t : (N,) s
    gyr, acc : (2, N, 3) rad/s, m/s^2 (NaN rows: dropouts)
    axes : (2, 3) joint axis of each sensor
    sigma_acc : (2, N) per-sample std of the gravity residuals (inf: none)
    sigma_hinge : (N,) per-sample std of the hinge residual (inf: none)
    centre : (2, N, 3) or None, joint-centre specific force of each sensor; ``sigma_centre`` (N,)
    R_ref0 : (3, 3) the heading gauge (initial ``R1_0``)
    """

    def __init__(self, t: Array, gyr: Array, acc: Array, axes: Array, sigma_acc: Array, sigma_hinge: Array,
                 centre: Array | None, sigma_centre: Array | None, R_ref0: Array, p: JointGraphParams) -> None:
        self.t, self.gyr, self.acc, self.axes = t, gyr, acc, axes
        self.n = t.size
        self.s = int(p.keyframe_stride)
        self.K = (self.n - 1) // self.s + 1
        self.kf = np.arange(self.n) // self.s
        self.dt = np.r_[0.0, np.diff(t)]
        self.inv_acc = 1.0 / sigma_acc
        self.centre = centre
        self.R_ref0 = R_ref0
        self.p = p
        self.kk = p.k
        self.gvar, self.gapvar = p.gyro_density**2, p.gap_density**2
        self.u = np.broadcast_to(axes[0], (self.n, 3)).copy()
        self.v = np.broadcast_to(axes[1], (self.n, 3)).copy()
        code = robust_code(p.robust)
        #: the factor batches, each evaluated by its own kernel (:mod:`estimators.joint_graph_factors`); a new
        #: factor type is one more entry (any object with ``evaluate(point, ne) -> cost``)
        self.factors: list[JF.FactorBatch] = [JF.GyroBatch(0), JF.GyroBatch(1)]
        self.factors += [JF.GravityBatch(i, self.kf, acc[i], self.inv_acc[i], code, self.kk) for i in range(2)]
        names, us, vs, invs = ["hinge"], [self.u], [self.v], [1.0 / sigma_hinge]
        if centre is not None:
            names.append("centre")
            us.append(centre[0])
            vs.append(centre[1])
            invs.append(1.0 / sigma_centre)
        #: the hinge (and joint-centre) factors, one kernel pass over the samples for both
        self._agree = JF.AgreementBatch(tuple(names), self.kf, np.ascontiguousarray(np.stack(us), dtype=float),
                                        np.ascontiguousarray(np.stack(vs), dtype=float),
                                        np.ascontiguousarray(np.stack(invs), dtype=float), code, self.kk)
        self.factors.append(self._agree)
        #: further factors as rows, ``f(state, jac) -> list of batches`` (e.g. a fixed-lag window's priors);
        #: with any, the heading gauge comes from them and the heading and bias priors are left out
        self.extra: list[Any] = []
        self._cache: tuple[GraphState, NormalEquations, float] | None = None
        self._pre: tuple[bytes, list[tuple[Array, ...]]] | None = None
        #: factor on each sensor's specific force in the joint-centre vectors (gravity magnitudes made equal)
        self.centre_scale = np.ones(2)
        #: accelerometer biases (2, 3) m/s^2 removed from ``acc`` and ``centre`` (:meth:`remove_acc_bias`)
        self.acc_bias = np.zeros((2, 3))
        #: evaluations use a second thread (:attr:`JointGraphParams.threads`, :data:`THREAD_MIN_SAMPLES`)
        self.parallel = p.threads > 1 and self.n >= THREAD_MIN_SAMPLES

    def remove_acc_bias(self, db: Array) -> None:
        """Subtract accelerometer bias increments ``db`` (2, 3) m/s^2 from both sensors' specific forces, in the
        gravity and the joint-centre factors (the latter scaled by :attr:`centre_scale`)."""
        db = np.asarray(db, dtype=float).reshape(2, 3)
        self.acc -= db[:, None, :]
        for b in self.factors:  # the gravity batches may hold copies: point them at the shifted arrays
            if isinstance(b, JF.GravityBatch):
                b.f = np.ascontiguousarray(self.acc[b.sensor])
        if self.centre is not None:
            shift = self.centre_scale[:, None] * db
            self.centre -= shift[:, None, :]
            c = self._agree.names.index("centre")
            self._agree.u[c] -= shift[0]
            self._agree.v[c] -= shift[1]
        self.acc_bias += db
        self._cache = None

    @property
    def inv_hinge(self) -> Array:
        """(N,) inverse std of each sample's hinge residual (0: no factor)."""
        return self._agree.inv_sigma[0]

    @inv_hinge.setter
    def inv_hinge(self, value: Array) -> None:
        self._agree.inv_sigma[0] = value
        self._cache = None

    @property
    def inv_centre(self) -> Array | None:
        """(N,) inverse std of each sample's joint-centre residual (0: no factor), None without the factor."""
        return None if self.centre is None else self._agree.inv_sigma[1]

    @inv_centre.setter
    def inv_centre(self, value: Array) -> None:
        if self.centre is None:
            raise ValueError("JointGraphProblem: no joint-centre factor (built without lever arms)")
        self._agree.inv_sigma[1] = value
        self._cache = None

    # --- evaluation: one list of factor batches for both cost and linearisation ---------------------------------

    def preintegrate(self, b: Array) -> list[tuple[Array, ...]]:
        """Both sensors' :func:`factors.imu.preintegrate` at the biases ``b`` (6,); the last one is kept and
        returned again for the same ``b`` (the density re-estimate and the Estimate follow an evaluation there)."""
        key = np.asarray(b, dtype=float).tobytes()
        if self._pre is not None and self._pre[0] == key:
            return self._pre[1]
        def one(i: int) -> Callable[[], tuple[Array, ...]]:
            return lambda: FI.preintegrate(self.gyr[i], self.dt, b[3 * i:3 * i + 3], self.s, self.gvar, self.gapvar)

        pre = list(pair(one(0), one(1), self.parallel))
        self._pre = (key, pre)
        return pre

    def sample_rotations(self, state: GraphState, pre: list[tuple[Array, ...]]) -> list[Array]:
        """Per-sample orientations (N, 3, 3) of both sensors."""
        return [JF.sample_rotations(state.R, i, self.kf, pre[i][0]) for i in range(2)]

    def _priors(self, state: GraphState, jac: bool) -> list[dict[str, Any]]:
        """The heading gauge on ``R1_0`` and the zero-mean bias prior, as rows."""
        r, J = heading_prior_rows(state.R[0, 0], self.R_ref0, 1.0 / self.p.heading_std)
        rb = (state.b / self.p.bias_std)[None]
        if not jac:
            return [{"r": r[None], "robust": False}, {"r": rb, "robust": False}]
        J0 = np.zeros((1, 1, 6))
        J0[0, 0, :3] = J
        return [{"k": np.zeros(1, dtype=np.int64), "r": r[None], "J0": J0, "robust": False},
                {"k": None, "r": rb, "Jp": np.eye(6)[None] / self.p.bias_std, "robust": False}]

    def batches(self) -> list[JF.FactorBatch]:
        """Every factor batch of the graph: :attr:`factors`, then the priors (or the :attr:`extra` rows)."""
        rows = self.extra if self.extra else [self._priors]
        return self.factors + [JF.RowsBatch(f) for f in rows]

    def evaluate(self, state: GraphState, linearize: bool = True) -> tuple[NormalEquations | None, float]:
        """The robust cost at ``state`` and, with ``linearize``, the normal equations there."""
        point = JF.Point(state=state, pre=self.preintegrate(state.b))
        ne = NormalEquations(self.K, 6, 6) if linearize else None
        side = NormalEquations(self.K, 6, 6) if linearize else None  # the agreement factors', merged after
        rest = [bt for bt in self.batches() if bt is not self._agree]
        agree, costs = pair(lambda: float(self._agree.evaluate(point, side)),
                            lambda: [float(bt.evaluate(point, ne)) for bt in rest], self.parallel)
        if ne is not None:
            ne.merge(side)  # type: ignore[arg-type]
        return ne, sum(costs, agree)

    def cost(self, state: GraphState) -> float:
        # linearised too: LM accepts nearly every step here, and linearize() then reuses it
        ne, c = self.evaluate(state)
        self._cache = (state, ne, c)
        return c

    def cost_only(self, state: GraphState) -> float:
        """The cost alone (the kernels without their Jacobians: 5 against 11 ms at 15,000 samples)."""
        return self.evaluate(state, linearize=False)[1]

    def linearize(self, state: GraphState) -> tuple[NormalEquations, float]:
        cached = self._cache
        self._cache = None
        if cached is not None and cached[0] is state:
            return cached[1], cached[2]
        return self.evaluate(state)  # type: ignore[return-value]

    def retract(self, state: GraphState, dx: Array, dp: Array) -> GraphState:
        return GraphState(R=JF.retract_rotations(state.R, np.ascontiguousarray(dx)), b=state.b + dp)

    # --- the same graph in gtsam ---------------------------------------------------------------------------------

    def solve_gtsam(self, state: GraphState) -> tuple[GraphState, dict[str, Any]]:
        """gtsam's Levenberg-Marquardt on the same graph, the factors calling the same kernels."""
        import gtsam

        X = [lambda k: gtsam.symbol("a", k), lambda k: gtsam.symbol("b", k)]
        B = [gtsam.symbol("c", 0), gtsam.symbol("c", 1)]
        unit = gtsam.noiseModel.Unit.Create(3)
        est = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy}
        robust = unit if self.p.robust == "none" else gtsam.noiseModel.Robust.Create(
            est[self.p.robust].Create(self.kk), unit)
        g = gtsam.NonlinearFactorGraph()
        vals = gtsam.Values()
        s, dt = self.s, self.dt
        for k in range(self.K):
            for i in range(2):
                vals.insert(X[i](k), gtsam.Rot3(state.R[k, i]))
        for i in range(2):
            vals.insert(B[i], state.b[3 * i:3 * i + 3].copy())
            g.add(gtsam.PriorFactorVector(B[i], np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, self.p.bias_std)))
            for k in range(self.K - 1):
                sl = slice(k * s, (k + 1) * s + 1)
                g.add(FI.gyro_custom_factor(X[i](k), X[i](k + 1), B[i], self.gyr[i][sl], dt[sl], self.gvar,
                                            self.gapvar, unit))
        for j in range(self.n):
            k = int(self.kf[j])
            sl = slice(k * s, j + 1)
            for i in range(2):
                if self.inv_acc[i][j] > 0:
                    g.add(FI.gravity_custom_factor(X[i](k), B[i], self.gyr[i][sl], dt[sl], self.acc[i][j],
                                                   1.0 / self.inv_acc[i][j], robust))
            pairs = [(self.u, self.v, self.inv_hinge)]
            if self.centre is not None:
                pairs.append((self.centre[0], self.centre[1], self.inv_centre))
            for u, v, inv in pairs:
                if inv[j] > 0:
                    g.add(FJ.agreement_custom_factor(X[0](k), X[1](k), B[0], B[1], (self.gyr[0][sl], dt[sl]),
                                                     (self.gyr[1][sl], dt[sl]), u[j], v[j], 1.0 / inv[j], robust))
        inv_h = 1.0 / self.p.heading_std

        def heading_error(this: Any, values: Any, jacobians: list | None) -> Array:
            r, J = heading_prior_rows(np.asarray(values.atRot3(this.keys()[0]).matrix()), self.R_ref0, inv_h)
            if jacobians is not None:
                jacobians[0] = J[None]
            return r

        g.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [X[0](0)], heading_error))
        lp = gtsam.LevenbergMarquardtParams()
        lp.setMaxIterations(200)
        lp.setRelativeErrorTol(1e-14)
        lp.setAbsoluteErrorTol(1e-14)
        opt = gtsam.LevenbergMarquardtOptimizer(g, vals, lp)
        res = opt.optimize()
        R = np.array([[res.atRot3(X[i](k)).matrix() for i in range(2)] for k in range(self.K)])
        b = np.concatenate([res.atVector(B[0]), res.atVector(B[1])])
        return GraphState(R=R, b=b), {"iterations": int(opt.iterations()), "cost": float(g.error(res)),
                                      "converged": True, "reason": "gtsam LevenbergMarquardtOptimizer"}


def _fill(q: Array) -> Array:
    """NaN rows of ``q`` (N, 4) replaced by the nearest valid row before (else after)."""
    ok = np.isfinite(q).all(axis=1)
    if ok.all():
        return q
    if not ok.any():
        return np.tile([1.0, 0.0, 0.0, 0.0], (q.shape[0], 1))
    idx = np.where(ok, np.arange(q.shape[0]), -1)
    idx = np.maximum.accumulate(idx)
    first = int(np.flatnonzero(ok)[0])
    idx[idx < 0] = first
    return q[idx]


@numba.njit(cache=True)
def _rotated_difference(q1, u, q2, v):  # pragma: no cover - compiled
    """``R(q1) u - R(q2) v`` (N, 3) of unit quaternions ``q1``, ``q2`` (N, 4) and vectors ``u``, ``v`` (N, 3), by
    :func:`imujoint.scalar.rotate`: bitwise ``imujoint.quat.rotate(q1, u) - imujoint.quat.rotate(q2, v)``."""
    n = q1.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        a0, a1, a2 = rotate(q1[i, 0], q1[i, 1], q1[i, 2], q1[i, 3], u[i, 0], u[i, 1], u[i, 2])
        b0, b1, b2 = rotate(q2[i, 0], q2[i, 1], q2[i, 2], q2[i, 3], v[i, 0], v[i, 1], v[i, 2])
        out[i, 0], out[i, 1], out[i, 2] = a0 - b0, a1 - b1, a2 - b2
    return out


def _hinge_axes(rec: Recording, p: JointGraphParams) -> tuple[Array, Array, dict[str, Any]]:
    """The axes of the hinge factor (identified or the recording's) and how they were chosen."""
    j1, j2 = np.asarray(rec.axis1, dtype=float), np.asarray(rec.axis2, dtype=float)
    if p.axes == "given":
        return j1, j2, {"axes_source": "given"}
    from .axes import estimate_hinge_axes

    try:
        a1, a2, ainfo = estimate_hinge_axes(rec, "gyro")
    except InputError as e:
        return j1, j2, {"axes_source": f"given: the axes are not identifiable ({e})"}
    if ainfo["warnings"]:
        return j1, j2, {"axes_source": "given: the identification warns: " + "; ".join(ainfo["warnings"]),
                        "axes_identified": (a1, a2)}
    unc = float(np.max(ainfo["uncertainty_deg"]))
    if not unc <= p.axes_max_uncertainty:
        return j1, j2, {"axes_source": f"given: the identified axes are too uncertain ({unc:.3g} deg > "
                                       f"axes_max_uncertainty {p.axes_max_uncertainty:g} deg)",
                        "axes_identified": (a1, a2), "axes_uncertainty_deg": ainfo["uncertainty_deg"]}
    if float(a1 @ j1) < 0.0:  # the recording's axes define the angle's sign; the factor is the same either way
        a1, a2 = -a1, -a2
    return a1, a2, {"axes_source": "identified from the gyroscopes (estimators.axes, gyro)",
                    "axes_identified": (a1, a2), "axes_uncertainty_deg": ainfo["uncertainty_deg"]}


def _levers(rec: Recording, p: JointGraphParams) -> tuple[tuple[Array, Array] | None, dict[str, Any]]:
    """The lever arms of the joint-centre factor (or None) and how they were chosen."""
    if p.joint_centre == "off":
        return None, {"levers_source": "off"}
    if p.joint_centre != "estimate":
        if p.lever1 is not None:
            return (np.asarray(p.lever1, dtype=float), np.asarray(p.lever2, dtype=float)), {"levers_source": "given"}
        if "r_12" in rec.meta and "r_21" in rec.meta:
            # rig files: r_12 / r_21 from each sensor to the joint centre, sensor frame (checked on the rig's
            # reference orientations: the joint-centre residual is 0.2 m/s^2 RMS with them, 2-3 with the negatives)
            return (np.asarray(rec.meta["r_12"], dtype=float), np.asarray(rec.meta["r_21"], dtype=float)), \
                {"levers_source": "recording meta r_12, r_21"}
    if p.joint_centre == "on":
        raise InputError("JointGraphSmoother(joint_centre='on') needs lever arms: give lever1 and lever2 (m), "
                         "or a recording whose meta has r_12 and r_21; this one has neither")
    from .joint_centre import estimate_joint_centre

    try:
        r1, r2, jinfo = estimate_joint_centre(rec)
    except InputError as e:
        if p.joint_centre == "estimate":
            raise
        return None, {"levers_source": f"off: lever arms not identifiable ({e})"}
    rel = jinfo["uncertainty"] / np.maximum([np.linalg.norm(r1), np.linalg.norm(r2)], 1e-12)
    worst = float(np.max(rel))
    chosen = {"levers_estimate": (r1, r2), "levers_uncertainty": jinfo["uncertainty"]}
    if "acc_bias1" in jinfo:  # the identification's own (nuisance) biases; the graph estimates its own
        chosen.update(levers_acc_bias=(jinfo["acc_bias1"], jinfo["acc_bias2"]),
                      levers_acc_bias_uncertainty=jinfo["acc_bias_uncertainty"])
    if p.joint_centre == "auto" and not (worst <= p.centre_max_uncertainty):
        chosen["levers_source"] = (f"off: identified lever arms too uncertain (relative uncertainty {worst:.3g} > "
                                   f"centre_max_uncertainty {p.centre_max_uncertainty:g})")
        return None, chosen
    chosen["levers_source"] = "identified from the raw signals (estimators.joint_centre)"
    return (r1, r2), chosen


@numba.njit(cache=True)
def _sample_stds(R, kf, Rs1, Rs2, D1, J1, D2, J2, j2, X, XP, P):  # pragma: no cover - compiled
    """Std (N,) of each sample's relative heading and hinge angle from the marginals (rad).

    Both are linear in ``v = [dR1_k, dR2_k, db1, db2]`` (12) to first order, ``std = sqrt(a^T C a)`` with
    ``C`` the covariance of ``v`` (``X[k]``, ``XP[k]``, ``P``). Relative heading ``e_z^T (R2 - R1)`` turns:
    ``a = [-e_z^T R1_k, e_z^T R2_k, -e_z^T R1_i J1_i, e_z^T R2_i J2_i]``; hinge angle (about ``j2``):
    ``c = [-(D1_i y)^T, (D2_i j2)^T, -(J1_i^T y)^T, (J2_i^T j2)^T]`` with ``y = R1_i^T R2_i j2``.
    """
    n = kf.shape[0]
    out_a = np.empty(n)
    out_c = np.empty(n)
    a = np.empty(12)
    c = np.empty(12)
    y = np.empty(3)
    w = np.empty(3)
    for i in range(n):
        k = kf[i]
        for m in range(3):
            w[m] = Rs2[i, m, 0] * j2[0] + Rs2[i, m, 1] * j2[1] + Rs2[i, m, 2] * j2[2]  # R2_i j2
        for m in range(3):
            y[m] = Rs1[i, 0, m] * w[0] + Rs1[i, 1, m] * w[1] + Rs1[i, 2, m] * w[2]  # R1_i^T R2_i j2
        for m in range(3):
            a[m] = -R[k, 0, 2, m]
            a[3 + m] = R[k, 1, 2, m]
            a[6 + m] = -(Rs1[i, 2, 0] * J1[i, 0, m] + Rs1[i, 2, 1] * J1[i, 1, m] + Rs1[i, 2, 2] * J1[i, 2, m])
            a[9 + m] = Rs2[i, 2, 0] * J2[i, 0, m] + Rs2[i, 2, 1] * J2[i, 1, m] + Rs2[i, 2, 2] * J2[i, 2, m]
            c[m] = -(D1[i, m, 0] * y[0] + D1[i, m, 1] * y[1] + D1[i, m, 2] * y[2])
            c[3 + m] = D2[i, m, 0] * j2[0] + D2[i, m, 1] * j2[1] + D2[i, m, 2] * j2[2]
            c[6 + m] = -(J1[i, 0, m] * y[0] + J1[i, 1, m] * y[1] + J1[i, 2, m] * y[2])
            c[9 + m] = J2[i, 0, m] * j2[0] + J2[i, 1, m] * j2[1] + J2[i, 2, m] * j2[2]
        for v, out in ((a, out_a), (c, out_c)):
            q = 0.0
            for r in range(6):
                sx = 0.0
                for t in range(6):
                    sx += X[k, r, t] * v[t]
                sp = 0.0
                for t in range(6):
                    sp += XP[k, r, t] * v[6 + t]
                q += v[r] * (sx + 2.0 * sp)
            for r in range(6):
                sp = 0.0
                for t in range(6):
                    sp += P[r, t] * v[6 + t]
                q += v[6 + r] * sp
            out[i] = math.sqrt(max(q, 0.0))
    return out_a, out_c


class JointGraphSmoother:
    """Batch smoother of both orientations, both gyroscope biases and the hinge from raw IMU signals.

    ``run(rec)`` needs ``gyr1, gyr2, acc1, acc2, axis1, axis2``, uniformly sampled (NaN rows are
    dropouts, bridged by the gyroscope model). ``quat1, quat2`` are used as initial values where
    present (else computed with ``orientation``). The Estimate: ``quat1``, ``quat2`` the graph's
    orientations in its common frame (heading of sensor 1's initial orientation at the first
    sample), ``angle`` from them, ``delta`` the heading offset such that ``Rz(-delta) quat2_in``
    has the heading the graph gives sensor 2 relative to ``quat1_in`` (as every estimator's),
    ``delta_std`` from the marginals; ``info``: ``angle_std`` (N,) rad, ``bias1``, ``bias2`` (3,)
    rad/s with ``bias_std`` (6,), ``acc_bias1``, ``acc_bias2`` (3,) m/s^2 (with ``acc_bias_std`` (6,) and
    ``acc_bias_source``), ``hinge_density`` (and how it was chosen), ``axes_source`` (and
    ``axes_identified``), ``levers_source`` (and ``levers_estimate``, ``levers_uncertainty`` when
    identified), ``g`` (2,) m/s^2,
    ``iterations``, ``converged``, ``reason``, ``cost``, ``solve_time`` (s).
    """

    name = "graph"
    #: the Recording fields it estimates from (a NaN row in any of them is a dropout for it)
    inputs = ("gyr1", "acc1", "gyr2", "acc2")

    def __init__(self, **params: Any) -> None:
        self.params = JointGraphParams(**params)

    def prepare(self, rec: Recording) -> tuple[JointGraphProblem, GraphState, Recording, dict[str, Any]]:
        """The problem, its initial state, the oriented recording and what was chosen."""
        p = self.params
        if not isinstance(rec, Recording):
            raise InputError(f"JointGraphSmoother: expected an imujoint.Recording, got {type(rec).__name__}")
        rec.require("gyr1", "gyr2", "acc1", "acc2", "axis1", "axis2", who="JointGraphSmoother")
        if rec.n < 2 * p.keyframe_stride:
            raise InputError(f"JointGraphSmoother: expected at least {2 * p.keyframe_stride} samples "
                             f"(two keyframes), got {rec.n}")
        uniform_sample_time(rec.t)
        oriented = rec if rec.quat1 is not None and rec.quat2 is not None else orient(rec, p.orientation)
        gyr = np.stack([rec.gyr1, rec.gyr2])
        acc = np.stack([rec.acc1, rec.acc2])
        # a Recording's rows are all finite or all NaN (it rejects anything else): the first column tells
        fin_g, fin_a = np.isfinite(gyr[:, :, 0]), np.isfinite(acc[:, :, 0])
        for i in range(2):
            if not fin_a[i].any() or not fin_g[i].any():
                raise InputError(f"JointGraphSmoother: sensor {i + 1} has no valid gyroscope or accelerometer row")
        j1, j2, how = _hinge_axes(rec, p)
        # the heading stage of the initial values with the hinge factor's axes
        head = HeadingSmoother(**p.heading).run(with_axes(oriented, j1, j2))
        q1 = _fill(np.asarray(oriented.quat1))
        # Rz(-delta) quat2: the heading smoother's own corrected quat2 wherever its delta is finite
        q2 = _fill(head.quat2 if np.isfinite(head.delta).all() else correct(oriented.quat2, np.nan_to_num(head.delta)))
        dt = median(np.diff(rec.t))
        dts = np.r_[dt, np.diff(rec.t)]
        g = np.array([nanmedian(np.sqrt(a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1] + a[:, 2] * a[:, 2])) for a in acc])
        sig_acc = np.stack([FI.gravity_sigma(acc[i], g[i], dts, p.acc_density) for i in range(2)])
        n = rec.n
        res = _rotated_difference(q1, np.broadcast_to(j1, (n, 3)), q2, np.broadcast_to(j2, (n, 3)))
        raw_ok = fin_g.all(axis=0) & fin_a.all(axis=0)
        valid = raw_ok & np.isfinite(oriented.quat1[:, 0]) & np.isfinite(oriented.quat2[:, 0])
        chosen: dict[str, Any] = {"g": g, **how}
        if p.hinge_density is None:
            dens, std, tau = FJ.residual_density(np.where(valid[:, None], res, np.nan), dt)
            chosen.update(hinge_density=dens * p.hinge_scale, hinge_residual_std=std, hinge_residual_tau=tau,
                          hinge_density_source="estimated from the initial hinge residual")
        else:
            chosen.update(hinge_density=float(p.hinge_density), hinge_density_source="given")
        sig_h = np.where(raw_ok, chosen["hinge_density"] / np.sqrt(dts), np.inf)
        levers, how = _levers(rec, p)
        chosen.update(how)
        chosen.update(acc_bias1=np.zeros(3), acc_bias2=np.zeros(3), acc_bias_source=(
            "off" if p.acc_bias == "off" else "off: no joint-centre factor" if levers is None
            else "estimated from the joint-centre residual (estimators.acc_bias)"))
        centre = sig_c = None
        if levers is not None:
            scale = g.mean() / g  # both sensors' gravity magnitudes made equal
            centre = np.stack([FJ.joint_centre_vectors(gyr[i], acc[i] * scale[i], levers[i], rec.t) for i in range(2)])
            ok = np.isfinite(centre).all(axis=2).all(axis=0)
            if p.centre_density is None:
                cres = _rotated_difference(q1, centre[0], q2, centre[1])
                cd, cstd, ctau = FJ.residual_density(np.where((ok & valid)[:, None], cres, np.nan), dt, dof=3)
                chosen.update(centre_density=cd, centre_residual_std=cstd, centre_residual_tau=ctau)
            else:
                chosen["centre_density"] = float(p.centre_density)
            centre = np.where(ok[None, :, None], centre, 0.0)
            sig_c = np.where(ok, chosen["centre_density"] / np.sqrt(dts), np.inf)
            chosen["levers"] = levers
        acc0 = np.where(np.isfinite(acc), acc, 0.0)
        gyr0 = np.where(np.isfinite(gyr).all(axis=2, keepdims=True), gyr, np.nan)
        kf = np.arange(0, rec.n, p.keyframe_stride)
        R0 = np.stack([Q.to_matrix(q1[kf]), Q.to_matrix(q2[kf])], axis=1)
        b0 = np.zeros(6)
        for i, bb in enumerate((oriented.bias1, oriented.bias2)):
            if bb is not None and np.isfinite(bb).any():
                b0[3 * i:3 * i + 3] = [nanmedian(bb[:, c]) for c in range(3)]
        prob = JointGraphProblem(rec.t, gyr0, acc0, np.stack([j1, j2]), sig_acc, sig_h, centre, sig_c, R0[0, 0], p)
        if levers is not None:
            prob.centre_scale = scale
        chosen["heading_estimate"] = head
        return prob, GraphState(R=R0, b=b0), oriented, chosen

    @checked_run
    def run(self, rec: Recording) -> Estimate:
        t0 = time.perf_counter()
        p = self.params
        prob, x0, oriented, chosen = self.prepare(rec)
        t_init = time.perf_counter() - t0
        if p.solver == "gtsam":
            x, sinfo = prob.solve_gtsam(x0)
            ne, _ = prob.linearize(x)
        else:
            x = x0
            for _ in range(p.density_rounds):  # a few iterations suffice to re-estimate the densities
                x, _ = optimize(prob, x, max_iter=min(p.round_iterations, p.max_iter), tol=p.tol, method="lm",
                                initial_damping=_INITIAL_DAMPING, model_rtol=p.cost_rtol, linearize_last=False)
                self._reestimate(prob, x, chosen)
            x, ne, sinfo = self._solve(prob, x)
        return self._estimate(rec, oriented, prob, x, ne, chosen, sinfo, t0, t_init)

    def _solve(self, prob: JointGraphProblem, x: GraphState) -> tuple[GraphState, NormalEquations, dict[str, Any]]:
        """:func:`estimators.graph.optimize` to convergence (``tol`` or the ``cost_rtol`` rule)."""
        p = self.params
        x, oi = optimize(prob, x, max_iter=p.max_iter, tol=p.tol, method="lm", initial_damping=_INITIAL_DAMPING,
                         cost_rtol=p.cost_rtol, cost_window=_COST_WINDOW, model_rtol=p.cost_rtol)
        return x, oi.normal_equations, {"iterations": oi.iterations, "converged": oi.converged, "reason": oi.reason,
                                        "cost": oi.cost, "cost_history": oi.cost_history}

    def _reestimate(self, prob: JointGraphProblem, x: GraphState, chosen: dict[str, Any]) -> None:
        """The estimated densities again, from the residuals at ``x`` (in place on ``prob`` and ``chosen``)."""
        p = self.params
        Rs = prob.sample_rotations(x, prob.preintegrate(x.b))
        if prob.centre is not None and p.acc_bias == "estimate":
            db1, db2, cov = fit_acc_bias(Rs[0], prob.centre[0], Rs[1], prob.centre[1], prob.inv_centre,
                                         prob.centre_scale, axes=prob.axes, current=prob.acc_bias.ravel(),
                                         robust=p.robust, k=p.k)
            prob.remove_acc_bias(np.stack([db1, db2]))
            chosen.update(acc_bias1=prob.acc_bias[0].copy(), acc_bias2=prob.acc_bias[1].copy(),
                          acc_bias_std=np.sqrt(np.diag(cov)))
        dt = float(np.median(prob.dt[1:]))
        sq = np.sqrt(np.r_[dt, prob.dt[1:]])
        pairs = [("hinge", p.hinge_density, prob.u, prob.v, 2)]
        if prob.centre is not None:
            pairs.append(("centre", p.centre_density, prob.centre[0], prob.centre[1], 3))
        for name, given, u, v, dof in pairs:
            if given is not None:
                continue
            inv = prob.inv_hinge if name == "hinge" else prob.inv_centre
            res = JF.rotated_difference(Rs[0], u, Rs[1], v)
            dens = FJ.residual_density(np.where((inv > 0)[:, None], res, np.nan), dt, dof=dof)[0]
            dens *= p.hinge_scale if name == "hinge" else 1.0
            new = np.where(inv > 0, sq / dens, 0.0)
            if name == "hinge":
                prob.inv_hinge = new
            else:
                prob.inv_centre = new
            chosen[f"{name}_density"] = dens

    def _estimate(self, rec: Recording, oriented: Recording, prob: JointGraphProblem, x: GraphState,
                  ne: NormalEquations, chosen: dict[str, Any], sinfo: dict[str, Any], t0: float,
                  t_init: float) -> Estimate:
        pre = prob.preintegrate(x.b)
        Rs = prob.sample_rotations(x, pre)
        q1g, q2g = Q.from_matrix(Rs[0]), Q.from_matrix(Rs[1])
        j1, j2 = np.asarray(rec.axis1), np.asarray(rec.axis2)
        angle = joint_angle(q1g, q2g, j1, j2)
        delta = Q.wrap_to_pi(heading_difference(q1g, oriented.quat1) - heading_difference(q2g, oriented.quat2))
        cov = ne.marginals()
        delta_std, angle_std = _sample_stds(x.R, prob.kf, Rs[0], Rs[1], pre[0][0], pre[0][1], pre[1][0], pre[1][1],
                                            np.asarray(j2, dtype=float), cov.x, cov.xp, cov.p)
        bias_std = np.sqrt(np.diag(cov.p))
        info = {"method": self.name, "params": dataclasses.asdict(self.params), **sinfo,
                "bias1": x.b[:3].copy(), "bias2": x.b[3:].copy(), "bias_std": bias_std, "angle_std": angle_std,
                **{k: v for k, v in chosen.items()}, "keyframes": prob.K, "init_time": t_init,
                "solve_time": time.perf_counter() - t0}
        return Estimate(t=rec.t, angle=angle, delta=delta, quat1=q1g, quat2=q2g, delta_std=delta_std, info=info)
