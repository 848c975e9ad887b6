"""Magnetic fields: the homogeneous earth field and two inhomogeneous disturbances.

All fields are in uT in the earth frame (ENU, z up; magnetic north along +y for
zero declination, which is vqf's 9D reference frame).

Disturbances act inside a :class:`DisturbanceWindow` (smooth raised-cosine ramps,
homogeneous field outside, in particular during the warm-up):

- :class:`RecordedField`: the field recorded in BROAD trials 30/31 (an IMU
  moved by hand near a small magnet, field extracted with optical motion capture
  as ``opt_quat * imu_mag * opt_quat^-1``), replayed as a time series. The
  deviation from the trial's homogeneous field is amplified, the replay slowed
  down, and sensor 2 replays the recording ``lag`` seconds ahead of sensor 1 so
  that the two sensors see different parts of the disturbance.
- :class:`DipoleField`: magnetic dipoles placed near the joint's path; the field
  of each dipole is evaluated at the sensor position.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np
from numpy.typing import ArrayLike, NDArray

from imujoint import quat as Q

from ._check import check_choice, check_range

__all__ = [
    "EarthField",
    "DisturbanceWindow",
    "RecordedField",
    "DipoleField",
    "load_broad_field",
    "dipole_field",
    "dip_angle",
    "field_heading",
]

Array = NDArray[np.float64]
#: mu_0 / (4 pi) in uT m / A (1e-7 T m / A).
MU0_4PI_UT = 0.1


@dataclass(frozen=True, kw_only=True)
class EarthField:
    """Homogeneous earth field.

    Attributes
    ----------
    norm : float, uT
        Field strength. Default 49 uT (central Europe).
    dip : float, rad
        Inclination below the horizontal. Default 65 deg.
    declination : float, rad
        Heading of the horizontal component, counter-clockwise from +y (north). Default 0.
    """

    norm: float = 49.0
    dip: float = math.radians(65.0)
    declination: float = 0.0

    def __post_init__(self) -> None:
        check_range("norm", self.norm, 0.0, 1e4, lo_open=True)
        check_range("dip", self.dip, -math.pi / 2, math.pi / 2)
        check_range("declination", self.declination, -math.pi, math.pi)

    def vector(self) -> Array:
        """Field vector (3,) uT in ENU: ``norm * (-sin(decl) cos(dip), cos(decl) cos(dip), -sin(dip))``."""
        h = self.norm * math.cos(self.dip)
        return np.array([-math.sin(self.declination) * h, math.cos(self.declination) * h,
                         -self.norm * math.sin(self.dip)])


@dataclass(frozen=True, kw_only=True)
class DisturbanceWindow:
    """When the disturbance acts, in seconds of the scored time (0 = first scored sample).

    Attributes
    ----------
    onset : float, s
        Start of the fade-in. Default 2 s.
    duration : float, s
        From the start of the fade-in to the end of the fade-out. Default 18 s (valid >= 2 ramps).
    ramp : float, s
        Length of each raised-cosine fade. Default 1 s.
    """

    onset: float = 2.0
    duration: float = 18.0
    ramp: float = 1.0

    def __post_init__(self) -> None:
        check_range("onset", self.onset, -1e6, 1e6)
        check_range("ramp", self.ramp, 0.0, 1e6)
        check_range("duration", self.duration, 2.0 * self.ramp, 1e6)

    def envelope(self, t: ArrayLike) -> Array:
        """Weight (N,) in [0, 1] of the disturbance at scored times ``t`` (N,) s."""
        tt = np.asarray(t, dtype=float)
        if self.ramp == 0.0:
            return ((tt >= self.onset) & (tt <= self.onset + self.duration)).astype(float)
        up = np.clip((tt - self.onset) / self.ramp, 0.0, 1.0)
        down = np.clip((self.onset + self.duration - tt) / self.ramp, 0.0, 1.0)
        return 0.5 - 0.5 * np.cos(np.pi * np.minimum(up, down))


@lru_cache(maxsize=1)
def load_broad_field() -> dict[str, Array]:
    """The shipped BROAD field table ``sim/data/broad_field.npz`` (see ``sim/data/README.md``).

    Keys: ``rate`` (Hz), ``trials``, and per trial ``field_<k>`` (M, 3) uT
    (earth frame, 100 Hz), ``ref_<k>`` (3,) uT (homogeneous reference),
    ``start_<k>`` (s, start of the strongest window).
    """
    with resources.files("sim").joinpath("data/broad_field.npz").open("rb") as fh, np.load(fh) as d:
        out = {k: np.array(d[k]) for k in d.files}
    for v in out.values():
        v.setflags(write=False)
    return out


_TRIALS = (30, 31)


@dataclass(frozen=True, kw_only=True)
class RecordedField:
    """Replay of a recorded inhomogeneous field (BROAD) as a time series.

    Sensor ``i`` sees ``B_earth + w(t) * amplification * (B_rec(tau_i(t)) - B_ref)``
    with ``tau_1(t) = start + speed * (t - onset)``, ``tau_2(t) = tau_1(t + lag)``,
    ``w`` the window envelope, and sensor 2's deviation turned by ``turn2`` about
    the vertical.

    Attributes
    ----------
    trial : {30, 31}
        BROAD trial. Default 30.
    amplification : float
        Factor on the recorded deviation from the homogeneous field. Default 5
        (dip and heading then vary by about 100 deg; 1 replays the recording as is).
    speed : float
        Replay speed (1 = as recorded). Default 1/3 (three times slower).
    lag : float, s
        How far (in simulated seconds) sensor 2 runs ahead of sensor 1 in the
        replay. Default 5 s.
    turn2 : float, rad
        Rotation about the vertical applied to sensor 2's deviation (the same
        disturbance seen from another azimuth). Default 75 deg. With
        ``lag = turn2 = 0`` both sensors see the same field and their heading
        errors nearly cancel in the relative orientation.
    start : float or None, s
        Recording time at which sensor 1's replay starts; None (default) takes the
        strongest window found by the extraction script.

    The defaults (amplification 5, speed 1/3, lag 5 s, turn2 75 deg) are the
    paper-strength case: with ``vqf9d_norej`` fusion the uncorrected joint angle
    has an RMSE of about 26 deg (the paper: 26.0 deg).
    """

    trial: int = 30
    amplification: float = 5.0
    speed: float = 1.0 / 3.0
    lag: float = 5.0
    start: float | None = None
    turn2: float = math.radians(75.0)

    def __post_init__(self) -> None:
        check_choice("trial", self.trial, _TRIALS)
        check_range("amplification", self.amplification, 0.0, 100.0)
        check_range("speed", self.speed, 0.0, 100.0, lo_open=True)
        check_range("lag", self.lag, -60.0, 60.0)
        check_range("turn2", self.turn2, -math.pi, math.pi)
        if self.start is not None:
            check_range("start", self.start, 0.0, 1e6)

    def deviation(self, t: ArrayLike, window: DisturbanceWindow, sensor: int) -> Array:
        """Amplified deviation (N, 3) uT seen by sensor 1 or 2 at scored times ``t`` (N,) s, before the envelope."""
        check_choice("sensor", sensor, (1, 2))
        d = load_broad_field()
        rate = float(d["rate"])
        table = d[f"field_{self.trial}"].astype(float)
        ref = d[f"ref_{self.trial}"].astype(float)
        start = float(d[f"start_{self.trial}"]) if self.start is None else self.start
        shift = self.lag if sensor == 2 else 0.0
        tau = start + self.speed * (np.asarray(t, dtype=float) - window.onset + shift)
        dur = (table.shape[0] - 1) / rate
        lo, hi = start + self.speed * min(0.0, shift), start + self.speed * (window.duration + max(0.0, shift))
        if lo < 0.0 or hi > dur:
            raise ValueError(
                f"invalid replay: recording times {lo:.1f}..{hi:.1f} s needed, trial {self.trial} covers "
                f"0..{dur:.1f} s (adjust start, speed, lag or the window duration)"
            )
        tau = np.clip(tau, 0.0, dur)
        x = np.arange(table.shape[0]) / rate
        rec = np.stack([np.interp(tau, x, table[:, k]) for k in range(3)], axis=1)
        dev = self.amplification * (rec - ref)
        if sensor == 2 and self.turn2 != 0.0:
            dev = Q.rotate(Q.rot_z(self.turn2), dev)
        return dev


@dataclass(frozen=True, kw_only=True)
class DipoleField:
    """Magnetic dipoles placed near the joint's path.

    Dipole ``k`` sits at distance ``distance`` (times the motion's travel scale)
    from the joint centre's position at time ``onset + (k + 0.5) duration / count``,
    in a random direction, with a random moment direction; its moment makes the
    equatorial field at that distance ``strength`` times the earth field. Moments
    scale with the cube of the travel scale, so finger and knee see the same
    field pattern.

    Attributes
    ----------
    count : int
        Number of dipoles. Default 5.
    distance : float, m
        Distance of each dipole from the path at the finger scale. Default 0.05 m.
    strength : float
        Equatorial field of each dipole at ``distance``, in units of the earth
        field strength. Default 1.0.
    """

    count: int = 5
    distance: float = 0.05
    strength: float = 1.0

    def __post_init__(self) -> None:
        check_range("count", self.count, 1, 100, integer=True)
        check_range("distance", self.distance, 0.0, 100.0, lo_open=True)
        check_range("strength", self.strength, 0.0, 1e4)

    def place(self, path_t: Array, path_pos: Array, window: DisturbanceWindow, scale: float, earth_norm: float,
              rng: np.random.Generator) -> tuple[Array, Array]:
        """Dipole centres (K, 3) m and moments (K, 3) A m^2 near the path ``path_pos`` (N, 3) at ``path_t`` (N,) s."""
        k = int(self.count)
        tk = window.onset + (np.arange(k) + 0.5) * window.duration / k
        anchor = np.stack([np.interp(tk, path_t, path_pos[:, i]) for i in range(3)], axis=1)
        d = scale * self.distance
        off = Q.normalize(rng.standard_normal((k, 3)))
        mdir = Q.normalize(rng.standard_normal((k, 3)))
        mag = self.strength * earth_norm * d**3 / MU0_4PI_UT
        return anchor + d * off, mag * mdir


def dipole_field(pos: ArrayLike, centres: ArrayLike, moments: ArrayLike) -> Array:
    """Field (N, 3) uT at positions ``pos`` (N, 3) m of dipoles at ``centres`` (K, 3) m with ``moments`` (K, 3) A m^2.

    ``B = mu0 / (4 pi) * (3 r_hat (m . r_hat) - m) / |r|^3``, summed over the dipoles.
    """
    p = np.asarray(pos, dtype=float)[:, None, :]
    r = p - np.asarray(centres, dtype=float)[None]
    m = np.asarray(moments, dtype=float)[None]
    dist = np.linalg.norm(r, axis=-1, keepdims=True)
    rh = r / dist
    b = (3.0 * rh * np.sum(m * rh, axis=-1, keepdims=True) - m) / dist**3
    return MU0_4PI_UT * b.sum(axis=1)


def dip_angle(b: ArrayLike) -> Array:
    """Dip (inclination below the horizontal) (N,) rad of field vectors (N, 3)."""
    v = np.asarray(b, dtype=float)
    return np.arctan2(-v[..., 2], np.hypot(v[..., 0], v[..., 1]))


def field_heading(b: ArrayLike) -> Array:
    """Heading ``atan2(y, x)`` (N,) rad of the horizontal component of field vectors (N, 3)."""
    return Q.heading(b)
