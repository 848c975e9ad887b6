"""Simulation backend: two IMUs across an approximate hinge joint, with truth.

``sim.simulate(...)`` builds one scenario (motion, IMU signals, magnetic field,
model errors, vqf fusion) and returns an :class:`imujoint.Recording`. Modules:

- :mod:`sim.motion`: analytic two-segment motion (finger and knee scale)
- :mod:`sim.imu`: accelerometer, gyroscope (time-variant bias) and magnetometer model
- :mod:`sim.field`: earth field, recorded (BROAD) and dipole disturbances
- :mod:`sim.errors`: sensor-to-segment error ES and joint-constraint violation EJ
- :mod:`sim.scenario`: :func:`simulate`

See ``docs/simulation.md``.
"""

from .errors import joint_violation, mounting_error
from .field import DipoleField, DisturbanceWindow, EarthField, RecordedField
from .imu import ImuParams
from .motion import FINGER, KNEE, MotionParams
from .scenario import DISTURBANCES, NOMINAL_AXIS, ORIENTATIONS, heading_error, simulate

__all__ = [
    "simulate",
    "heading_error",
    "MotionParams",
    "ImuParams",
    "EarthField",
    "DisturbanceWindow",
    "RecordedField",
    "DipoleField",
    "mounting_error",
    "joint_violation",
    "FINGER",
    "KNEE",
    "DISTURBANCES",
    "ORIENTATIONS",
    "NOMINAL_AXIS",
]
