"""Fixed-lag (moving-horizon) raw-IMU joint graph: the factors of :class:`JointGraphSmoother`, online.

At every keyframe (every ``keyframe_stride`` samples) the window of the last ``lag`` seconds of
keyframes is solved with the same problem (:class:`~estimators.joint_graph.JointGraphProblem`,
Levenberg-Marquardt on the graph core), warm-started from the previous solution; a new keyframe
starts from the previous one turned by the integrated gyroscope. Keyframes leaving the window are
marginalised into a Gaussian prior on the window's first keyframe (both rotations,
:func:`factors.prior.rotation_prior_rows`) and on the biases, with the marginal covariances of the
previous solve (their cross-covariance is dropped, a conservative approximation). Each sample's
estimate is its keyframe's latest solution times the gyroscope integrated since it: the newest
sample's estimate uses no future data (``lag`` only sets how much past is re-solved).

Joint axes and lever arms, causal: the hinge factor uses ``hinge_axes`` when given (e.g. identified
offline on a calibration recording of the same mounting with :func:`estimators.estimate_hinge_axes`),
else the axes passed to ``reset``; with ``identify_axes``, once ``calibration`` seconds of samples
exist, the axes identified from those samples alone (the batch graph's rule, ``JointGraphParams.axes``,
``axes_max_uncertainty``) from there on. Lever arms: given (``graph`` ``lever1``/``lever2``,
``reset``, or the recording's ``meta`` in ``run``) from the start, else identified from the
calibration window (:func:`estimators.joint_centre.estimate_joint_centre`, the batch graph's rule
``joint_centre``, ``centre_max_uncertainty``); no joint-centre factor before. The angle is always
computed with the axes passed to ``reset`` (they define it).

Online parameters: ``g`` is each sensor's running median ``|f|`` (over the first 60 s, then kept);
the hinge density starts at ``hinge_density0`` (the joint-centre density at 10 times that, m/s^2
sqrt(s)) and, each time ``density_history`` seconds of samples have left the window, becomes the density
of their final residuals (:func:`factors.joint.residual_density`, the batch graph's estimator, causal),
for ``density_rounds`` rounds of the graph parameters (2), counted again after the calibration window.
The first sample with all four signals valid starts the graph: inclinations from the accelerometers,
sensor 2's heading such that the joint axes agree horizontally; earlier samples give NaN.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from factors import imu as FI
from factors import joint as FJ
from factors import so3
from factors.prior import rotation_prior_rows
from imujoint import Estimate, Recording
from imujoint import quat as Q
from imujoint.angles import axis_to_z, hinge_angle_eq13
from imujoint.orientation import heading_difference
from imujoint.recording import InputError

from .base import check_params_field, check_step_time, checked_run, step_gyr
from .graph import optimize
from .joint_graph import _INITIAL_DAMPING, GraphState, JointGraphParams, JointGraphProblem, _hinge_axes, _levers

__all__ = ["JointGraphFixedLagParams", "JointGraphFixedLag", "JointGraphStep"]

Array = NDArray[np.float64]
_EZ = np.array([0.0, 0.0, 1.0])
#: Iterations over which the ``cost_rtol`` rule averages (the batch graph averages over 3: a cold start that
#: converges linearly; a warm-started window converges in one or two iterations, each judged on its own)
_COST_WINDOW = 1
#: Damping (relative to diag H, as the optimiser's) of the marginals when the window's matrix is not positive definite
_SLIDE_DAMPING = 1e-9


def _information_sqrt(C: Array) -> Array:
    """``L`` with ``L^T L = C^-1`` for a covariance ``C`` (d, d): from its eigendecomposition (symmetrised),
    eigenvalues floored at ``1e-15`` of the largest (a numerically singular direction keeps a tiny, finite
    information instead of failing the Cholesky factorisation of ``inv(C)``)."""
    lam, V = np.linalg.eigh(0.5 * (C + C.T))
    lam = np.maximum(lam, 1e-15 * max(float(lam[-1]), 1e-300))
    return (V / np.sqrt(lam)).T


#: Samples per keyframe online: 5, half the batch graph's. The newest samples between two keyframes get the
#: last window's solution carried forward by the gyroscope, without their own accelerometer and hinge rows; at 10
#: (0.1 s at 100 Hz) a simulated knee lost 0.05-0.4 deg against 5 (tests/test_joint_graph_fixed_lag.py).
ONLINE_KEYFRAME_STRIDE = 5


@dataclass(frozen=True, kw_only=True)
class JointGraphFixedLagParams:
    """Parameters of :class:`JointGraphFixedLag`.

    Attributes
    ----------
    lag : float, s
        Length of the re-solved window. Default 2.
    iterations : int
        Largest number of Levenberg-Marquardt iterations per window solve (warm-started; it stops
        earlier by the batch graph's rules ``tol`` and ``cost_rtol``, the latter judged per
        iteration). Default 3.
    hinge_axes : ((3,), (3,)) or None
        Axes of the hinge factor in the sensor frames, e.g. identified offline on a calibration
        recording of the same mounting (:func:`estimators.estimate_hinge_axes`); None (default): the
        axes of ``reset`` (with ``identify_axes`` replaced by those identified from the calibration
        window).
    calibration : float, s
        Length of the initial calibration window from which the lever arms (unless given) and, with
        ``identify_axes``, the hinge axes (unless given) are identified, once, causally; 0: none.
        Default 30.
    identify_axes : bool
        Identify the hinge factor's axes from the calibration window (the batch graph's rule,
        ``graph`` ``axes`` and ``axes_max_uncertainty``). Default False, by measurement on the rig
        (docs/joint_graph.md): identified axes gain 0.02-0.10 deg on four trials, but the hinge
        density then estimated online from the calm first minutes is 5x stiffer and costs the fifth
        0.4 deg (mean 0.52-0.53 against 0.47 deg with the given axes).
    hinge_density0 : float, sqrt(s)
        Hinge density until enough history exists to estimate it. Default 1e-2.
    density_history : float, s
        Seconds of final residuals each round of the density estimates uses. Default 10.
    graph : dict
        Parameters of the factors (:class:`~estimators.joint_graph.JointGraphParams`: densities,
        ``keyframe_stride``, robust loss, lever arms ...). ``hinge_density`` given there is used as is.
        ``keyframe_stride`` defaults to :data:`ONLINE_KEYFRAME_STRIDE` here.
    """

    lag: float = 2.0
    iterations: int = 3
    hinge_axes: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    calibration: float = 30.0
    identify_axes: bool = False
    hinge_density0: float = 1e-2
    density_history: float = 10.0
    graph: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_params_field("lag", self.lag, 0.0, math.inf)
        check_params_field("hinge_density0", self.hinge_density0, 0.0, math.inf)
        check_params_field("density_history", self.density_history, 0.0, math.inf)
        check_params_field("calibration", self.calibration, 0.0, math.inf, lo_open=False)
        if not isinstance(self.identify_axes, bool):
            raise ValueError(f"invalid identify_axes={self.identify_axes!r} (valid: True or False)")
        if self.hinge_axes is not None:
            a = np.asarray(self.hinge_axes, dtype=float) if not isinstance(self.hinge_axes, str) else np.zeros(0)
            if a.shape != (2, 3) or not np.isfinite(a).all() or not (np.linalg.norm(a, axis=1) > 0).all():
                raise ValueError(f"invalid hinge_axes={self.hinge_axes!r} (valid: None or two non-zero 3-vectors)")
        if not (isinstance(self.iterations, int) and not isinstance(self.iterations, bool)) or self.iterations < 1:
            raise ValueError(f"invalid iterations={self.iterations!r} (valid: integer >= 1)")
        if not isinstance(self.graph, dict):
            raise ValueError(f"invalid graph={self.graph!r} (valid: a dict of JointGraphParams fields)")
        JointGraphParams(**self.graph)


@dataclass(frozen=True)
class JointGraphStep:
    """Output of one :meth:`JointGraphFixedLag.step`: time (s), hinge angle (rad), both orientations (4,)."""

    t: float
    angle: float
    quat1: Array
    quat2: Array


def _initial_rotations(f1: Array, f2: Array, j1: Array, j2: Array) -> tuple[Array, Array]:
    """Inclinations from the accelerometers, heading 0 for sensor 1; sensor 2 turned so the axes agree horizontally."""
    q1 = Q.from_two_vectors(f1, _EZ)
    q2 = Q.from_two_vectors(f2, _EZ)
    a, b = Q.rotate(q1, j1), Q.rotate(q2, j2)
    d = math.atan2(b[1], b[0]) - math.atan2(a[1], a[0]) if np.hypot(a[0], a[1]) * np.hypot(b[0], b[1]) > 1e-6 \
        else 0.0
    return Q.to_matrix(q1), Q.to_matrix(Q.mul(Q.rot_z(-d), q2))


class JointGraphFixedLag:
    """Online fixed-lag raw-IMU joint graph (``--method graph_mhe``).

    ``reset(axis1, axis2, lever1=None, lever2=None)``, then ``step(t, gyr1, acc1, gyr2, acc2)`` per
    sample (rad/s, m/s^2; a NaN row is a dropout) returns a :class:`JointGraphStep` for that sample.
    ``run(rec)`` resets and steps through a recording (so ``run`` equals ``step`` to the last bit); its
    Estimate: ``angle``, ``quat1``, ``quat2`` the newest-sample estimates, ``delta`` against the
    recording's ``quat1``/``quat2`` where present (else NaN), ``info``: ``bias1``, ``bias2`` (final),
    ``hinge_density`` (final), ``solves``, ``iterations`` (total), ``axes_source``, ``hinge_axes``,
    ``levers_source``, ``levers`` (:meth:`sources`), ``solve_time``.

    Examples
    --------
    Axes and lever arms identified offline on a calibration recording of the same mounting, then used
    online (``step`` per sample, or ``run``):

    >>> from estimators import estimate_hinge_axes                                   # doctest: +SKIP
    >>> from estimators.joint_centre import estimate_joint_centre                    # doctest: +SKIP
    >>> a1, a2, _ = estimate_hinge_axes(calib, "gyro")                               # doctest: +SKIP
    >>> r1, r2, _ = estimate_joint_centre(calib, axes=(a1, a2))                      # doctest: +SKIP
    >>> f = JointGraphFixedLag(lag=2.0, hinge_axes=(tuple(a1), tuple(a2)),
    ...                        graph={"lever1": tuple(r1), "lever2": tuple(r2)})     # doctest: +SKIP
    >>> f.reset(rec.axis1, rec.axis2)                                                # doctest: +SKIP
    >>> out = f.step(t, gyr1, acc1, gyr2, acc2)   # out.angle, out.quat1, out.quat2  # doctest: +SKIP
    """

    name = "graph_mhe"
    #: the Recording fields it estimates from (a NaN row in any of them is a dropout for it)
    inputs = ("gyr1", "acc1", "gyr2", "acc2")

    def __init__(self, **params: Any) -> None:
        self.params = JointGraphFixedLagParams(**params)
        self.gp = JointGraphParams(**{"keyframe_stride": ONLINE_KEYFRAME_STRIDE, **self.params.graph})
        self._axes: Array | None = None

    # --- state ---------------------------------------------------------------------------------------------------

    def reset(self, axis1: ArrayLike, axis2: ArrayLike, lever1: ArrayLike | None = None,
              lever2: ArrayLike | None = None) -> None:
        """Start a new recording with the joint axes (3,) that define the angle and, optionally, the lever
        arms (3,) m (``graph``'s ``lever1``/``lever2`` take precedence; ignored with ``joint_centre`` "off"
        or "estimate")."""
        a = [np.asarray(x, dtype=float).reshape(3) for x in (axis1, axis2)]
        self._axes = np.stack([v / np.linalg.norm(v) for v in a])
        self._seg = [axis_to_z(self._axes[0]), axis_to_z(self._axes[1])]
        gp, pp = self.gp, self.params
        #: the hinge factor's axes (the angle's unless given or identified)
        self._haxes = self._axes.copy() if pp.hinge_axes is None else \
            np.stack([np.asarray(v, dtype=float) / np.linalg.norm(v) for v in pp.hinge_axes])
        self._how: dict[str, Any] = {"axes_source": "given (hinge_axes)" if pp.hinge_axes is not None else
                                     "given (reset)"}
        lv = (gp.lever1, gp.lever2) if gp.lever1 is not None else (lever1, lever2)
        if (lv[0] is None) != (lv[1] is None):
            raise InputError("JointGraphFixedLag.reset: give both lever arms or neither")
        self._levers = None
        if gp.joint_centre not in ("off", "estimate") and lv[0] is not None:
            self._levers = np.stack([np.asarray(v, dtype=float).reshape(3) for v in lv])
            self._how["levers_source"] = "given"
        elif gp.joint_centre == "off":
            self._how["levers_source"] = "off"
        elif pp.calibration > 0:
            self._how["levers_source"] = "none yet (the calibration window identifies them)"
        elif gp.joint_centre in ("on", "estimate"):
            raise InputError(f'JointGraphFixedLag(joint_centre="{gp.joint_centre}") needs '
                             + ("lever arms: give lever1 and lever2 (m) or a calibration window"
                                if gp.joint_centre == "on" else "a calibration window (calibration > 0 s)"))
        else:
            self._how["levers_source"] = "off: no lever arms given and no calibration window"
        self._calibrate_axes = pp.calibration > 0 and pp.hinge_axes is None and pp.identify_axes
        self._calibrate_levers = pp.calibration > 0 and self._levers is None and gp.joint_centre != "off"
        self._n = 0  # samples stored
        self._tb = np.empty(1024)
        self._gb = np.empty((1024, 2, 3))
        self._ab = np.empty((1024, 2, 3))
        self._Rcur = np.eye(3)[None].repeat(2, axis=0)  # the newest sample's rotations
        self._start: int | None = None  # first sample of the graph (all four signals valid)
        self._w0 = 0  # first sample (a keyframe) of the window, counted from _start
        self._R: list[Array] = []  # keyframe rotations (2, 3, 3) of the window
        self._b = np.zeros(6)
        self._prior: tuple[Array, Array, Array, Array] | None = None
        self._fnorm: list[list[float]] = [[], []]
        self._g = np.array([9.81, 9.81])
        self._hinge = self.params.hinge_density0 if self.gp.hinge_density is None else float(self.gp.hinge_density)
        self._centre = self.gp.centre_density if self.gp.centre_density is not None else self.params.hinge_density0 * 10
        self._hist: list[Array] = []
        self._chist: list[Array] = []
        self._rounds = 0  # density rounds done
        self._solves = 0
        self._regularised = 0
        self._iterations = 0
        self._last: tuple[JointGraphProblem, GraphState] | None = None
        self._last_t: float | None = None

    def _append(self, t: float, w: list[Array], f: list[Array]) -> None:
        if self._n == self._tb.size:  # grow the buffers by doubling
            self._tb = np.r_[self._tb, np.empty(self._n)]
            self._gb = np.concatenate([self._gb, np.empty_like(self._gb)])
            self._ab = np.concatenate([self._ab, np.empty_like(self._ab)])
        k = self._n
        self._tb[k] = t
        self._gb[k, 0], self._gb[k, 1] = w
        self._ab[k, 0], self._ab[k, 1] = f
        self._n += 1

    def _g_update(self, i: int, f: Array) -> None:
        if self._tb[self._n - 1] - self._tb[0] <= 60.0 and np.isfinite(f[0]):
            self._fnorm[i].append(float(np.linalg.norm(f)))
            self._g[i] = float(np.median(self._fnorm[i]))

    # --- one sample ----------------------------------------------------------------------------------------------

    def step(self, t: float, gyr1: ArrayLike, acc1: ArrayLike, gyr2: ArrayLike, acc2: ArrayLike) -> JointGraphStep:
        """Add one sample; the estimate of that sample."""
        if self._axes is None:
            raise InputError("JointGraphFixedLag.step: call reset(axis1, axis2) first (run(rec) does)")
        who = "JointGraphFixedLag.step"
        tt = check_step_time(who, t, self._last_t)
        w = [step_gyr(who, "gyr1", gyr1), step_gyr(who, "gyr2", gyr2)]
        f = [step_gyr(who, "acc1", acc1), step_gyr(who, "acc2", acc2)]
        self._last_t = tt
        self._append(tt, w, f)
        for i in range(2):
            self._g_update(i, f[i])
        nan = JointGraphStep(t=tt, angle=math.nan, quat1=np.full(4, np.nan), quat2=np.full(4, np.nan))
        if self._start is None:
            if not all(np.isfinite(x[0]) for x in (*w, *f)):
                return nan
            self._start = self._n - 1
            R1, R2 = _initial_rotations(f[0], f[1], self._haxes[0], self._haxes[1])
            self._R = [np.stack([R1, R2])]
            self._b = np.zeros(6)
            self._Rcur = self._R[0].copy()
            return self._output(tt)
        i = self._n - 1 - self._start  # sample index in the graph
        s = self.gp.keyframe_stride
        if i % s == 0:
            due = tt - self._tb[self._start] >= self.params.calibration
            if (self._calibrate_axes or self._calibrate_levers) and due:
                self._calibrate()
            self._solve(i)
            self._Rcur = self._R[-1].copy()
        else:  # the newest sample: its keyframe's solution turned by the gyroscope since (held over dropouts)
            k = self._n - 1
            for j in range(2):
                wj = self._gb[k, j]
                if not np.isfinite(wj[0]):
                    back = self._gb[self._start:k, j]
                    fin = np.flatnonzero(np.isfinite(back[:, 0]))
                    wj = back[fin[-1]] if fin.size else np.zeros(3)
                E = so3.exp((wj - self._b[3 * j:3 * j + 3]) * (self._tb[k] - self._tb[k - 1]))
                self._Rcur[j] = self._Rcur[j] @ E
        return self._output(tt)

    def _calibrate(self) -> None:
        """Axes and lever arms identified from the samples so far (once), by the batch graph's rules."""
        a = self._start
        rec = Recording(t=self._tb[a:self._n].copy(), gyr1=self._gb[a:self._n, 0], gyr2=self._gb[a:self._n, 1],
                        acc1=self._ab[a:self._n, 0], acc2=self._ab[a:self._n, 1], axis1=self._axes[0],
                        axis2=self._axes[1])
        tag = f" (calibration window, first {rec.t[-1] - rec.t[0]:.3g} s)"
        if self._calibrate_axes:
            j1, j2, how = _hinge_axes(rec, self.gp)
            self._haxes = np.stack([j1, j2])
            self._how.update(how)
            self._how["axes_source"] += tag
        if self._calibrate_levers:
            gp = self.gp if self.gp.joint_centre != "on" else dataclasses.replace(self.gp, joint_centre="estimate")
            levers, how = _levers(rec.replace(axis1=self._haxes[0], axis2=self._haxes[1]), gp)
            self._how.update(how)
            self._how["levers_source"] += tag
            if levers is not None:
                self._levers = np.stack(levers)
        self._calibrate_axes = self._calibrate_levers = False
        self._hist, self._chist, self._rounds = [], [], 0  # the densities again, for the new factors

    def _window_arrays(self, i: int) -> tuple[Array, Array, Array]:
        a, b = self._start + self._w0, self._start + i + 1
        return (self._tb[a:b].copy(), np.ascontiguousarray(self._gb[a:b].transpose(1, 0, 2)),
                np.ascontiguousarray(self._ab[a:b].transpose(1, 0, 2)))

    def _problem(self, t: Array, gyr: Array, acc: Array) -> JointGraphProblem:
        gp = self.gp
        dt = np.r_[t[1] - t[0] if t.size > 1 else 0.01, np.diff(t)]
        sig_acc = np.stack([FI.gravity_sigma(acc[i], self._g[i], dt, gp.acc_density) for i in range(2)])
        ok = np.isfinite(gyr).all(axis=2).all(axis=0) & np.isfinite(acc).all(axis=2).all(axis=0)
        sig_h = np.where(ok, self._hinge / np.sqrt(dt), np.inf)
        centre = sig_c = None
        if self._levers is not None:
            scale = self._g.mean() / self._g
            centre = np.stack([FJ.joint_centre_vectors(gyr[i], acc[i] * scale[i], self._levers[i], t)
                               for i in range(2)])
            okc = np.isfinite(centre).all(axis=2).all(axis=0)
            centre = np.where(okc[None, :, None], centre, 0.0)
            sig_c = np.where(okc, self._centre / np.sqrt(dt), np.inf)
        acc0 = np.where(np.isfinite(acc), acc, 0.0)
        prob = JointGraphProblem(t, gyr, acc0, self._haxes, sig_acc, sig_h, centre, sig_c, self._R[0][0], gp)
        if self._prior is not None:
            Rp, Lt, bp, Lb = self._prior

            def priors(state: GraphState, jac: bool) -> list[dict[str, Any]]:
                r, J = rotation_prior_rows(np.ascontiguousarray(state.R[0]), Rp, Lt)
                rb = Lb @ (state.b - bp)
                if not jac:
                    return [{"r": r[None], "robust": False}, {"r": rb[None], "robust": False}]
                return [{"k": np.zeros(1, dtype=np.int64), "r": r[None], "J0": J[None], "robust": False},
                        {"k": None, "r": rb[None], "Jp": Lb[None], "robust": False}]

            prob.extra.append(priors)
        return prob

    def _solve(self, i: int) -> None:
        s = self.gp.keyframe_stride
        t, gyr, acc = self._window_arrays(i)
        # the new keyframe: the previous one turned by the gyroscope integrated at the current bias
        seg = slice(i - s - self._w0, i - self._w0 + 1)
        new = np.stack([self._R[-1][j] @ FI.segment(np.ascontiguousarray(gyr[j][seg]), np.r_[0.0, np.diff(t[seg])],
                                                    self._b[3 * j:3 * j + 3], 0.0, 0.0)[0] for j in range(2)])
        self._R.append(new)
        prob = self._problem(t, gyr, acc)
        x, oi = optimize(prob, GraphState(R=np.stack(self._R), b=self._b.copy()), max_iter=self.params.iterations,
                         tol=self.gp.tol, method="lm", initial_damping=_INITIAL_DAMPING, cost_rtol=self.gp.cost_rtol,
                         cost_window=_COST_WINDOW)
        self._R = list(x.R)
        self._b = x.b.copy()
        self._solves += 1
        self._iterations += oi.iterations
        self._last = (prob, x)
        keep = int(math.ceil(self.params.lag / max(float(np.median(np.diff(t))), 1e-9) / s)) + 1
        if len(self._R) > keep:
            self._slide(prob, x, oi.normal_equations, len(self._R) - keep)

    def _slide(self, prob: JointGraphProblem, x: GraphState, ne: Any, drop: int) -> None:
        """Drop the oldest ``drop`` keyframes; their information goes into the prior on the new first one."""
        s = self.gp.keyframe_stride
        try:
            cov = ne.marginals()
        except np.linalg.LinAlgError:
            # the window's information matrix is not numerically positive definite (a direction no factor of the
            # window constrains, e.g. the common heading over long dropouts at a low rate): the marginals of the
            # slightly damped matrix, counted in info["regularised_slides"]
            cov = ne.marginals(damping=_SLIDE_DAMPING)
            self._regularised += 1
        Lt = _information_sqrt(cov.x[drop])
        Lb = _information_sqrt(cov.p)
        self._prior = (np.ascontiguousarray(x.R[drop]), Lt, x.b.copy(), Lb)
        # final residuals of the dropped samples, for the causal density estimate
        n_drop = drop * s
        pre = prob.preintegrate(x.b)
        Rs = prob.sample_rotations(x, pre)
        ok = prob.inv_hinge[:n_drop] > 0
        res = Rs[0][:n_drop] @ self._haxes[0] - Rs[1][:n_drop] @ self._haxes[1]
        self._hist.append(np.where(ok[:, None], res, np.nan))
        if prob.centre is not None:
            okc = prob.inv_centre[:n_drop] > 0
            cres = np.einsum("nij,nj->ni", Rs[0][:n_drop], prob.centre[0][:n_drop]) \
                - np.einsum("nij,nj->ni", Rs[1][:n_drop], prob.centre[1][:n_drop])
            self._chist.append(np.where(okc[:, None], cres, np.nan))
        dt = float(np.median(np.diff(prob.t)))
        self._density_round(dt)
        self._R = self._R[drop:]
        self._w0 += n_drop

    def sources(self) -> dict[str, Any]:
        """How the hinge factor's axes and the lever arms were chosen so far (``axes_source``, ``hinge_axes``,
        ``levers_source``, ``levers``, and what the calibration window identified)."""
        if self._axes is None:
            raise InputError("JointGraphFixedLag.sources: call reset(axis1, axis2) first (run(rec) does)")
        return {**self._how, "hinge_axes": self._haxes.copy(),
                "levers": None if self._levers is None else self._levers.copy()}

    def window_estimate(self) -> dict[str, Array]:
        """The latest window solution, every sample from the window's first keyframe to its newest: ``t`` (M,) s,
        ``quat1``, ``quat2`` (M, 4), ``angle`` (M,) rad: the smoothed estimates (each sample with up to ``lag``
        s of later data), against the newest-sample estimates of :meth:`step`. Empty before the first solve."""
        if self._last is None:
            return {"t": np.zeros(0), "quat1": np.zeros((0, 4)), "quat2": np.zeros((0, 4)), "angle": np.zeros(0)}
        prob, x = self._last
        Rs = prob.sample_rotations(x, prob.preintegrate(x.b))
        q1, q2 = Q.from_matrix(Rs[0]), Q.from_matrix(Rs[1])
        ang = hinge_angle_eq13(Q.mul(Q.conj(Q.mul(q1, self._seg[0])), Q.mul(q2, self._seg[1])))
        return {"t": prob.t.copy(), "quat1": q1, "quat2": q2, "angle": np.asarray(ang, dtype=float)}

    def _density_round(self, dt: float) -> None:
        """One more round of the estimated densities once ``density_history`` s of final residuals exist.

        As the batch graph's ``density_rounds``: each round from the residuals of solves made with the
        previous round's densities (the history is cleared after each), at most ``density_rounds`` rounds
        (after which the densities stay). Re-estimating without end would feed the densities back into
        themselves: the residuals of a stiffer hinge are smaller, and on the rig (data_1D_05) the hinge density
        fell to 1e-4 sqrt(s), 40x below the batch graph's estimate, and the error doubled.
        """
        if self._rounds >= self.gp.density_rounds or not self._hist:
            return
        hist = np.concatenate(self._hist)
        if hist.shape[0] * dt < self.params.density_history or np.isfinite(hist).all(axis=1).sum() < 10:
            return
        if self.gp.hinge_density is None:
            self._hinge = FJ.residual_density(hist, dt)[0] * self.gp.hinge_scale
        if self._chist and self.gp.centre_density is None:
            ch = np.concatenate(self._chist)
            if np.isfinite(ch).all(axis=1).sum() >= 10:
                self._centre = FJ.residual_density(ch, dt, dof=3)[0]
        self._rounds += 1
        self._hist, self._chist = [], []

    def _output(self, tt: float) -> JointGraphStep:
        q1, q2 = Q.from_matrix(self._Rcur[0]), Q.from_matrix(self._Rcur[1])
        # joint_angle with the segment rotations computed once in reset
        ang = float(hinge_angle_eq13(Q.mul(Q.conj(Q.mul(q1, self._seg[0])), Q.mul(q2, self._seg[1]))))
        return JointGraphStep(t=tt, angle=ang, quat1=q1, quat2=q2)

    # --- batch ---------------------------------------------------------------------------------------------------

    @checked_run
    def run(self, rec: Recording) -> Estimate:
        t0 = time.perf_counter()
        if not isinstance(rec, Recording):
            raise InputError(f"JointGraphFixedLag: expected an imujoint.Recording, got {type(rec).__name__}")
        rec.require("gyr1", "gyr2", "acc1", "acc2", "axis1", "axis2", who="JointGraphFixedLag")
        lv = (None, None)
        if "r_12" in rec.meta and "r_21" in rec.meta:  # rig files, as the batch graph (estimators.joint_graph._levers)
            lv = (rec.meta["r_12"], rec.meta["r_21"])
        self.reset(rec.axis1, rec.axis2, *lv)
        n = rec.n
        ang = np.full(n, np.nan)
        q1 = np.full((n, 4), np.nan)
        q2 = np.full((n, 4), np.nan)
        for k in range(n):
            o = self.step(rec.t[k], rec.gyr1[k], rec.acc1[k], rec.gyr2[k], rec.acc2[k])
            ang[k], q1[k], q2[k] = o.angle, o.quat1, o.quat2
        if rec.quat1 is not None and rec.quat2 is not None:
            delta = Q.wrap_to_pi(heading_difference(q1, rec.quat1) - heading_difference(q2, rec.quat2))
        else:
            delta = np.full(n, np.nan)
        info = {"method": self.name, "params": dataclasses.asdict(self.params), "bias1": self._b[:3].copy(),
                "bias2": self._b[3:].copy(), "hinge_density": self._hinge, "solves": self._solves,
                "regularised_slides": self._regularised,
                "iterations": self._iterations, **self.sources(), "solve_time": time.perf_counter() - t0}
        return Estimate(t=rec.t, angle=ang, delta=delta, quat1=q1, quat2=q2, info=info)
