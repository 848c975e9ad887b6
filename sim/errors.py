"""Model errors of the paper's sensitivity study (Sec. III-D).

- Sensor-to-segment error ES: both IMUs are mounted rotated by random angles about
  random axes relative to their nominal mounting; the estimator still gets the
  nominal joint axes. ES is the sum of the two absolute rotation angles.
- Joint-constraint violation EJ: segment 2 additionally rotates sinusoidally
  about the 2nd (x') and 3rd (y'') joint axis (z-x'-y'' order, ISB), with random
  amplitudes and phases. EJ is the sum of the two amplitudes.

In both cases the total is split at random, ``(u E, (1 - u) E)`` with ``u ~ U(0, 1)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from imujoint import quat as Q

from ._check import check_range
from .motion import Signal

__all__ = ["MountingError", "mounting_error", "joint_violation", "EJ_FREQUENCIES"]

Array = NDArray[np.float64]

#: Frequencies (Hz) of the rotations about the 2nd and 3rd joint axis.
EJ_FREQUENCIES = (0.37, 0.53)


@dataclass(frozen=True)
class MountingError:
    """Rotation of each IMU relative to its nominal mounting.

    Attributes
    ----------
    quat1, quat2 : (4,)
        Actual-to-nominal sensor rotation: ``q_sensor = q_nominal * quat_i``.
    angles : (2,) rad
        Rotation angles (>= 0); their sum is ES.
    axes : (2, 3)
        Unit rotation axes in the nominal sensor frames.
    """

    quat1: Array
    quat2: Array
    angles: Array
    axes: Array


def mounting_error(es: float, rng: np.random.Generator) -> MountingError:
    """Random sensor-to-segment error of total angle ``es`` (rad, >= 0)."""
    check_range("es", es, 0.0, 2.0 * math.pi)
    u = rng.uniform()
    axes = Q.normalize(rng.standard_normal((2, 3)))
    angles = np.array([u * es, (1.0 - u) * es])
    q = Q.from_axis_angle(axes, angles)
    return MountingError(q[0], q[1], angles, axes)


def joint_violation(ej: float, rng: np.random.Generator) -> tuple[Signal, Signal]:
    """Sinusoidal rotations ``beta(t)`` (about x') and ``gamma(t)`` (about y''), rad, amplitudes summing to ``ej``.

    Frequencies :data:`EJ_FREQUENCIES`, phases uniform in [0, 2 pi).
    """
    check_range("ej", ej, 0.0, math.pi)
    u = rng.uniform()
    ph = rng.uniform(0.0, 2.0 * math.pi, 2)
    amps = (u * ej, (1.0 - u) * ej)
    return tuple(  # type: ignore[return-value]
        Signal((a,), (f,), (float(p),)) for a, f, p in zip(amps, EJ_FREQUENCIES, ph)
    )
