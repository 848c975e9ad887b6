"""Joint-centre (lever-arm) identification from the raw signals: :func:`estimate_joint_centre`.

Both sensors' specific forces, transported to the joint centre, are the specific force of one
point; their norms agree whatever the two orientations (Seel, Schauer, Raisch 2012):

    e_k(r1, r2) = |u1_k(r1)| - |u2_k(r2)|,    u_i(r) = f_i + w_i x (w_i x r) + dw_i x r = f_i + K_i r

with ``r_i`` (3,) m from sensor ``i`` to the joint centre in its own frame (the lever arms of
:class:`~estimators.joint_graph.JointGraphSmoother`), ``f`` the specific force, ``w`` and ``dw`` the
angular rate and acceleration. ``u`` is :func:`factors.joint.joint_centre_vectors`, the vector the
graph's joint-centre factor compares, so the identified lever arms are those that factor needs
(``K_i`` is taken from it, column by column: it is linear in ``r``).

The lever arms are the robust (Huber, scale re-estimated from the residuals' MAD every iteration)
Gauss-Newton solution of ``e``, started from zero and from the eight corners ``+-0.1`` m of each
sensor's coordinate box (the cost has local minima), each on 1,000 evenly spread samples; the one of
smallest robust cost is refined on all samples.

For a hinge every point of the axis is a joint centre: ``(r1 + c j1, r2 + c j2)`` fits as well for
every ``c``. With the axes given, that direction is removed: each step is the minimum-norm
least-squares step and the solution is shifted along the axes to the point closest to both sensors,
``c = -(r1.j1 + r2.j2) / 2`` (Seel et al. 2012, Sect. IV). Without the axes (a joint with more
degrees of freedom) the centre is a point and the full 6-vector is estimated.

Both accelerometers are scaled to a common gravity magnitude first (each sensor's median ``|f|``, as in
the joint graph; ``equal_gravity``): a 3 % gain error of one of them (the rig) otherwise biases the norm
comparison.

Constant accelerometer biases ``b1``, ``b2`` (3,) m/s^2 (sensor frames, ``estimate_bias``) are estimated with
the lever arms, ``e_k = |f1_k - s1 b1 + K1_k r1| - |f2_k - s2 b2 + K2_k r2|`` (``s_i`` the gravity scale),
each component under a zero-mean prior of std :data:`estimators.acc_bias.ACC_BIAS_PRIOR_STD`: an
uncalibrated MEMS offset of 0.15 m/s^2 otherwise shifts every residual by as much as the rotational terms
of 10 cm lever arms at 1 rad/s, and the lever arms come out 1-3 cm off. Two combinations are held at zero
exactly (left out of the unknowns; their reported uncertainty is the prior's), since model error (joint
play, a gain difference) would otherwise pass as bias there: for a hinge, equal biases along both axes
(``s1 b1 = c j1``, ``s2 b2 = c j2``, which no norm sees: ``R1 j1 = R2 j2``), and each sensor's bias along
its mean specific force, opposite in sign (mostly gravity: it offsets ``e`` by a constant, as a gain
difference left by ``equal_gravity`` does; measured on the horizontal-axis simulation, estimating it moved
the lever arms 1.5-2.3 mm away from the truth and took up 0.3-0.5 m/s^2 where there was no bias).

References
----------
T. Seel, T. Schauer, J. Raisch, "Joint axis and position estimation from inertial measurement data by
exploiting kinematic constraints", IEEE CCA 2012, doi:10.1109/CCA.2012.6402423.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from factors.joint import joint_centre_vectors
from imujoint import Recording
from imujoint.checks import is_integer
from imujoint.recording import InputError

from .acc_bias import ACC_BIAS_PRIOR_STD
from .base import check_params_field

__all__ = ["JointCentreParams", "estimate_joint_centre", "joint_centre_residual", "centre_shift_error"]

Array = NDArray[np.float64]
_MAD = 1.4826
#: Samples (evenly spread) on which every start is fitted before the full-data refinement from the best
MULTISTART_SAMPLES = 1000
#: Iterations in which the residual scale of the Huber weights is re-estimated (then fixed)
_SCALE_ITERATIONS = 5


@dataclass(frozen=True, kw_only=True)
class JointCentreParams:
    """Parameters of :func:`estimate_joint_centre`.

    Attributes
    ----------
    huber_k : float
        Huber threshold in units of the residual's robust std (1.4826 MAD). Default 1.345 (95 %
        efficiency under normal errors; the residual has heavy tails from impacts and joint play).
    start_box : float, m
        Half-width of the box of starting points (besides zero). Default 0.1 m: body segments and rigs
        place sensors within 0.3 m of a joint, and the fit converges from within about half that.
    max_iter : int
        Gauss-Newton iterations per start. Default 50.
    tol : float, m
        Convergence: step below ``tol``. Default 1e-7 m.
    equal_gravity : bool
        Scale both accelerometers to their mean median ``|f|`` first, as the joint graph does before its
        joint-centre factor (so the lever arms fit the vectors that factor compares). Default True: it
        removes a gain error of one accelerometer (a rig sensor reads 9.47 m/s^2 at rest); with exact
        accelerometers and strong translations (medians of ``|f|`` that differ by motion) it costs accuracy.
    estimate_bias : bool
        Estimate constant accelerometer biases with the lever arms (see the module), under a zero-mean prior
        of std ``bias_prior_std`` per component. Default True (measured in docs/joint_graph.md, "Lever arms
        identified from the raw signals").
    bias_prior_std : float, m/s^2
        Default :data:`estimators.acc_bias.ACC_BIAS_PRIOR_STD` (0.5: an uncalibrated MEMS zero-g offset).
    """

    huber_k: float = 1.345
    start_box: float = 0.1
    max_iter: int = 50
    tol: float = 1e-7
    equal_gravity: bool = True
    estimate_bias: bool = True
    bias_prior_std: float = ACC_BIAS_PRIOR_STD

    def __post_init__(self) -> None:
        for name in ("huber_k", "start_box", "tol", "bias_prior_std"):
            check_params_field(name, getattr(self, name), 0.0, math.inf)
        for name in ("equal_gravity", "estimate_bias"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"invalid {name}={getattr(self, name)!r} (valid: True or False)")
        if not is_integer(self.max_iter) or self.max_iter < 1:
            raise ValueError(f"invalid max_iter={self.max_iter!r} (valid: integer >= 1)")


def _transport(gyr: Array, acc: Array, t: Array) -> tuple[Array, Array]:
    """``f`` (N, 3) and ``K`` (N, 3, 3) with ``joint_centre_vectors(gyr, acc, r, t) = f + K r``."""
    f = joint_centre_vectors(gyr, acc, np.zeros(3), t)
    zero = np.zeros_like(acc)
    K = np.stack([joint_centre_vectors(gyr, zero, e, t) for e in np.eye(3)], axis=2)
    return f, K


def joint_centre_residual(x: Array, f: tuple[Array, Array], K: tuple[Array, Array],
                          scale: ArrayLike = (1.0, 1.0)) -> tuple[Array, Array]:
    """Residual ``|f1 - s1 b1 + K1 r1| - |f2 - s2 b2 + K2 r2|`` (N,) m/s^2 and its Jacobian (N, len(x)).

    ``x`` is ``(r1, r2)`` (6,) m, or ``(r1, r2, b1, b2)`` (12,) with the accelerometer biases (m/s^2, sensor
    frames; zero when absent); ``scale`` ``(s1, s2)`` the factors the specific forces were multiplied by.
    """
    x = np.asarray(x, dtype=float)
    s1, s2 = (float(v) for v in np.asarray(scale, dtype=float))
    u1 = f[0] + np.einsum("nij,j->ni", K[0], x[:3])
    u2 = f[1] + np.einsum("nij,j->ni", K[1], x[3:6])
    if x.size == 12:
        u1 = u1 - s1 * x[6:9]
        u2 = u2 - s2 * x[9:12]
    elif x.size != 6:
        raise ValueError(f"joint_centre_residual: expected x of 6 or 12 entries, got {x.size}")
    n1 = np.linalg.norm(u1, axis=1)
    n2 = np.linalg.norm(u2, axis=1)
    d1 = u1 / np.maximum(n1, 1e-12)[:, None]
    d2 = u2 / np.maximum(n2, 1e-12)[:, None]
    J = np.empty((n1.size, x.size))
    J[:, :3] = np.einsum("ni,nij->nj", d1, K[0])
    J[:, 3:6] = -np.einsum("ni,nij->nj", d2, K[1])
    if x.size == 12:
        J[:, 6:9] = -s1 * d1
        J[:, 9:12] = s2 * d2
    return n1 - n2, J


def _huber_weights(e: Array, k: float, scale: float | None = None) -> tuple[Array, float]:
    """Huber weights of ``e`` and the scale used (``scale``, or the robust std 1.4826 MAD of ``e``)."""
    s = _MAD * float(np.median(np.abs(e - np.median(e)))) if scale is None else scale
    s = max(s, 1e-12)
    a = np.abs(e) / s
    return np.where(a <= k, 1.0, k / np.maximum(a, 1e-300)), s


def _robust_cost(e: Array, s: float, k: float) -> float:
    a = np.abs(e) / s
    return float(np.sum(np.where(a <= k, 0.5 * a * a, k * a - 0.5 * k * k)))


def _shift(x: Array, axes: Array | None) -> Array:
    if axes is None:
        return x
    c = -0.5 * (x[:3] @ axes[0] + x[3:6] @ axes[1])
    return np.r_[x[:3] + c * axes[0], x[3:6] + c * axes[1], x[6:]]


def _min_norm_step(A: Array, y: Array) -> Array:
    """Minimum-norm least-squares solution of ``A x = y`` (``A`` (M, n), n <= 12), singular values below
    1e-6 of the largest dropped (the free shift along a hinge's axes), by the eigendecomposition of the
    n x n normal matrix: LAPACK's least squares on the tall ``A`` is 50x slower under a busy BLAS pool."""
    w, V = np.linalg.eigh(A.T @ A)
    keep = w > 1e-12 * max(float(w[-1]), 1e-300)
    return V[:, keep] @ ((V[:, keep].T @ (A.T @ y)) / w[keep])


def _bias_basis(axes: Array | None, scale: ArrayLike, hold: Array | None = None) -> Array:
    """Orthonormal basis (6, m) of the biases ``(b1, b2)`` estimated: the complement of those held at zero.

    ``s1 b1 = c j1``, ``s2 b2 = c j2`` changes no residual (``R1 j1 = R2 j2``: both norms change alike); an
    approximate hinge makes it weakly visible, and thousands of samples would then outweigh the prior with
    what is joint play, not bias, so it is held at zero exactly (as :func:`estimators.acc_bias.fit_acc_bias`).
    ``hold`` (k, 6): further directions held at zero (:func:`_offset_direction`).
    """
    rows = [] if hold is None else list(np.atleast_2d(hold))
    if axes is not None:
        s1, s2 = (float(v) for v in np.asarray(scale, dtype=float))
        rows.append(np.r_[axes[0] / s1, axes[1] / s2])
    if not rows:
        return np.eye(6)
    U, sv, _ = np.linalg.svd(np.array(rows).T, full_matrices=True)
    k = int(np.count_nonzero(sv > 1e-9 * sv[0]))
    return U[:, k:]


def _offset_direction(f: tuple[Array, Array], scale: ArrayLike) -> Array:
    """The biases (6,) whose change of ``e`` is closest to a constant offset, ``(-s1 m1, s2 m2)`` with ``m_i`` the
    mean direction of ``f_i`` (mostly gravity): each sensor's bias along its mean specific force, which a gain
    difference between the accelerometers (``equal_gravity`` removes it only where both sensors' medians of
    ``|f|`` differ by gain alone) mimics; unobservable when the sensors hardly tilt."""
    s1, s2 = (float(v) for v in np.asarray(scale, dtype=float))
    m = [np.mean(fi / np.maximum(np.linalg.norm(fi, axis=1), 1e-12)[:, None], axis=0) for fi in f]
    return np.r_[-s1 * m[0], s2 * m[1]]


def _gauss_newton(x: Array, f: tuple[Array, Array], K: tuple[Array, Array], axes: Array | None, p: JointCentreParams,
                  scale: Array, hold: Array | None = None) -> tuple[Array, float, float, int, bool]:
    """Robust Gauss-Newton from ``x`` (6,) or (12,) with biases: the solution, residual scale, rms, iterations,
    converged. With biases, the prior rows ``b / bias_prior_std`` join the whitened residual ``e / s``."""
    x = _shift(x, axes)
    nb = x.size - 6
    P = _bias_basis(axes, scale, hold) if nb else np.zeros((0, 0))
    converged = False
    it = 0
    s = 1.0
    for it in range(1, p.max_iter + 1):
        e, J = joint_centre_residual(x, f, K, scale)
        if it <= _SCALE_ITERATIONS:  # then the scale stays fixed: IRLS on a fixed cost converges
            _, s = _huber_weights(e, p.huber_k)
        w = _huber_weights(e / s, p.huber_k, 1.0)[0]
        sw = np.sqrt(w) / s
        A, y = J * sw[:, None], -e * sw
        if nb:  # the biases as x[6:] = P z (z = P^T x[6:]), the prior on z: |z| = |x[6:]|
            m = P.shape[1]
            A = np.vstack([np.c_[A[:, :6], A[:, 6:] @ P], np.c_[np.zeros((m, 6)), np.eye(m) / p.bias_prior_std]])
            y = np.r_[y, -(P.T @ x[6:]) / p.bias_prior_std]
        step = _min_norm_step(A, y)
        if nb:
            step = np.r_[step[:6], P @ step[6:]]
        x_new = _shift(x + step, axes)
        moved = float(np.max(np.abs(x_new[:6] - x[:6])))
        x = x_new
        if moved < p.tol:
            converged = True
            break
    e, _ = joint_centre_residual(x, f, K, scale)
    return x, s, float(np.sqrt(np.mean(e * e))), it, converged


def centre_shift_error(r_est: tuple[ArrayLike, ArrayLike], r_ref: tuple[ArrayLike, ArrayLike],
                       axes: tuple[ArrayLike, ArrayLike] | None = None) -> float:
    """Distance (m) between two joint-centre estimates ``(r1, r2)``, up to the shift along a hinge's axes.

    ``sqrt(min_c |d1 - c j1|^2 + |d2 - c j2|^2)`` with ``d_i = r_est_i - r_ref_i``: for a hinge every
    point of the axis is a joint centre. Without ``axes``: ``sqrt(|d1|^2 + |d2|^2)``.
    """
    d = np.r_[np.asarray(r_est[0], dtype=float) - np.asarray(r_ref[0], dtype=float),
              np.asarray(r_est[1], dtype=float) - np.asarray(r_ref[1], dtype=float)]
    if axes is not None:
        j = np.r_[np.asarray(axes[0], dtype=float), np.asarray(axes[1], dtype=float)]
        d = d - (d @ j) / (j @ j) * j
    return float(np.linalg.norm(d))


def estimate_joint_centre(rec: Recording, *, axes: tuple[ArrayLike, ArrayLike] | None | str = "recording",
                          params: JointCentreParams | None = None) -> tuple[Array, Array, dict[str, Any]]:
    """Lever arms ``(r1, r2)`` (3,) m from each sensor to the joint centre, sensor frames, and ``info``.

    Parameters
    ----------
    rec : Recording
        Needs ``t``, ``gyr1``, ``gyr2`` (rad/s), ``acc1``, ``acc2`` (m/s^2); rows with a NaN in any of
        them (or a neighbour, for the angular acceleration) are left out.
    axes : "recording", None or ((3,), (3,))
        The hinge axes that fix the free shift along the axis: "recording" (default) the recording's
        ``axis1``, ``axis2`` where present (else None), None a point joint (no free direction), or two
        axes (unit, consistent signs).
    params : JointCentreParams, optional

    Returns
    -------
    r1, r2 : (3,) m
    info : dict
        ``residual_rms`` (m/s^2, of ``e`` at the solution), ``residual_std`` (robust scale),
        ``uncertainty`` (2,) m (square root of the trace of each sensor's block of the Gauss-Newton
        covariance, the residual taken as white), ``iterations``, ``converged``, ``starts`` (number),
        ``n_used`` samples, ``axes`` (the axes used or None), ``params``; with ``estimate_bias``
        ``acc_bias1``, ``acc_bias2`` (3,) m/s^2 (subtract from each accelerometer's raw signal) and
        ``acc_bias_uncertainty`` (2, 3) m/s^2 (their Gauss-Newton stds with the prior: near the prior's std
        where the data cannot see a component).
    """
    p = params or JointCentreParams()
    if not isinstance(rec, Recording):
        raise InputError(f"estimate_joint_centre: expected an imujoint.Recording, got {type(rec).__name__}")
    rec.require("gyr1", "gyr2", "acc1", "acc2", who="estimate_joint_centre")
    if isinstance(axes, str):
        if axes != "recording":
            raise InputError(f'estimate_joint_centre: expected axes "recording", None or two 3-vectors, got "{axes}"')
        ax = None if rec.axis1 is None or rec.axis2 is None else np.stack([rec.axis1, rec.axis2])
    elif axes is None:
        ax = None
    else:
        ax = np.asarray(axes, dtype=float)
        if ax.shape != (2, 3) or not np.isfinite(ax).all() or np.any(np.linalg.norm(ax, axis=1) == 0):
            raise InputError(f"estimate_joint_centre: expected two finite non-zero axes of shape (2, 3), "
                             f"got shape {ax.shape}")
    if ax is not None:
        ax = ax / np.linalg.norm(ax, axis=1, keepdims=True)
    t = np.asarray(rec.t, dtype=float)
    gyr = [np.asarray(rec.gyr1, dtype=float), np.asarray(rec.gyr2, dtype=float)]
    acc = [np.asarray(rec.acc1, dtype=float), np.asarray(rec.acc2, dtype=float)]
    g = [float(np.nanmedian(np.linalg.norm(a, axis=1))) for a in acc]
    if not all(math.isfinite(x) and x > 0 for x in g):
        raise InputError("estimate_joint_centre: an accelerometer has no valid row")
    gm = 0.5 * (g[0] + g[1])
    scale = [gm / g[i] if p.equal_gravity else 1.0 for i in range(2)]
    fK = [_transport(gyr[i], acc[i] * scale[i], t) for i in range(2)]
    ok = np.ones(t.size, dtype=bool)
    for f, K in fK:
        ok &= np.isfinite(f).all(axis=1) & np.isfinite(K).all(axis=(1, 2))
    if np.count_nonzero(ok) < 20:
        raise InputError(f"estimate_joint_centre: expected at least 20 samples with both sensors' gyroscope and "
                         f"accelerometer (and their neighbours), got {int(np.count_nonzero(ok))}")
    f = (fK[0][0][ok], fK[1][0][ok])
    K = (fK[0][1][ok], fK[1][1][ok])
    nb = 6 if p.estimate_bias else 0
    sc = np.asarray(scale)
    hold = _offset_direction(f, sc)[None] if nb else None
    b = p.start_box
    corners = np.array(np.meshgrid([-b, b], [-b, b], [-b, b], indexing="ij")).reshape(3, -1).T
    starts = [np.zeros(6 + nb)] + [np.r_[c, c2, np.zeros(nb)] for c in corners for c2 in (c, -c)]
    # every start on evenly spread samples, the best refined on all
    sub = np.unique(np.linspace(0, f[0].shape[0] - 1, min(MULTISTART_SAMPLES, f[0].shape[0])).astype(int))
    fs, Ks = (f[0][sub], f[1][sub]), (K[0][sub], K[1][sub])
    best: tuple[float, Array] | None = None
    for x0 in starts:
        x, s, _, _, _ = _gauss_newton(x0, fs, Ks, ax, p, sc, hold)
        e, _ = joint_centre_residual(x, fs, Ks, sc)
        # in (m/s^2)^2, comparable between starts (the prior's term in the same units)
        cost = (_robust_cost(e, s, p.huber_k) + 0.5 * float(np.sum((x[6:] / p.bias_prior_std) ** 2))) * s * s
        if best is None or cost < best[0]:
            best = (cost, x)
    assert best is not None
    x, s, rms, it, conv = _gauss_newton(best[1], f, K, ax, p, sc, hold)
    e, J = joint_centre_residual(x, f, K, sc)
    w, _ = _huber_weights(e, p.huber_k, s)
    H = (J * w[:, None]).T @ J / (s * s)
    if nb:  # in the coordinates (r, z) of the Gauss-Newton, then back to (r, b)
        Pb = _bias_basis(ax, sc, hold)
        T = np.zeros((12, 6 + Pb.shape[1]))
        T[:6, :6] = np.eye(6)
        T[6:, 6:] = Pb
        Hz = T.T @ H @ T
        Hz[6:, 6:] += np.eye(T.shape[1] - 6) / p.bias_prior_std**2
        cov = T @ np.linalg.pinv(Hz, rcond=1e-10) @ T.T
        # the combinations held at zero are known only as well as the prior says
        held = np.eye(6) - T[6:, 6:] @ T[6:, 6:].T
        cov[6:, 6:] += p.bias_prior_std**2 * held
    else:
        cov = np.linalg.pinv(H, rcond=1e-10)
    unc = np.sqrt(np.maximum([np.trace(cov[:3, :3]), np.trace(cov[3:6, 3:6])], 0.0))
    info = {"residual_rms": rms, "residual_std": s, "uncertainty": unc, "iterations": it, "converged": conv,
            "starts": len(starts), "n_used": int(np.count_nonzero(ok)), "axes": ax, "params": asdict(p)}
    if nb:
        info.update(acc_bias1=x[6:9].copy(), acc_bias2=x[9:12].copy(),
                    acc_bias_uncertainty=np.sqrt(np.maximum(np.diag(cov)[6:], 0.0)).reshape(2, 3))
    return x[:3].copy(), x[3:6].copy(), info
