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
    """

    huber_k: float = 1.345
    start_box: float = 0.1
    max_iter: int = 50
    tol: float = 1e-7
    equal_gravity: bool = True

    def __post_init__(self) -> None:
        for name in ("huber_k", "start_box", "tol"):
            check_params_field(name, getattr(self, name), 0.0, math.inf)
        if not is_integer(self.max_iter) or self.max_iter < 1:
            raise ValueError(f"invalid max_iter={self.max_iter!r} (valid: integer >= 1)")


def _transport(gyr: Array, acc: Array, t: Array) -> tuple[Array, Array]:
    """``f`` (N, 3) and ``K`` (N, 3, 3) with ``joint_centre_vectors(gyr, acc, r, t) = f + K r``."""
    f = joint_centre_vectors(gyr, acc, np.zeros(3), t)
    zero = np.zeros_like(acc)
    K = np.stack([joint_centre_vectors(gyr, zero, e, t) for e in np.eye(3)], axis=2)
    return f, K


def joint_centre_residual(r: Array, f: tuple[Array, Array], K: tuple[Array, Array]) -> tuple[Array, Array]:
    """Residual ``|f1 + K1 r1| - |f2 + K2 r2|`` (N,) m/s^2 and its Jacobian (N, 6) for ``r = (r1, r2)`` (6,) m."""
    u1 = f[0] + np.einsum("nij,j->ni", K[0], r[:3])
    u2 = f[1] + np.einsum("nij,j->ni", K[1], r[3:])
    n1 = np.linalg.norm(u1, axis=1)
    n2 = np.linalg.norm(u2, axis=1)
    J = np.empty((n1.size, 6))
    J[:, :3] = np.einsum("ni,nij->nj", u1, K[0]) / np.maximum(n1, 1e-12)[:, None]
    J[:, 3:] = -np.einsum("ni,nij->nj", u2, K[1]) / np.maximum(n2, 1e-12)[:, None]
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


def _shift(r: Array, axes: Array | None) -> Array:
    if axes is None:
        return r
    c = -0.5 * (r[:3] @ axes[0] + r[3:] @ axes[1])
    return np.r_[r[:3] + c * axes[0], r[3:] + c * axes[1]]


def _gauss_newton(r: Array, f: tuple[Array, Array], K: tuple[Array, Array], axes: Array | None,
                  p: JointCentreParams) -> tuple[Array, float, float, int, bool]:
    r = _shift(r, axes)
    converged = False
    it = 0
    s = 1.0
    for it in range(1, p.max_iter + 1):
        e, J = joint_centre_residual(r, f, K)
        if it <= _SCALE_ITERATIONS:  # then the scale stays fixed: IRLS on a fixed cost converges
            _, s = _huber_weights(e, p.huber_k)
        w = _huber_weights(e / s, p.huber_k, 1.0)[0]
        sw = np.sqrt(w)
        step = np.linalg.lstsq(J * sw[:, None], -e * sw, rcond=1e-10)[0]
        r_new = _shift(r + step, axes)
        moved = float(np.max(np.abs(r_new - r)))
        r = r_new
        if moved < p.tol:
            converged = True
            break
    e, _ = joint_centre_residual(r, f, K)
    return r, s, float(np.sqrt(np.mean(e * e))), it, converged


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
        ``n_used`` samples, ``axes`` (the axes used or None), ``params``.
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
    b = p.start_box
    corners = np.array(np.meshgrid([-b, b], [-b, b], [-b, b], indexing="ij")).reshape(3, -1).T
    starts = [np.zeros(6)] + [np.r_[c, c2] for c in corners for c2 in (c, -c)]
    # every start on evenly spread samples, the best refined on all
    sub = np.unique(np.linspace(0, f[0].shape[0] - 1, min(MULTISTART_SAMPLES, f[0].shape[0])).astype(int))
    fs, Ks = (f[0][sub], f[1][sub]), (K[0][sub], K[1][sub])
    best: tuple[float, Array] | None = None
    for r0 in starts:
        r, s, _, _, _ = _gauss_newton(r0, fs, Ks, ax, p)
        e, _ = joint_centre_residual(r, fs, Ks)
        cost = _robust_cost(e, s, p.huber_k) * s * s  # in (m/s^2)^2, comparable between starts
        if best is None or cost < best[0]:
            best = (cost, r)
    assert best is not None
    r, s, rms, it, conv = _gauss_newton(best[1], f, K, ax, p)
    e, J = joint_centre_residual(r, f, K)
    w, _ = _huber_weights(e, p.huber_k, s)
    H = (J * w[:, None]).T @ J
    cov = s * s * np.linalg.pinv(H, rcond=1e-10)
    unc = np.sqrt(np.maximum([np.trace(cov[:3, :3]), np.trace(cov[3:, 3:])], 0.0))
    info = {"residual_rms": rms, "residual_std": s, "uncertainty": unc, "iterations": it, "converged": conv,
            "starts": len(starts), "n_used": int(np.count_nonzero(ok)), "axes": ax, "params": asdict(p)}
    return r[:3].copy(), r[3:].copy(), info
