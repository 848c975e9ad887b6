"""The factor batches of the joint graph, each linearised by its own compiled kernel into the normal equations.

A :class:`~estimators.joint_graph.JointGraphProblem` holds a list of factor batches (one factor
type each, any object with ``evaluate(point, ne) -> cost``, :class:`FactorBatch`): the gyroscope
between keyframes per sensor (:class:`GyroBatch`), the gravity direction per sensor
(:class:`GravityBatch`), the hinge and the joint centre (:class:`AgreementBatch`), and small factors
given as rows (:class:`RowsBatch`: the priors, through :meth:`NormalEquations.add`).

One kernel per factor type evaluates all rows of a batch by calling that factor's row function in
:mod:`factors` (the one definition of the residual, also called by the gtsam factors), applies the
robust loss (:func:`factors.robust.loss_weight`) and adds ``w J^T J`` and ``w J^T r`` into the arrays of
:class:`~estimators.graph.NormalEquations` (``H_diag``, ``H_off``, ``H_border``, ``H_pp``, ``g_x``,
``g_p``), with no ``(N, nr, d)`` temporaries. Without the arrays (``want=False``) a kernel returns
the cost alone.

Variables of the joint graph: ``x_k = [dR1_k, dR2_k]`` (6) per keyframe, ``p = [b1, b2]`` (6). A
per-sample factor acts on the orientation ``R_i = R_k D_i(b)`` of sample ``i`` (keyframe ``k``,
gyroscope integrated since it, :func:`factors.imu.preintegrate`), so its Jacobian has the columns
``[dR1_k, dR2_k, db1, db2]`` (columns 0-11) by the chain rule of
:func:`factors.imu.attach_row`. Its ``J^T J`` is summed in a local block over the columns the factor
touches (upper triangle; 6 x 6 for a gravity factor, 12 x 12 for an agreement factor) while the keyframe
stays the same and flushed into ``H`` when it changes (:func:`flush`, which maps the compact columns).

A new per-sample factor type is a kernel of a dozen lines: loop over the samples, form ``R_i`` with
:func:`factors.so3.mm_to`, call its row function, attach with :func:`factors.imu.attach_row` into the
compact columns of its local block, :func:`row_loss`, :func:`add_rows`, and :func:`flush` of the local
block at each keyframe change.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numba
import numpy as np
from numpy.typing import NDArray

from factors import so3
from factors.imu import attach_row, gravity_row, gyro_row
from factors.joint import agreement_row
from factors.robust import loss_weight, robust_loss, robust_weight

from .graph import NormalEquations

__all__ = ["Point", "FactorBatch", "GyroBatch", "GravityBatch", "AgreementBatch", "RowsBatch", "add_rows", "flush",
           "row_loss", "gyro_kernel", "gravity_kernel", "agreement_kernel", "retract_rotations",
           "sample_rotations", "rotated_difference"]

Array = NDArray[np.float64]

#: width of the local block of a per-sample factor: [dR1_k, dR2_k, db1, db2]
NCOL = 12


@numba.njit(cache=True, inline="always")
def add_rows(L, lg, A, r, w):  # pragma: no cover - compiled
    """``L += w A^T A`` (upper triangle) and ``lg += w A^T r`` for the rows ``A`` (nr, nc) of one factor, in the
    local block's compact columns (``L`` (nc, nc), ``lg`` (nc,); :func:`flush` maps them to the variables)."""
    nc = A.shape[1]
    for q in range(A.shape[0]):
        wr = w * r[q]
        for a in range(nc):
            wa = w * A[q, a]
            lg[a] += A[q, a] * wr
            for b in range(a, nc):
                L[a, b] += wa * A[q, b]


@numba.njit(cache=True)
def flush(L, lg, cols, k, Hd, Hb, Hpp, gx, gp):  # pragma: no cover - compiled
    """Add the local block of keyframe ``k`` (upper triangle of ``L`` (nc, nc), ``lg`` (nc,); compact column ``c``
    is column ``cols[c]`` (ascending) of ``[dR1_k, dR2_k, db1, db2]``) into ``H``, ``g``; zero it.

    Called from the kernels' loops as written out there (``if k != kcur: ... flush(...)``), not through
    an inlined helper: numba's inlining binds every array argument anew at each row (reference counts
    of nine arrays per row), which cost 80 ns per gravity row, half of its time (measured).
    """
    nc = cols.shape[0]
    for ia in range(nc):
        a = cols[ia]
        for ib in range(ia, nc):
            b = cols[ib]
            v = L[ia, ib]
            if b < 6:
                Hd[k, a, b] += v
                if a != b:
                    Hd[k, b, a] += v
            elif a < 6:
                Hb[k, b - 6, a] += v
            else:
                Hpp[a - 6, b - 6] += v
                if a != b:
                    Hpp[b - 6, a - 6] += v
        if a < 6:
            gx[k, a] += lg[ia]
        else:
            gp[a - 6] += lg[ia]
    L[:, :] = 0.0
    lg[:] = 0.0


