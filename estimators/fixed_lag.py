"""Moving-horizon (fixed-lag) heading smoother on the same factors as the batch smoother.

A window holds the states of the last ``lag`` seconds. Each new sample adds a state
(initialised by the drift model's prediction), its hinge factor and a drift factor.
States older than ``lag`` are final: they are output and their information stays in the
window as a Gaussian prior on the oldest remaining state, as in gtsam's fixed-lag
smoothers. With a lag longer than the recording nothing is marginalised, and the result
is the batch smoother's.

Two window solvers (``solver``):

``"incremental"`` (default; :mod:`estimators.graph.heading_window`)
    The window's chain eliminated in time order is a Kalman filter of the linearised
    problem, its back substitution the RTS smoother. The factorisation of the older part
    of the window is kept: a sample costs one prediction, one scalar update, the RTS gains
    of the previous state and one RTS pass over the window (smoothed means and, for the
    state made final, its covariance); making a state final costs nothing more. The
    hinge factors (nonlinear, and robust through their IRLS weight) are relinearised
    where their linearisation has become too wrong: the displacement ``e`` of the
    state's smoothed ``delta`` from the linearisation point times the factor's measured
    linearisation-error slope ``s`` (the Gauss-Newton curvature the hinge leaves out and
    the change of its robust weight, probed at each linearisation) is the offset (rad) the
    stale linearisation puts on the factor's pseudo-measurement, and bounds the error it
    causes in any state. Where ``|e| max(s, |e|/2)`` exceeds ``relin_tol`` the factors are
    relinearised and the filter recomputed from the oldest of them (iSAM2's fluid
    relinearisation on a chain, with a criterion on the error instead of the
    displacement; at most ``max_iter`` sweeps per sample).
    Why this form: a square-root or Schur form refactors only what changes too, but the
    RTS recursion keeps the per-state work at a few 2x2 operations and needs no
    marginalisation step; a fixed number of sweeps over the newest states would leave
    the older ones linearised wherever they were (the odometry's stiff drift moves the
    whole window with each new sample), and a displacement threshold relinearises an
    exact hinge needlessly and an approximate one (large residuals, active robust
    weights) too late. The error criterion keeps the deviation from the full re-solve
    uniform: with the default ``relin_tol`` of 1e-5 rad at most 1.8e-4 deg RMS on the rig
    and in simulation (final estimates; newest 2.1e-4), hinge model errors of 20 deg included (``python -m
    eval.fixed_lag_agreement``), at a few relinearisations per sample on real data; with
    ``relin_tol = tol`` the result is the full re-solve's to 1e-9 rad
    (tests/test_fixed_lag_incremental.py; docs/smoothers.md).
``"reference"``
    The full Gauss-Newton re-solve of the window per sample (every hinge factor
    re-linearised in each iteration, to the tolerance), on the generic core: rows from
    :func:`estimators.graph.heading.chain_rows`, normal equations from the core's
    ``accumulate``, steps from ``block_solve``, variances from ``block_marginals``
    (:mod:`estimators.graph.blocks`), the Gauss-Newton rule of
    :func:`estimators.graph.optimize` (``method="gn"``). Slow; the reference of the tests.

Both take the factor rows from :mod:`factors` (the hinge from
:func:`factors.hinge.hinge_whitened`, the drift from :mod:`factors.drift`).
gtsam's ``IncrementalFixedLagSmoother`` on the same factors is
:class:`~estimators.fixed_lag_gtsam.GtsamFixedLagSmoother`. :meth:`FixedLagSmoother.step`
runs the same per-sample code as :meth:`~FixedLagSmoother.run` (one compiled call per
sample, on plain arrays), so online and batch results agree bit for bit.

References
----------
D. Laidig, P. Schauer, T. Seel, ICORR 2017, doi:10.1109/ICORR.2017.8009375.

F. Dellaert and GTSAM contributors, https://github.com/borglab/gtsam
(``BatchFixedLagSmoother``, ``IncrementalFixedLagSmoother``);
G. Sibley, L. Matthies, G. Sukhatme, "Sliding window filter with application to
planetary landing", J. Field Robotics 27(5), 2010, doi:10.1002/rob.20360;
M. Kaess et al., "iSAM2", IJRR 31(2), 2012, doi:10.1177/0278364911430419.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from factors.drift import process_row
from factors.hinge import hinge_input_row
from factors.odometry import increment, odometry_path
from factors.rows import ChainRows
from imujoint import Estimate, Recording
from imujoint.angles import ANGLE_METHODS, axis_to_z, correct, correct_row, heading_offset_row, joint_angle_row
from imujoint.checks import check_choice, check_range
from imujoint.recording import InputError
from imujoint.scalar import wrap

from .base import check_step_time, checked_run, require_orientations, step_gyr, step_quat
from .graph import heading_window as hw
from .graph.blocks import accumulate, block_marginals, block_solve, chol_inverse
from .graph.heading import HeadingGraphParams, alloc_heading_rows, chain_rows, interval_q_delta, uses_odometry

__all__ = ["FixedLagSmoother", "FixedLagSmootherParams", "FixedLagStep"]

Array = NDArray[np.float64]

#: Tolerance (s) of the comparison ``t_i <= t_k - lag`` that makes a state final.
TIME_EPS = 1e-9

#: Window solvers: the incremental Kalman/RTS window (:mod:`estimators.graph.heading_window`) and the
#: full Gauss-Newton re-solve of the window per sample on the generic core (the slow reference).
SOLVERS = ("incremental", "reference")

#: Default relinearisation tolerance of the incremental window (rad): the largest offset a stale linearisation
#: may put on a hinge factor's measurement, a bound of the error it causes in any state (5.7e-4 deg). Measured
#: against the full re-solve (python -m eval.fixed_lag_agreement): at most 1.8e-4 deg RMS (final estimates;
#: newest 2.1e-4) on the rig and in simulation, hinge model errors up to 20 deg included; 0.002 deg allowed.
#: A threshold on the displacement alone (1e-3 rad) gave 1.3e-3 to 3.2e-3 deg RMS on approximate hinges and
#: relinearised exact ones needlessly.
RELIN_TOL_DEFAULT = 1e-5


@dataclass(frozen=True, kw_only=True)
class FixedLagSmootherParams(HeadingGraphParams):
    """Parameters of :class:`FixedLagSmoother`: those of :class:`HeadingGraphParams` and

    Attributes
    ----------
    lag : float, s
        Length of the window: the estimate of the sample at ``t_k - lag`` is final
        when sample ``k`` arrives. 0 gives a causal iterated smoother (the newest
        estimate). Default 1.0 s.
    solver : {"incremental", "reference"}
        Window solver: the Kalman/RTS window with threshold relinearisation (default),
        or the full Gauss-Newton re-solve of the window per sample (slow reference).
    relin_tol : float, rad
        Incremental solver: a hinge factor is relinearised when the error of its
        linearisation, as an offset of its measurement (its state's displacement from
        the linearisation point times the factor's linearisation-error slope), exceeds
        this. Default 1e-5 rad (:data:`RELIN_TOL_DEFAULT`): the deviation from the full
        re-solve is then about 1e-4 deg RMS; ``relin_tol = tol`` gives the full re-solve
        (to 1e-9 rad).
    """

    lag: float = 1.0
    solver: str = "incremental"
    relin_tol: float = RELIN_TOL_DEFAULT

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("lag", self.lag, 0.0, math.inf)
        check_choice("solver", self.solver, SOLVERS)
        check_range("relin_tol", self.relin_tol, 0.0, math.inf, lo_open=True)


@dataclass(frozen=True)
class FixedLagStep:
    """Output of one :meth:`FixedLagSmoother.step`.

    ``t``, ``delta``, ``delta_std``, ``angle`` (s, rad): the newest estimate (sample
    just given). ``final_t``, ``final_delta``, ``final_delta_std``, ``final_angle``
    (arrays, usually one element once the window is full): the samples that became
    final during this step, ``t_i <= t - lag``.
    """

    t: float
    delta: float
    delta_std: float
    angle: float
    final_t: Array = field(repr=False)
    final_delta: Array = field(repr=False)
    final_delta_std: Array = field(repr=False)
    final_angle: Array = field(repr=False)


class WindowParams(NamedTuple):
    """Scalars of the window solve: ``lag`` (s), ``time_eps`` (s, :data:`TIME_EPS`), Gauss-Newton
    ``max_iter`` and ``tol`` (rad), ``prior_std`` (d,) of the prior on the very first state."""

    lag: float
    time_eps: float
    max_iter: int
    tol: float
    prior_std: np.ndarray


class Samples(NamedTuple):
    """New samples for the window: ``t`` (M,) s, hinge inputs ``h1``, ``h2`` (M, 2) (NaN: dropout), ``raw``
    (M,) eq. (8) offset (rad, 0 at a dropout), ``qd`` (M,) ``q_delta`` of the interval ending at each."""

    t: np.ndarray
    h1: np.ndarray
    h2: np.ndarray
    raw: np.ndarray
    qd: np.ndarray


class Window(NamedTuple):
    """The window's states and factors (capacity ``cap``): ``t``, ``h1``, ``h2``, ``qd`` as in
    :class:`Samples`; states ``x`` (cap, d); marginal variance of ``delta`` ``var``; sample index ``idx``;
    the prior on the oldest state, ``prior_mean`` (d,) and ``prior_info`` (d, d); counters
    ``n`` (states in the window), ``next`` (index of the next sample); ``started`` (a first
    sample was seen); ``t_final`` (time of the last finalised state)."""

    t: np.ndarray
    h1: np.ndarray
    h2: np.ndarray
    qd: np.ndarray
    x: np.ndarray
    var: np.ndarray
    idx: np.ndarray
    prior_mean: np.ndarray
    prior_info: np.ndarray
    n: np.ndarray
    next: np.ndarray
    started: np.ndarray
    t_final: np.ndarray


class Output(NamedTuple):
    """Results of a kernel call: the newest estimate of each new sample (``new_x`` (M, d), ``new_var`` (M,)),
    and the states that became final (``idx``, ``x``, ``var``, first ``n_out`` rows)."""

    new_x: np.ndarray
    new_var: np.ndarray
    idx: np.ndarray
    x: np.ndarray
    var: np.ndarray


def new_window(cap: int, d: int) -> Window:
    """An empty :class:`Window` of capacity ``cap`` for states of dimension ``d``."""
    return Window(t=np.zeros(cap), h1=np.zeros((cap, 2)), h2=np.zeros((cap, 2)), qd=np.zeros(cap),
                  x=np.zeros((cap, d)), var=np.zeros(cap), idx=np.zeros(cap, dtype=np.int64),
                  prior_mean=np.zeros(d), prior_info=np.zeros((d, d)), n=np.zeros(1, dtype=np.int64),
                  next=np.zeros(1, dtype=np.int64), started=np.zeros(1, dtype=np.bool_),
                  t_final=np.full(1, math.nan))


@numba.njit(cache=True)
def _sqrt_info(info, d, R):  # pragma: no cover - compiled
    """Upper-triangular ``R`` with ``R^T R = info`` (Cholesky), the prior as a whitened residual ``R (x - mean)``."""
    for j in range(d):
        s = info[j, j]
        for c in range(j):
            s -= R[c, j] * R[c, j]
        R[j, j] = math.sqrt(max(s, 0.0))
        for i in range(j + 1, d):
            s = info[j, i]
            for c in range(j):
                s -= R[c, j] * R[c, i]
            R[j, i] = s / R[j, j]
            R[i, j] = 0.0


@numba.njit(cache=True)
def _system(rows, n, nh, d):  # pragma: no cover - compiled
    """Normal equations (``D``, ``Ho``, ``gx``) of ``rows`` (:class:`~factors.rows.ChainRows`) on states
    ``0..n-1``, hinge factors of the first ``nh`` states, through the core's :func:`accumulate`."""
    D = np.zeros((n, d, d))
    Ho = np.zeros((max(n - 1, 0), d, d))
    B = np.zeros((n, 0, d))
    C = np.zeros((0, 0))
    gx = np.zeros((n, d))
    gp = np.zeros(0)
    Jp = np.zeros((0, 2, 0))
    e0 = np.zeros((0, 2, d))
    k = np.arange(n)
    accumulate(D, Ho, B, C, gx, gp, k[:nh], rows.hr[:nh], rows.hJ[:nh], e0, Jp, rows.hw[:nh], True, False, False)
    if n > 1:
        accumulate(D, Ho, B, C, gx, gp, k[:n - 1], rows.dr[:n - 1], rows.dJ0[:n - 1], rows.dJ1[:n - 1],
                   np.zeros((0, d, 0)), np.ones(n - 1), True, True, False)
    accumulate(D, Ho, B, C, gx, gp, k[:1], rows.pr, rows.pJ, np.zeros((0, d, d)), np.zeros((0, d, 0)), np.ones(1),
               True, False, False)
    return D, Ho, B, C, gx, gp


@numba.njit(cache=True)
def _rows_at(x, win, n, hp, dp, rows):  # pragma: no cover - compiled
    """The window's factor rows at states ``x[:n]`` (:func:`chain_rows`); returns the robust cost."""
    d = dp.dim
    R = np.zeros((d, d))
    _sqrt_info(win.prior_info, d, R)
    return chain_rows(x, n, win.t, win.h1, win.h2, win.qd, hp, dp, win.prior_mean, R, rows)


@numba.njit(cache=True)
def _solve_window(win, n, hp, dp, wp, rows):  # pragma: no cover - compiled
    """Gauss-Newton with step halving on the window (states ``win.x[:n]`` updated in place), the rule of
    :func:`estimators.graph.optimize` (``method="gn"``); ``win.var[:n]`` the marginal variances of ``delta``
    from the last factorisation (at the solution, or less than ``tol`` before it). Returns the iterations."""
    d = dp.dim
    x = win.x
    xt = np.zeros((n, d))
    cost = _rows_at(x, win, n, hp, dp, rows)
    it = 0
    D, Ho, B, C, gx, gp = _system(rows, n, n, d)
    dx, _, Sinv, W, Spinv, bad, _ = block_solve(D, Ho, B, C, gx, gp, 0.0, 1.0)
    while bad < 0 and it < wp.max_iter:
        it += 1
        frac = 1.0
        accepted = False
        c_new = cost
        for _ in range(30):
            for i in range(n):
                for a in range(d):
                    xt[i, a] = x[i, a] + frac * dx[i, a]
            c_new = _rows_at(xt, win, n, hp, dp, rows)
            if c_new <= cost:
                accepted = True
                break
            frac *= 0.5
        if not accepted:
            _rows_at(x, win, n, hp, dp, rows)
            break
        step = 0.0
        for i in range(n):
            for a in range(d):
                step = max(step, abs(xt[i, a] - x[i, a]))
                x[i, a] = xt[i, a]
        rel = (cost - c_new) / max(abs(cost), 1e-300)
        cost = c_new
        if step < wp.tol or rel < 1e-12:
            break
        D, Ho, B, C, gx, gp = _system(rows, n, n, d)
        dx, _, Sinv, W, Spinv, bad, _ = block_solve(D, Ho, B, C, gx, gp, 0.0, 1.0)
    if bad < 0:
        cov = block_marginals(Sinv, Ho, W, Spinv)[0]
        for i in range(n):
            win.var[i] = cov[i, 0, 0]
    else:
        for i in range(n):
            win.var[i] = math.nan
    return it


@numba.njit(cache=True)
def _marginalize_first(win, n, hp, dp, rows):  # pragma: no cover - compiled
    """Fold state 0 of the window (its prior, its hinge factor at the estimate, the drift to state 1) into a
    Gaussian prior on state 1 (Schur complement); with a single state, its own posterior replaces the prior."""
    d = dp.dim
    m = min(n, 2)
    _rows_at(win.x, win, m, hp, dp, rows)
    D, Ho, _, _, gx, _ = _system(rows, m, 1, d)
    L = np.zeros((d, d))
    Ai = np.zeros((d, d))
    chol_inverse(D[0], d, Ai, L)
    if m == 1:
        info, g, xl = D[0].copy(), gx[0].copy(), win.x[0]
    else:
        # info = D1 - O0 Ai O0^T, g = g1 - O0 Ai g0 (O0 = H[x1, x0])
        M = np.zeros((d, d))
        info = np.zeros((d, d))
        g = np.zeros(d)
        for a in range(d):
            for b in range(d):
                for c in range(d):
                    M[a, b] += Ho[0, a, c] * Ai[c, b]
        for a in range(d):
            g[a] = gx[1, a]
            for c in range(d):
                g[a] -= M[a, c] * gx[0, c]
            for b in range(d):
                info[a, b] = D[1, a, b]
                for c in range(d):
                    info[a, b] -= M[a, c] * Ho[0, b, c]
        xl = win.x[1]
    P = np.zeros((d, d))
    chol_inverse(info, d, P, L)
    for a in range(d):
        acc = 0.0
        for b in range(d):
            acc += P[a, b] * g[b]
            win.prior_info[a, b] = 0.5 * (info[a, b] + info[b, a])
        win.prior_mean[a] = xl[a] - acc


@numba.njit(cache=True)
def _predict_prior(win, dt, qd, dp):  # pragma: no cover - compiled
    """Prior of a new state when the window is empty: the last final state's marginal through the drift model,
    ``mean = F m``, ``cov = F P F^T + Q`` (:func:`factors.drift.process_row`)."""
    d = dp.dim
    F = np.zeros((2, 2))
    Qm = np.zeros((2, 2))
    process_row(dt, qd, dp, F, Qm)
    L = np.zeros((d, d))
    Pi = np.zeros((d, d))
    chol_inverse(win.prior_info, d, Pi, L)
    P = np.zeros((d, d))
    m = np.zeros(d)
    for a in range(d):
        for b in range(d):
            m[a] += F[a, b] * win.prior_mean[b]
            acc = Qm[a, b]
            for c in range(d):
                for e in range(d):
                    acc += F[a, c] * Pi[c, e] * F[b, e]
            P[a, b] = acc
    chol_inverse(P, d, win.prior_info, L)
    for a in range(d):
        win.prior_mean[a] = m[a]


@numba.njit(cache=True)
def _shift(win, n):  # pragma: no cover - compiled
    """Drop state 0 of the window (all arrays one row up)."""
    for i in range(n - 1):
        win.t[i] = win.t[i + 1]
        win.qd[i] = win.qd[i + 1]
        win.var[i] = win.var[i + 1]
        win.idx[i] = win.idx[i + 1]
        for a in range(2):
            win.h1[i, a] = win.h1[i + 1, a]
            win.h2[i, a] = win.h2[i + 1, a]
        for a in range(win.x.shape[1]):
            win.x[i, a] = win.x[i + 1, a]


@numba.njit(cache=True)
def _inputs(q1, q2, j1, j2, tilt_ratio, h1, h2, raw):  # pragma: no cover - compiled
    """Hinge inputs ``h1``, ``h2`` (:func:`factors.hinge.hinge_input_row`) and eq. (8) offset ``raw`` of each sample
    (0 at a dropout), as the batch smoother's :func:`~estimators.graph.heading.graph_inputs`."""
    for i in range(q1.shape[0]):
        a0, a1, b0, b1 = hinge_input_row(q1[i], q2[i], j1, j2, tilt_ratio)
        h1[i, 0], h1[i, 1], h2[i, 0], h2[i, 1] = a0, a1, b0, b1
        ok = math.isfinite(a0) and math.isfinite(a1) and math.isfinite(b0) and math.isfinite(b1)
        raw[i] = heading_offset_row(a0, a1, b0, b1) if ok else 0.0


@numba.njit(cache=True)
def _angles(q1, q2, r1, r2, delta, method, out):  # pragma: no cover - compiled
    """Hinge angle of each sample (:func:`imujoint.angles.joint_angle_row`)."""
    for i in range(q1.shape[0]):
        out[i] = joint_angle_row(q1[i], q2[i], r1, r2, delta[i], method)


@numba.njit(cache=True)
def _fl_kernel(s, win, rows, out, hp, dp, wp):  # pragma: no cover - compiled
    """Process the samples ``s`` (:class:`Samples`) into the window ``win``; returns the number of finalised
    states written to ``out`` (:class:`Output`). ``rows``: workspace (:class:`~factors.rows.ChainRows`
    of the window's capacity); ``hp``, ``dp``: the hinge and drift factors' parameters."""
    d = dp.dim
    n_w = win.n[0]
    F = np.zeros((2, 2))
    Qm = np.zeros((2, 2))
    n_out = 0
    for j in range(s.t.shape[0]):
        xn = np.zeros(d)
        if n_w == 0:
            if not win.started[0]:
                win.prior_mean[:] = 0.0
                win.prior_mean[0] = s.raw[j]
                win.prior_info[:, :] = 0.0
                for a in range(d):
                    win.prior_info[a, a] = 1.0 / wp.prior_std[a] ** 2
                win.started[0] = True
            else:
                _predict_prior(win, s.t[j] - win.t_final[0], s.qd[j], dp)
            xn[:] = win.prior_mean
        else:
            process_row(s.t[j] - win.t[n_w - 1], s.qd[j], dp, F, Qm)
            for a in range(d):
                for b in range(d):
                    xn[a] += F[a, b] * win.x[n_w - 1, b]
        win.t[n_w] = s.t[j]
        win.qd[n_w] = s.qd[j]
        win.idx[n_w] = win.next[0]
        for a in range(2):
            win.h1[n_w, a] = s.h1[j, a]
            win.h2[n_w, a] = s.h2[j, a]
        win.x[n_w, :] = xn
        n_w += 1
        win.next[0] += 1
        _solve_window(win, n_w, hp, dp, wp, rows)
        out.new_x[j, :] = win.x[n_w - 1]
        out.new_var[j] = win.var[n_w - 1]
        while n_w > 0 and win.t[0] <= s.t[j] - wp.lag + wp.time_eps:
            out.idx[n_out] = win.idx[0]
            out.x[n_out, :] = win.x[0]
            out.var[n_out] = win.var[0]
            n_out += 1
            win.t_final[0] = win.t[0]
            _marginalize_first(win, n_w, hp, dp, rows)
            _shift(win, n_w)
            n_w -= 1
    win.n[0] = n_w
    return n_out


@numba.njit(cache=True, inline="always")
def _delta_angle(du, q1, q2, r1, r2, method):  # pragma: no cover - compiled
    """``delta`` wrapped to (-pi, pi] (:func:`imujoint.scalar.wrap`) and the hinge angle
    (:func:`imujoint.angles.joint_angle_row`) of one sample with unwrapped offset ``du`` (rad)."""
    d = wrap(du)
    return d, joint_angle_row(q1, q2, r1, r2, d, method)


@numba.njit(cache=True)
def _wrap_all(x, out):  # pragma: no cover - compiled
    """``out = wrap(x)`` (:func:`imujoint.scalar.wrap`) of every entry of ``x`` (M,) rad."""
    for i in range(x.shape[0]):
        out[i] = wrap(x[i])


@numba.njit(cache=True)
def _outputs(du, q1, q2, r1, r2, method, d_out, a_out):  # pragma: no cover - compiled
    """:func:`_delta_angle` of every sample: ``du`` (M,) rad, ``q1``, ``q2`` (M, 4) into ``d_out``, ``a_out`` (M,)."""
    for i in range(du.shape[0]):
        d_out[i], a_out[i] = _delta_angle(du[i], q1[i], q2[i], r1, r2, method)


_NO_GYR = np.zeros(3)  # the gyroscope arguments of a step without gyroscopes (unused)

# the online step's array ``st``: its scalars (S_*), the previous sample for the odometry (O_*), the newest
# outputs (N_*) and the axes (A_*: j1, j2 (3 each), r1, r2 (4 each) of axis_to_z)
S_TILT, S_METHOD, S_ODOMETRY, S_QD, S_QD_GAP = range(5)
O_HAVE, O_T, O_U, O_Q1, O_Q2 = 5, 6, 7, 8, 12
N_DELTA, N_STD, N_ANGLE = 16, 17, 18
A_J1, A_J2, A_R1, A_R2 = 19, 22, 25, 29
N_ST = 33


@numba.njit(cache=True)
def _step_kernel(t, q1, q2, g1, g2, have_gyr, W, ctr, glob, par, st, fin):  # pragma: no cover - compiled
    """One online sample end to end: the odometry increment (:func:`factors.odometry.increment`), the hinge
    inputs of sensor 2 in the odometry frame, :func:`~estimators.graph.heading_window.add_sample`, and the
    outputs. ``st`` (:data:`N_ST`,): the step's scalars and axes, the previous sample for the odometry, and
    (written) the newest ``delta``, its std and angle; ``fin`` (4, rows) (written): ``t``, ``delta``, std and
    angle of each state made final. Returns their number, or -1 (nothing changed) when the rows are full.
    Passing plain arrays keeps numba's dispatch of a call in its compiled fast path."""
    n = ctr[hw.C_N]
    if n + 1 > W.shape[0] or n + 1 > fin.shape[1]:
        return -1
    U = 0.0
    qd = st[S_QD]
    if st[S_ODOMETRY] != 0.0:
        U = st[O_U]
        gap = True
        if have_gyr and st[O_HAVE] != 0.0:
            dt = t - st[O_T]
            u = increment(st[O_Q2:O_Q2 + 4], q2, g2, dt) - increment(st[O_Q1:O_Q1 + 4], q1, g1, dt)
            gap = not math.isfinite(u)
            U = U + (0.0 if gap else u)
        qd = st[S_QD_GAP] if gap else st[S_QD]
        st[O_HAVE], st[O_T], st[O_U] = 1.0, t, U
        for c in range(4):
            st[O_Q1 + c] = q1[c]
            st[O_Q2 + c] = q2[c]
    b = correct_row(q2, U)
    q2e = np.empty(4)
    for c in range(4):
        q2e[c] = b[c]
    a0, a1, b0, b1 = hinge_input_row(q1, q2e, st[A_J1:A_J1 + 3], st[A_J2:A_J2 + 3], st[S_TILT])
    ok = math.isfinite(a0) and math.isfinite(a1) and math.isfinite(b0) and math.isfinite(b1)
    raw = heading_offset_row(a0, a1, b0, b1) if ok else 0.0
    hp, dp = hw.params(par)
    F = np.zeros((2, 2))
    Qm = np.zeros((2, 2))
    k, first, nf = hw.add_sample(W, ctr, glob, par, hp, dp, F, Qm, t, a0, a1, b0, b1, raw, qd)
    hw.keep(W, k, q1, q2, U)
    method = int(st[S_METHOD])
    r1, r2 = st[A_R1:A_R1 + 4], st[A_R2:A_R2 + 4]
    st[N_DELTA], st[N_ANGLE] = _delta_angle(W[k, hw.XF0] + U, q1, q2, r1, r2, method)
    st[N_STD] = math.sqrt(W[k, hw.PF00])
    for i in range(nf):
        r = first + i
        fin[0, i] = W[r, hw.T]
        fin[1, i], fin[3, i] = _delta_angle(W[r, hw.XS0] + W[r, hw.UO], W[r, hw.Q1W:hw.Q1W + 4],
                                            W[r, hw.Q2W:hw.Q2W + 4], r1, r2, method)
        fin[2, i] = math.sqrt(W[r, hw.PS00])
    return nf


class FixedLagSmoother:
    """Fixed-lag (moving-horizon) smoother of the heading offset.

    Parameters
    ----------
    **params
        Keyword parameters of :class:`FixedLagSmootherParams`: ``lag`` (s, default 1),
        ``solver`` ("incremental" or "reference"), ``relin_tol`` (rad, default 1e-5)
        and the factor-graph parameters of the batch smoother (``sigma``, ``robust``,
        ``robust_k``, ``drift``, ``q_delta``, ``q_rate``, ``delta0_std``,
        ``rate0_std``, ``max_iter``, ``tol``, ``angle_method``, ``gyro_odometry``,
        ``tilt_sigma``, ``q_delta_gap``), documented in
        :class:`~estimators.graph.heading.HeadingGraphParams`.

    Notes
    -----
    :meth:`run` returns, for each sample, the estimate that became final ``lag``
    seconds later (the last ``lag`` seconds: the estimate at the end of the
    recording); ``info["delta_newest"]``/``info["angle_newest"]`` hold the causal
    estimate of each sample at its own arrival. ``delta`` is unwrapped inside and
    reported wrapped to (-pi, pi].

    Examples
    --------
    >>> est = FixedLagSmoother(lag=1.0).run(rec)                 # doctest: +SKIP
    >>> fl = FixedLagSmoother(); fl.reset(rec.axis1, rec.axis2)
    >>> steps = [fl.step(t, a, b) for t, a, b in zip(rec.t, rec.quat1, rec.quat2)]  # doctest: +SKIP
    >>> rest = fl.window()   # estimates of the samples not yet final     # doctest: +SKIP
    """

    name = "mhe"

    def __init__(self, **params: object) -> None:
        self.params = FixedLagSmootherParams(**params)  # type: ignore[arg-type]
        self._spec = self.params.graph_spec(False)
        self._axes: tuple[Array, Array] | None = None
        self._r: tuple[Array, Array] = (np.zeros(4), np.zeros(4))
        self._method = ANGLE_METHODS.index(self.params.angle_method)
        self._st = np.zeros(N_ST)  # the online step's scalars, axes, odometry state and newest outputs
        self._alloc(64)
        self._configure(False)

    # --- state ---------------------------------------------------------------------
    def _configure(self, odometry: bool) -> None:
        """Coefficients for a run with or without gyroscope odometry (they set the default ``q_delta``)."""
        self._odometry = odometry
        self._spec = self.params.graph_spec(odometry)
        self._wp = WindowParams(lag=float(self.params.lag), time_eps=TIME_EPS, max_iter=int(self._spec.max_iter),
                                tol=float(self._spec.tol), prior_std=np.array(self._spec.prior_std, dtype=float))
        self._hp, self._dp = self._spec.hinge, self._spec.drift
        std = tuple(self._spec.prior_std) + (0.0,)
        self._par = np.zeros(hw.NPAR)
        self._par[[hw.P_SIGMA, hw.P_ROBUST, hw.P_K, hw.P_DIM, hw.P_QRATE, hw.P_LAG, hw.P_EPS, hw.P_RELIN, hw.P_SWEEPS,
                   hw.P_STD0, hw.P_STD1]] = (self._hp.sigma, self._hp.robust, self._hp.k, self._dp.dim,
                                             self._dp.q_rate, self.params.lag, TIME_EPS, self.params.relin_tol,
                                             self._spec.max_iter, std[0], std[1])
        self._st[[S_TILT, S_METHOD, S_ODOMETRY, S_QD, S_QD_GAP]] = (
            self.params.tilt_sigma / self.params.sigma, self._method, float(odometry), self._spec.q_delta,
            self._spec.q_delta_gap)
        if self._win.x.shape[1] != self._spec.dim:
            self._win = new_window(self._win.t.size, self._spec.dim)

    def _alloc(self, cap: int) -> None:
        self._incremental = self.params.solver == "incremental"
        self._win = new_window(cap if not self._incremental else 1, self._spec.dim)
        # rows for the window and as many again, so that it moves to the top only every cap samples (grown on demand)
        self._W, self._ctr, self._glob = hw.new_state(min(2 * cap + 2, 4096) if self._incremental else 1)
        self._fin = np.zeros((4, self._W.shape[0]))  # outputs of an online step
        self._st[O_HAVE:O_Q2 + 4] = 0.0  # no previous sample for the odometry
        self._t_last: float | None = None
        self._rows: ChainRows | None = None
        self._odo: tuple[Array, Array, float, float] | None = None  # previous q1, q2, t, U
        self._configured = False  # odometry decided (at run, or at the first step)
        self._quats: deque[tuple[float, Array, Array, float]] = deque()

    def _n_window(self) -> int:
        """Number of states in the window (samples not yet final)."""
        return int(self._ctr[hw.C_N]) if self._incremental else int(self._win.n[0])

    def _ensure(self, extra: int) -> None:
        w = self._win
        need = int(w.n[0]) + extra + 1
        if need <= w.t.size:
            return
        cap = max(need, 2 * w.t.size)
        grown = {}
        for name in ("t", "h1", "h2", "qd", "x", "var", "idx"):
            old = getattr(w, name)
            new = np.zeros((cap,) + old.shape[1:], dtype=old.dtype)
            new[: old.shape[0]] = old
            grown[name] = new
        self._win = w._replace(**grown)

    def _grow(self) -> None:
        """Twice the rows for the incremental window (the window's rows moved to the top)."""
        lo, n = int(self._ctr[hw.C_LO]), int(self._ctr[hw.C_N])
        W = np.zeros((2 * self._W.shape[0] + 2, hw.NCOL))
        W[:n] = self._W[lo:lo + n]
        self._W = W
        self._ctr[hw.C_LO] = 0
        self._fin = np.zeros((4, W.shape[0]))

    def reset(self, axis1: ArrayLike, axis2: ArrayLike) -> None:
        """Start afresh for joint axes ``axis1``, ``axis2`` (3,) in sensor coordinates."""
        rec = Recording(t=np.zeros(1), axis1=axis1, axis2=axis2)  # validates and normalises
        assert rec.axis1 is not None and rec.axis2 is not None
        self._axes = (rec.axis1, rec.axis2)
        self._r = (axis_to_z(rec.axis1), axis_to_z(rec.axis2))
        st = self._st
        st[A_J1:A_J1 + 3], st[A_J2:A_J2 + 3], st[A_R1:A_R1 + 4], st[A_R2:A_R2 + 4] = (rec.axis1, rec.axis2,
                                                                                    self._r[0], self._r[1])
        n = min(int(self.params.lag * 200.0) + 4, 1 << 16) if math.isfinite(self.params.lag) else 1024
        self._alloc(max(n, 8))

    # --- processing ------------------------------------------------------------------
    def _process(self, t: Array, q1: Array, q2: Array, q2e: Array, qnew: Array, U: Array):
        """The samples through the window's kernel: ``q2e`` sensor 2 in the odometry frame, ``q2`` as given,
        ``U`` the odometry path; returns the newest estimates and the states made final."""
        assert self._axes is not None
        m = t.size
        h1, h2, raw = np.empty((m, 2)), np.empty((m, 2)), np.empty(m)
        _inputs(q1, q2e, self._axes[0], self._axes[1], self.params.tilt_sigma / self.params.sigma, h1, h2, raw)
        t = np.ascontiguousarray(t, dtype=float)
        qnew = np.ascontiguousarray(qnew, dtype=float)
        d = self._spec.dim
        if self._incremental:
            cap_out = self._n_window() + m
            new_x, new_var = np.zeros((m, 2)), np.zeros(m)
            idx, xs, var = np.zeros(cap_out, dtype=np.int64), np.zeros((cap_out, 2)), np.zeros(cap_out)
            done = n_out = 0
            while True:
                k, j = hw.window_kernel(t[done:], h1[done:], h2[done:], raw[done:], qnew[done:], q1[done:],
                                        q2[done:], U[done:], self._W, self._ctr, self._glob, self._par,
                                        new_x[done:], new_var[done:], idx[n_out:], xs[n_out:], var[n_out:])
                n_out += k
                done += j
                if done == m:
                    break
                self._grow()
            return new_x[:, :d], new_var, idx[:n_out], xs[:n_out, :d], var[:n_out]
        self._ensure(m)
        cap_out = int(self._win.n[0]) + m
        out = Output(new_x=np.zeros((m, d)), new_var=np.zeros(m), idx=np.zeros(cap_out, dtype=np.int64),
                     x=np.zeros((cap_out, d)), var=np.zeros(cap_out))
        smp = Samples(t=t, h1=h1, h2=h2, raw=raw, qd=qnew)
        if self._rows is None or self._rows.hw.size != self._win.t.size or self._rows.pr.shape[1] != d:
            self._rows = alloc_heading_rows(self._win.t.size, d)
        n_out = _fl_kernel(smp, self._win, self._rows, out, self._hp, self._dp, self._wp)
        return out.new_x, out.new_var, out.idx[:n_out], out.x[:n_out], out.var[:n_out]

    def _angle(self, q1: Array, q2: Array, delta: Array) -> Array:
        out = np.empty(delta.size)
        _angles(q1, q2, self._r[0], self._r[1], np.ascontiguousarray(delta, dtype=float), self._method, out)
        return out

    def _decide_odometry(self, have: bool) -> None:
        """At the first step: odometry on when ``gyro_odometry`` is "on", or "auto" with gyroscopes given
        (``have``); a step without gyroscopes under "on" raises."""
        if self.params.gyro_odometry == "on" and not have:
            raise InputError('FixedLagSmoother.step(gyro_odometry="on"): expected gyr1 and gyr2, got None')
        if not self._configured:
            self._configure(have and self.params.gyro_odometry != "off")
            self._configured = True

    def _odometry_step(self, t: float, q1: Array, q2: Array, gyr1: ArrayLike | None,
                       gyr2: ArrayLike | None) -> tuple[float, float]:
        """The odometry path ``U`` (rad) at this sample (0 without gyroscopes or with odometry off) and the
        ``q_delta`` of the interval ending here (``q_delta_gap`` where odometry is on but has no increment).

        The first step decides: odometry is used when ``gyro_odometry`` is "on", or
        "auto" with gyroscopes given. A later step without them adds no increment.
        """
        have = gyr1 is not None and gyr2 is not None
        self._decide_odometry(have)
        if not self._odometry:
            return 0.0, self._spec.q_delta
        Up = self._odo[3] if self._odo is not None else 0.0
        U = Up
        gap = True
        if have and self._odo is not None:
            p1, p2, tp, _ = self._odo
            u = increment(p2, q2, np.asarray(gyr2), t - tp) - increment(p1, q1, np.asarray(gyr1), t - tp)
            gap = not math.isfinite(u)
            U = Up + (0.0 if gap else u)
        self._odo = (q1, q2, t, U)
        return U, (self._spec.q_delta_gap if gap else self._spec.q_delta)

    def step(self, t: float, quat1: ArrayLike, quat2: ArrayLike, gyr1: ArrayLike | None = None,
             gyr2: ArrayLike | None = None) -> FixedLagStep:
        """Process one sample at time ``t`` (s) with orientations ``quat1``, ``quat2`` (4,).

        ``gyr1``, ``gyr2`` (3,) rad/s, optional: the gyroscope samples, for the
        odometry (``gyro_odometry``), minus the bias the orientation estimate
        subtracted where it is known (``rec.gyr1 - rec.bias1``, as :meth:`run` uses).
        Call :meth:`reset` first (or :meth:`run`, to continue after its last sample).
        Returns the newest estimate and the samples that became final. Same numbers
        as :meth:`run`. ``t`` must increase from step to step; an all-NaN quaternion
        is a dropout.
        """
        who = "FixedLagSmoother.step"
        if self._axes is None:
            raise InputError(f"{who}: call reset(axis1, axis2) before the first step")
        t = check_step_time(who, t, self._t_last)
        q1 = step_quat(who, "quat1", quat1)[0]
        q2 = step_quat(who, "quat2", quat2)[0]
        gyr1 = None if gyr1 is None else step_gyr(who, "gyr1", gyr1)
        gyr2 = None if gyr2 is None else step_gyr(who, "gyr2", gyr2)
        if not self._incremental:
            return self._step_reference(t, q1, q2, gyr1, gyr2)
        have = gyr1 is not None and gyr2 is not None
        if not self._configured or (not have and self.params.gyro_odometry == "on"):
            self._decide_odometry(have)
        g1, g2 = (gyr1, gyr2) if have else (_NO_GYR, _NO_GYR)
        st = self._st
        nf = _step_kernel(t, q1, q2, g1, g2, have, self._W, self._ctr, self._glob, self._par, st, self._fin)
        if nf < 0:
            self._grow()
            nf = _step_kernel(t, q1, q2, g1, g2, have, self._W, self._ctr, self._glob, self._par, st, self._fin)
        self._t_last = t
        f = self._fin[:, :nf].copy()
        return FixedLagStep(t=t, delta=float(st[N_DELTA]), delta_std=float(st[N_STD]), angle=float(st[N_ANGLE]),
                            final_t=f[0], final_delta=f[1], final_delta_std=f[2], final_angle=f[3])

    def _step_reference(self, t: float, q1: Array, q2: Array, gyr1: Array | None,
                        gyr2: Array | None) -> FixedLagStep:
        """:meth:`step` on the reference window (``solver="reference"``)."""
        U, qd = self._odometry_step(t, q1, q2, gyr1, gyr2)
        self._quats.append((t, q1, q2, U))
        q1r, q2r = q1.reshape(1, 4), q2.reshape(1, 4)
        q2e = np.array([correct_row(q2, U)])
        new_x, new_var, idx, xs, var = self._process(np.array([t]), q1r, q2r, q2e, np.array([qd]), np.array([U]))
        self._t_last = t
        finals = [self._quats.popleft() for _ in range(idx.size)]
        fq1 = np.array([f[1] for f in finals]).reshape(-1, 4)
        fq2 = np.array([f[2] for f in finals]).reshape(-1, 4)
        fd, fa = self._outputs(xs[:, 0] + np.array([f[3] for f in finals]), fq1, fq2)
        d_new, a_new = self._outputs(new_x[:, 0] + U, q1r, q2r)
        return FixedLagStep(t=t, delta=float(d_new[0]), delta_std=float(np.sqrt(new_var[0])), angle=float(a_new[0]),
                            final_t=np.array([f[0] for f in finals]), final_delta=fd, final_delta_std=np.sqrt(var),
                            final_angle=fa)

    def _outputs(self, du: Array, q1: Array, q2: Array) -> tuple[Array, Array]:
        """``delta`` wrapped and the hinge angle of unwrapped offsets ``du`` (M,) (:func:`_outputs`)."""
        d, a = np.empty(du.size), np.empty(du.size)
        _outputs(np.ascontiguousarray(du, dtype=float), q1, q2, self._r[0], self._r[1], self._method, d, a)
        return d, a

    def _window_index(self) -> NDArray[np.int64]:
        """Sample indices of the window's states, oldest first."""
        if self._incremental:
            lo, n_w = int(self._ctr[hw.C_LO]), int(self._ctr[hw.C_N])
            return self._W[lo:lo + n_w, hw.IDX].astype(np.int64)
        return self._win.idx[: int(self._win.n[0])].copy()

    def window(self) -> dict[str, Array]:
        """Current estimates of the samples not yet final: ``t``, ``delta`` (wrapped), ``delta_std``, ``index``.

        With the incremental solver these are the window's optimum (relinearised to the Gauss-Newton
        tolerance, on a copy: later steps are not affected).
        """
        if self._incremental:
            lo, n_w = int(self._ctr[hw.C_LO]), int(self._ctr[hw.C_N])
            W = self._W[lo:lo + n_w].copy()
            ctr = self._ctr.copy()
            ctr[hw.C_LO] = 0
            hw.converge(W, ctr, self._par, float(self._spec.tol), int(self._spec.max_iter))
            sm = hw.smoothed(W, ctr)
            t, idx, x, var, U = sm["t"], sm["index"], sm["x"][:, :self._spec.dim], sm["var"], sm["U"]
        else:
            w = self._win
            n_w = int(w.n[0])
            t, idx, x, var = w.t[:n_w].copy(), w.idx[:n_w].copy(), w.x[:n_w], w.var[:n_w]
            # the samples of the window are those still queued (run() queues its window too)
            U = np.array([f[3] for f in self._quats][-n_w:] if n_w else [], dtype=float)
        du = x[:, 0] + U
        rate = x[:, 1].copy() if x.shape[1] > 1 else np.full(n_w, np.nan)
        delta = np.empty(n_w)
        _wrap_all(du, delta)
        return {"t": t, "delta": delta, "delta_unwrapped": du,
                "rate": rate, "delta_std": np.sqrt(var), "index": idx}

    def min_duration(self) -> tuple[float, str]:
        """Duration (s) a recording needs for a fixed-lag estimate, and what needs it (see :func:`checked_run`)."""
        lag = float(self.params.lag)
        return lag, f"the {lag:g} s window (lag) of FixedLagSmoother: every sample is then still in it"

    @checked_run
    def run(self, rec: Recording) -> Estimate:
        """Run over a whole recording (needs ``quat1, quat2, axis1, axis2``)."""
        t0 = time.perf_counter()
        q1, q2, j1, j2 = require_orientations(rec, "FixedLagSmoother")
        self.reset(j1, j2)
        q1 = np.ascontiguousarray(q1)
        q2 = np.ascontiguousarray(q2)
        odo = uses_odometry(rec, self.params.gyro_odometry, "FixedLagSmoother")
        self._configure(odo)
        self._configured = True
        if odo:
            U, gaps = odometry_path(q1, rec.gyr1, q2, rec.gyr2, rec.t, rec.bias1, rec.bias2)
            q2e = correct(q2, U)
        else:
            U, q2e, gaps = np.zeros(rec.n), q2, None
        new_x, new_var, idx, xs, var = self._process(rec.t, q1, q2, q2e, interval_q_delta(self._spec, rec.n, gaps), U)
        # the state step() continues from: the window's samples queued, the last sample for the odometry
        self._quats = deque((float(rec.t[i]), q1[i], q2[i], float(U[i])) for i in self._window_index())
        self._t_last = float(rec.t[-1])
        if odo:
            self._odo = (q1[-1], q2[-1], float(rec.t[-1]), float(U[-1]))
            self._st[[O_HAVE, O_T, O_U]] = 1.0, rec.t[-1], U[-1]
            self._st[O_Q1:O_Q1 + 4], self._st[O_Q2:O_Q2 + 4] = q1[-1], q2[-1]
        n = rec.n
        du = np.full(n, np.nan)
        std = np.full(n, np.nan)
        rate = np.full(n, np.nan)
        du[idx] = xs[:, 0] + U[idx]
        std[idx] = np.sqrt(var)
        if self._spec.dim == 2:
            rate[idx] = xs[:, 1]
        w = self.window()
        du[w["index"]] = w["delta_unwrapped"]
        std[w["index"]] = w["delta_std"]
        rate[w["index"]] = w["rate"]
        delta, angle = self._outputs(du, q1, q2)
        d_new, a_new = self._outputs(new_x[:, 0] + U, q1, q2)
        info = {
            "method": self.name, "params": dataclasses.asdict(self.params), "delta_unwrapped": du,
            "rate": rate if self._spec.dim == 2 else None, "odometry": U,
            "delta_newest": d_new, "delta_newest_std": np.sqrt(new_var), "angle_newest": a_new,
            "n_final": int(idx.size), "solve_time": time.perf_counter() - t0,
        }
        return Estimate(t=rec.t, angle=angle,
                        delta=delta, quat1=np.array(q1), quat2=correct(q2, delta), delta_std=std, info=info)
