"""Heading drift factors: how the heading offset ``delta`` may change between samples.

Two process models on an unwrapped scalar ``delta`` (rad):

``"random_walk"`` (state ``[delta]``, dimension 1)
    ``delta_{k+1} = delta_k + w``, ``w ~ N(0, q_delta^2 dt)``: a ``BetweenFactor``
    with zero measurement and ``sigma = q_delta sqrt(dt)``.

``"constant_velocity"`` (state ``[delta, rate]``, dimension 2)
    ``delta_{k+1} = delta_k + dt rate_k + w_delta``, ``rate_{k+1} = rate_k + w_rate``
    with the integrated white-noise covariance

        Q = q_delta^2 [[dt, 0], [0, 0]] + q_rate^2 [[dt^3/3, dt^2/2], [dt^2/2, dt]].

    The rate is the drift of the heading offset (gyroscope-bias difference, slow
    disturbance change); it extrapolates ``delta`` through periods in which the
    joint axis is vertical and the hinge factor carries no information.

Both models are linear in the state, so their factors are exact as linear
``JacobianFactor`` s; for nonlinear graphs they are wrapped as built-in factors
(``BetweenFactorVector``, ``BetweenFactorRot2``, ``LinearContainerFactor``). A
``CustomFactor`` version of each is the reference.

Default noise densities (one set for simulation and rig data, see docs/smoothers.md):

- :data:`Q_RATE_DEFAULT`: the drift rate is what the gyroscope biases leave: with
  the odometry of bias-corrected rates, the error of the orientation stage's
  bias estimates (a few tenths of a deg/s, changing over tens of seconds:
  ``(0.3 deg/s) / sqrt(30 s)`` is about 0.001 rad/s/sqrt(s)).
- :data:`Q_DELTA_DEFAULT` (orientations only): a disturbance moves ``delta`` by
  tens of degrees within seconds (20 deg over 4 s: ``0.35 rad / sqrt(4 s)`` ~ 0.17
  rad/sqrt(s)); 0.05 rad/sqrt(s) balances that against the slow drift of
  magnetometer-free recordings (docs/smoothers.md).
- :data:`Q_DELTA_ODOMETRY` (with gyroscope odometry, :mod:`factors.odometry`): what
  is left once the odometry has taken out the heading changes the orientation
  estimates made: 0.001 rad/sqrt(s), tuned on simulation and rig data together.

References
----------
D. Laidig, P. Schauer, T. Seel, ICORR 2017, doi:10.1109/ICORR.2017.8009375
(heading offset ``delta(t)`` and the bias magnitudes quoted there).

Y. Bar-Shalom, X. R. Li, T. Kirubarajan, "Estimation with Applications to Tracking
and Navigation", Wiley 2001, sec. 6.2 (continuous white-noise acceleration model).

F. Dellaert and GTSAM contributors, https://github.com/borglab/gtsam.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "DRIFT_MODELS",
    "Q_DELTA_DEFAULT",
    "Q_RATE_DEFAULT",
    "Q_DELTA_ODOMETRY",
    "state_dim",
    "process_model",
    "whitened_process",
    "random_walk_factor",
    "random_walk_factor_rot2",
    "constant_velocity_jacobian_factor",
    "constant_velocity_factor",
    "drift_error",
    "drift_custom_factor",
    "state_prior_factor",
]

Array = NDArray[np.float64]

#: Drift models and their state dimension.
DRIFT_MODELS: dict[str, int] = {"random_walk": 1, "constant_velocity": 2}

#: Default white-noise density of ``delta`` itself, rad/sqrt(s) (orientations only).
Q_DELTA_DEFAULT = 0.05
#: Default white-noise density of ``delta - U`` with gyroscope odometry ``U``, rad/sqrt(s).
Q_DELTA_ODOMETRY = 0.001
#: Default white-noise density of the drift rate, rad/s/sqrt(s).
Q_RATE_DEFAULT = 0.001


def state_dim(model: str) -> int:
    """State dimension of a drift model (1 or 2)."""
    if model not in DRIFT_MODELS:
        raise ValueError(f'invalid drift model "{model}" (valid: {", ".join(DRIFT_MODELS)})')
    return DRIFT_MODELS[model]


def process_model(dt: ArrayLike, model: str, q_delta: float, q_rate: float = 0.0) -> tuple[Array, Array]:
    """Transition ``F`` and process covariance ``Q`` of each interval.

    Parameters
    ----------
    dt : (M,) s
        Sample intervals (> 0).
    model : {"random_walk", "constant_velocity"}
    q_delta : float, rad/sqrt(s)
        White-noise density of ``delta``.
    q_rate : float, rad/s/sqrt(s)
        White-noise density of the rate (``constant_velocity`` only).

    Returns
    -------
    F, Q : (M, d, d)
        ``x_{k+1} = F x_k + w``, ``w ~ N(0, Q)``.
    """
    d = state_dim(model)
    h = np.asarray(dt, dtype=float).reshape(-1)
    m = h.size
    if d == 1:
        return np.ones((m, 1, 1)), (q_delta**2 * h).reshape(m, 1, 1)
    F = np.zeros((m, 2, 2))
    F[:, 0, 0] = 1.0
    F[:, 0, 1] = h
    F[:, 1, 1] = 1.0
    Qm = np.empty((m, 2, 2))
    Qm[:, 0, 0] = q_delta**2 * h + q_rate**2 * h**3 / 3.0
    Qm[:, 0, 1] = Qm[:, 1, 0] = q_rate**2 * h**2 / 2.0
    Qm[:, 1, 1] = q_rate**2 * h
    return F, Qm


def whitened_process(dt: float, model: str, q_delta: float, q_rate: float = 0.0) -> tuple[Array, Array]:
    """``(A0, A1)`` (d, d) of the whitened residual ``e = A0 x_k + A1 x_{k+1} = L^-1 (x_{k+1} - F x_k)``.

    ``Q = L L^T`` is the process covariance of :func:`process_model`.
    """
    F, Qm = process_model(np.array([dt]), model, q_delta, q_rate)
    L = np.linalg.cholesky(Qm[0])
    Li = np.linalg.inv(L)
    return -Li @ F[0], Li


def random_walk_factor(k0: int, k1: int, dt: float, q_delta: float) -> Any:
    """Random walk of a Vector1 ``delta`` as the built-in ``BetweenFactorVector``, ``sigma = q sqrt(dt)``."""
    return gtsam.BetweenFactorVector(int(k0), int(k1), np.zeros(1),
                                     gtsam.noiseModel.Isotropic.Sigma(1, q_delta * math.sqrt(dt)))


def random_walk_factor_rot2(k0: int, k1: int, dt: float, q_delta: float) -> Any:
    """Random walk of a ``Rot2`` ``delta`` as the built-in ``BetweenFactorRot2``, ``sigma = q sqrt(dt)``."""
    return gtsam.BetweenFactorRot2(int(k0), int(k1), gtsam.Rot2(0.0),
                                   gtsam.noiseModel.Isotropic.Sigma(1, q_delta * math.sqrt(dt)))


def constant_velocity_jacobian_factor(k0: int, k1: int, dt: float, q_delta: float, q_rate: float,
                                      x0: ArrayLike | None = None, x1: ArrayLike | None = None) -> Any:
    """Constant-velocity process factor as a built-in linear ``gtsam.JacobianFactor``.

    Without ``x0``, ``x1``: on the absolute states, ``A0 x_k + A1 x_{k+1} = 0``.
    With them: the increment form ``A0 dx_k + A1 dx_{k+1} = -(A0 x0 + A1 x1)`` at that point.
    """
    A0, A1 = whitened_process(dt, "constant_velocity", q_delta, q_rate)
    b = np.zeros(2)
    if x0 is not None and x1 is not None:
        b = -(A0 @ np.asarray(x0, float) + A1 @ np.asarray(x1, float))
    return gtsam.JacobianFactor(int(k0), A0, int(k1), A1, b, gtsam.noiseModel.Unit.Create(2))


def constant_velocity_factor(k0: int, k1: int, dt: float, q_delta: float, q_rate: float) -> Any:
    """Constant-velocity process factor for nonlinear graphs: a built-in ``LinearContainerFactor``.

    Wraps :func:`constant_velocity_jacobian_factor` linearised at zero, which makes
    its error ``0.5 |A0 x_k + A1 x_{k+1}|^2`` on the absolute Vector2 states (exact:
    the model is linear).
    """
    z = gtsam.Values()
    z.insert(int(k0), np.zeros(2))
    z.insert(int(k1), np.zeros(2))
    return gtsam.LinearContainerFactor(constant_velocity_jacobian_factor(k0, k1, dt, q_delta, q_rate), z)


def drift_error(F: Array, this: Any, values: Any, jacobians: list | None) -> Array:
    """Error function ``x_{k+1} - F x_k`` of :func:`drift_custom_factor` (bind ``F`` with ``functools.partial``)."""
    x0 = values.atVector(this.keys()[0])
    x1 = values.atVector(this.keys()[1])
    if jacobians is not None:
        jacobians[0] = -F
        jacobians[1] = np.eye(F.shape[0])
    return x1 - F @ x0


def drift_custom_factor(k0: int, k1: int, dt: float, model: str, q_delta: float, q_rate: float = 0.0) -> Any:
    """Either drift model as a ``gtsam.CustomFactor`` (reference), noise ``Gaussian.Covariance(Q)``."""
    F, Qm = process_model(np.array([dt]), model, q_delta, q_rate)
    noise = gtsam.noiseModel.Gaussian.Covariance(Qm[0])
    return gtsam.CustomFactor(noise, [int(k0), int(k1)], functools.partial(drift_error, np.array(F[0])))


def state_prior_factor(key: int, mean: ArrayLike, std: ArrayLike) -> Any:
    """Prior on the first state (``[delta]`` or ``[delta, rate]``) as a built-in ``PriorFactorVector``."""
    m = np.atleast_1d(np.asarray(mean, dtype=float))
    s = np.atleast_1d(np.asarray(std, dtype=float))
    return gtsam.PriorFactorVector(int(key), m, gtsam.noiseModel.Diagonal.Sigmas(s))