@numba.njit(cache=True, inline="always")
def row_loss(r, code, kk):  # pragma: no cover - compiled
    """``(rho, w)`` of the robust loss ``code`` (threshold ``kk``) at the norm of the whitened residual ``r`` (3,)."""
    return loss_weight(math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]), code, kk)


@numba.njit(cache=True, inline="always")
def _add_atb(A, B, w, out, oi, oj):  # pragma: no cover - compiled
    """``out[oi:oi+3, oj:oj+3] += w A^T B`` (A, B (3, 3))."""
    for a in range(3):
        for b in range(3):
            out[oi + a, oj + b] += w * (A[0, a] * B[0, b] + A[1, a] * B[1, b] + A[2, a] * B[2, b])


@numba.njit(cache=True, inline="always")
def _add_atr(A, r, out, oi):  # pragma: no cover - compiled
    for a in range(3):
        out[oi + a] += A[0, a] * r[0] + A[1, a] * r[1] + A[2, a] * r[2]


@numba.njit(cache=True, nogil=True)
def gyro_kernel(R, s, D, J, inv_sigma, Hd, Ho, Hb, Hpp, gx, gp, want):  # pragma: no cover - compiled
    """The gyroscope factors of sensor ``s`` between consecutive keyframes (:func:`factors.imu.gyro_row`).

    ``R`` (K, 2, 3, 3) keyframe orientations; ``D``, ``J`` (K-1, 3, 3), ``inv_sigma`` (K-1,) the
    preintegration of each interval. Returns ``0.5 sum |r|^2`` (no robust loss).
    """
    nk = D.shape[0]
    r = np.empty(3)
    Ja = np.empty((3, 3))
    Jb = np.empty((3, 3))
    Jp = np.empty((3, 3))
    T = np.empty((3, 3))
    E = np.empty((3, 3))
    o = 3 * s
    cost = 0.0
    for k in range(nk):
        gyro_row(R[k, s], R[k + 1, s], D[k], J[k], inv_sigma[k], r, Ja, Jb, Jp, T, E)
        cost += 0.5 * (r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
        if not want:
            continue
        _add_atb(Ja, Ja, 1.0, Hd[k], o, o)
        _add_atb(Jb, Jb, 1.0, Hd[k + 1], o, o)
        _add_atb(Jb, Ja, 1.0, Ho[k], o, o)
        _add_atb(Jp, Ja, 1.0, Hb[k], o, o)
        _add_atb(Jp, Jb, 1.0, Hb[k + 1], o, o)
        _add_atb(Jp, Jp, 1.0, Hpp, o, o)
        _add_atr(Ja, r, gx[k], o)
        _add_atr(Jb, r, gx[k + 1], o)
        _add_atr(Jp, r, gp, o)
    return cost


@numba.njit(cache=True, nogil=True)
def gravity_kernel(R, s, dR, Jb, kf, f, inv_sigma, code, kk, Hd, Hb, Hpp, gx, gp, want):  # pragma: no cover
    """The gravity-direction factors of sensor ``s`` (:func:`factors.imu.gravity_row`), robust.

    ``R`` (K, 2, 3, 3) keyframe orientations; ``dR``, ``Jb`` (N, 3, 3) the sensor's per-sample
    preintegration; ``kf`` (N,) keyframe of each sample; ``f`` (N, 3) specific force; ``inv_sigma``
    (N,) (0: no factor); ``code``, ``kk`` the robust loss (:mod:`factors.robust`). Returns the robust cost.
    """
    n = kf.shape[0]
    Ri = np.empty((3, 3))
    r = np.empty(3)
    JR = np.empty((3, 3))
    A, L, lg = np.zeros((3, 6)), np.zeros((6, 6)), np.zeros(6)
    cols = np.array([3 * s, 3 * s + 1, 3 * s + 2, 6 + 3 * s, 7 + 3 * s, 8 + 3 * s])  # [dR_k, db] of sensor s
    cost, kcur = 0.0, -1
    for i in range(n):
        if inv_sigma[i] == 0.0:
            continue
        k = kf[i]
        so3.mm_to(R[k, s], dR[i], Ri)
        gravity_row(Ri, f[i], inv_sigma[i], r, JR)
        rho, w = row_loss(r, code, kk)
        cost += rho
        if not want:
            continue
        if k != kcur:  # a new keyframe: flush the last one's local block (written out, see flush)
            if kcur >= 0:
                flush(L, lg, cols, kcur, Hd, Hb, Hpp, gx, gp)
            kcur = k
        attach_row(JR, dR[i], Jb[i], A[:, 0:3], A[:, 3:6])
        add_rows(L, lg, A, r, w)
    if kcur >= 0:
        flush(L, lg, cols, kcur, Hd, Hb, Hpp, gx, gp)
    return cost


@numba.njit(cache=True, nogil=True)
def agreement_kernel(R, dR1, Jb1, dR2, Jb2, kf, u, v, inv_sigma, code, kk, Hd, Hb, Hpp, gx, gp,
                     want):  # pragma: no cover - compiled
    """The agreement factors ``R1_i u_i = R2_i v_i`` (hinge, joint centre; :func:`factors.joint.agreement_row`), robust.

    ``dR1``, ``Jb1``, ``dR2``, ``Jb2`` (N, 3, 3) both sensors' per-sample preintegration; ``u``, ``v``
    (P, N, 3), ``inv_sigma`` (P, N) (0: no factor): ``P`` agreement factor types (hinge, joint centre) in one
    pass over the samples, which share ``R1_i``, ``R2_i`` and the local block; the rest as
    :func:`gravity_kernel`. Returns the robust cost.
    """
    npair, n = inv_sigma.shape
    R1 = np.empty((3, 3))
    R2 = np.empty((3, 3))
    r = np.empty(3)
    J1 = np.empty((3, 3))
    J2 = np.empty((3, 3))
    A, L, lg = np.zeros((3, NCOL)), np.zeros((NCOL, NCOL)), np.zeros(NCOL)
    cols = np.arange(NCOL)
    cost, kcur = 0.0, -1
    for i in range(n):
        k = kf[i]
        formed = False
        for q in range(npair):
            s = inv_sigma[q, i]
            if s == 0.0:
                continue
            if not formed:
                so3.mm_to(R[k, 0], dR1[i], R1)
                so3.mm_to(R[k, 1], dR2[i], R2)
                formed = True
            agreement_row(R1, u[q, i], R2, v[q, i], s, r, J1, J2)
            rho, w = row_loss(r, code, kk)
            cost += rho
            if not want:
                continue
            if k != kcur:  # a new keyframe: flush the last one's local block (written out, see flush)
                if kcur >= 0:
                    flush(L, lg, cols, kcur, Hd, Hb, Hpp, gx, gp)
                kcur = k
            attach_row(J1, dR1[i], Jb1[i], A[:, 0:3], A[:, 6:9])
            attach_row(J2, dR2[i], Jb2[i], A[:, 3:6], A[:, 9:12])
            add_rows(L, lg, A, r, w)
    if kcur >= 0:
        flush(L, lg, cols, kcur, Hd, Hb, Hpp, gx, gp)
    return cost


@numba.njit(cache=True)
def retract_rotations(R, dx):  # pragma: no cover - compiled
    """``R[k, i] Exp(dx[k, 3 i:3 i + 3])`` for ``R`` (K, 2, 3, 3), ``dx`` (K, 6): a new array."""
    out = np.empty_like(R)
    E = np.empty((3, 3))
    for k in range(R.shape[0]):
        for i in range(2):
            so3.exp_to(dx[k, 3 * i:3 * i + 3], E)
            so3.mm_to(R[k, i], E, out[k, i])
    return out


@numba.njit(cache=True, nogil=True)
def sample_rotations(R, s, kf, dR):  # pragma: no cover - compiled
    """Per-sample orientations ``R[kf[i], s] dR[i]`` (N, 3, 3) of sensor ``s`` (``R`` (K, 2, 3, 3), ``kf`` (N,),
    ``dR`` (N, 3, 3) its preintegration)."""
    out = np.empty((kf.shape[0], 3, 3))
    for i in range(kf.shape[0]):
        so3.mm_to(R[kf[i], s], dR[i], out[i])
    return out


@numba.njit(cache=True, nogil=True)
def rotated_difference(R1, u, R2, v):  # pragma: no cover - compiled
    """``R1_i u_i - R2_i v_i`` (N, 3) (world-frame agreement residuals, unweighted)."""
    out = np.empty((R1.shape[0], 3))
    for i in range(R1.shape[0]):
        for a in range(3):
            out[i, a] = (R1[i, a, 0] * u[i, 0] + R1[i, a, 1] * u[i, 1] + R1[i, a, 2] * u[i, 2]
                         - R2[i, a, 0] * v[i, 0] - R2[i, a, 1] * v[i, 1] - R2[i, a, 2] * v[i, 2])
    return out


# --- the batches ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Point:
    """A linearisation point: the state (``R`` (K, 2, 3, 3), ``b`` (6,)) and both sensors' preintegration at
    ``b`` (:func:`factors.imu.preintegrate`: ``dR``, ``Jb`` (N, 3, 3), ``D``, ``J`` (K-1, 3, 3), ``var`` (K-1,))."""

    state: Any
    pre: list[tuple[Array, ...]]


class FactorBatch(Protocol):
    """One factor type of the graph."""

    def evaluate(self, point: Point, ne: NormalEquations | None) -> float:
        """The batch's robust cost at ``point``; with ``ne``, its rows added into ``ne``."""


def _arrays(ne: NormalEquations | None) -> tuple[Array, ...]:
    if ne is not None:
        return ne.H_diag, ne.H_off, ne.H_border, ne.H_pp, ne.g_x, ne.g_p
    z = np.zeros((0, 6, 6))
    return z, z, z, np.zeros((6, 6)), np.zeros((0, 6)), np.zeros(6)


@dataclass
class GyroBatch:
    """Gyroscope factors of one sensor between consecutive keyframes (:func:`factors.imu.gyro_row`)."""

    sensor: int

    def evaluate(self, point: Point, ne: NormalEquations | None) -> float:
        _, _, D, J, var = point.pre[self.sensor]
        if D.shape[0] == 0:
            return 0.0
        Hd, Ho, Hb, Hpp, gx, gp = _arrays(ne)
        return gyro_kernel(point.state.R, self.sensor, D, J, 1.0 / np.sqrt(var), Hd, Ho, Hb, Hpp, gx, gp,
                           ne is not None)


@dataclass
class GravityBatch:
    """Gravity-direction factors of one sensor, one per sample (:func:`factors.imu.gravity_row`), robust.

    ``kf`` (N,) keyframe of each sample, ``f`` (N, 3) specific force, ``inv_sigma`` (N,) (0: none),
    ``code``, ``k`` the robust loss (:mod:`factors.robust`).
    """

    sensor: int
    kf: Array
    f: Array
    inv_sigma: Array
    code: int
    k: float

    def evaluate(self, point: Point, ne: NormalEquations | None) -> float:
        dR, Jb = point.pre[self.sensor][:2]
        Hd, _, Hb, Hpp, gx, gp = _arrays(ne)
        return gravity_kernel(point.state.R, self.sensor, dR, Jb, self.kf, self.f, self.inv_sigma, self.code, self.k,
                              Hd, Hb, Hpp, gx, gp, ne is not None)


@dataclass
class AgreementBatch:
    """Agreement factors ``R1_i u_i = R2_i v_i``, one per sample and type (:func:`factors.joint.agreement_row`),
    robust, all types in one kernel pass (:func:`agreement_kernel`).

    ``names`` (P,) of the types ("hinge", "centre"), ``u``, ``v`` (P, N, 3), ``inv_sigma`` (P, N) (0: none), the
    rest as :class:`GravityBatch`.
    """

    names: tuple[str, ...]
    kf: Array
    u: Array
    v: Array
    inv_sigma: Array
    code: int
    k: float

    def evaluate(self, point: Point, ne: NormalEquations | None) -> float:
        (dR1, Jb1), (dR2, Jb2) = point.pre[0][:2], point.pre[1][:2]
        Hd, _, Hb, Hpp, gx, gp = _arrays(ne)
        return agreement_kernel(point.state.R, dR1, Jb1, dR2, Jb2, self.kf, self.u, self.v, self.inv_sigma, self.code,
                                self.k, Hd, Hb, Hpp, gx, gp, ne is not None)


@dataclass
class RowsBatch:
    """Factors given as rows by a function ``rows(state, jac) -> list of dicts`` with ``r`` (n, nr), ``robust``
    (bool) and, with ``jac``, ``k``, ``J0``, ``J1``, ``Jp`` as :meth:`NormalEquations.add` takes them (priors,
    a fixed-lag window's marginal)."""

    rows: Callable[[Any, bool], list[dict[str, Any]]]
    robust: str = "none"
    k: float = math.inf

    def evaluate(self, point: Point, ne: NormalEquations | None) -> float:
        total = 0.0
        for bt in self.rows(point.state, ne is not None):
            e = np.sqrt(np.sum(bt["r"] ** 2, axis=1))
            mode = self.robust if bt["robust"] else "none"
            total += float(robust_loss(e, mode, self.k).sum())
            if ne is not None:
                ne.add(bt["k"], bt["r"], J0=bt.get("J0"), J1=bt.get("J1"), Jp=bt.get("Jp"),
                       w=robust_weight(e, mode, self.k))
        return total
