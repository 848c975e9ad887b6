"""Fixed-lag smoother of the heading offset on gtsam's ``IncrementalFixedLagSmoother`` (iSAM2).

The same graph as :class:`~estimators.fixed_lag.FixedLagSmoother` (the factors of
:mod:`estimators.graph.heading_gtsam`: hinge as a ``CustomFactor`` around the compiled
residual of the fast path, drift and prior as built-in factors; gyroscope odometry and
inclination weighting through :func:`~estimators.graph.heading.graph_inputs`),
handed to gtsam, which marginalises states older than the lag itself. iSAM2
relinearises only where the estimate moved more than a threshold, so the result is
close to, not equal to, the exact windowed optimum of ``FixedLagSmoother``
(compared in the tests); it is the reference implementation of the moving horizon
on gtsam's own machinery. Slower: each hinge factor is a Python callback.

References
----------
M. Kaess et al., "iSAM2: Incremental Smoothing and Mapping Using the Bayes Tree",
IJRR 31(2), 2012, doi:10.1177/0278364911430419; GTSAM, https://github.com/borglab/gtsam.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from factors.hinge import hinge_custom_factor
from imujoint import Estimate, Recording
from imujoint.angles import correct, joint_angle
from imujoint.checks import check_range
from imujoint.quat import wrap_to_pi

from .base import checked_run, require_orientations
from .graph.heading import (
    HeadingGraphParams,
    graph_inputs,
    initial_delta,
    interval_q_delta,
    raw_delta_first,
    uses_odometry,
)
from .graph.heading_gtsam import drift_factor, hinge_noise, prior_factor

__all__ = ["GtsamFixedLagSmoother", "GtsamFixedLagSmootherParams"]

Array = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class GtsamFixedLagSmootherParams(HeadingGraphParams):
    """Parameters: those of :class:`HeadingGraphParams` and

    Attributes
    ----------
    lag : float, s
        Smoother lag of gtsam's ``IncrementalFixedLagSmoother``. Default 1.0 s.
    relinearize_threshold : float, rad
        iSAM2 relinearisation threshold on ``delta``. Default 1e-4.
    """

    lag: float = 1.0
    relinearize_threshold: float = 1e-4

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("lag", self.lag, 0.0, math.inf, lo_open=True)
        check_range("relinearize_threshold", self.relinearize_threshold, 0.0, math.inf, lo_open=True)


class GtsamFixedLagSmoother:
    """Moving-horizon heading smoother on ``gtsam.IncrementalFixedLagSmoother``.

    Parameters
    ----------
    **params
        Keyword parameters of :class:`GtsamFixedLagSmootherParams`.

    Notes
    -----
    ``run(rec)`` returns for each sample the estimate when it left the window
    (``lag`` seconds after it arrived; the last ``lag`` seconds: the final estimate);
    ``info["delta_newest"]`` holds each sample's estimate at its own arrival.
    Dropout rows get no hinge factor. Needs ``quat1, quat2, axis1, axis2``.
    """

    name = "mhe_gtsam"
    causal = True  # a moving horizon like FixedLagSmoother (no step() of its own): online fusion under auto

    def __init__(self, **params: object) -> None:
        self.params = GtsamFixedLagSmootherParams(**params)  # type: ignore[arg-type]

    def min_duration(self) -> tuple[float, str]:
        """Duration (s) a recording needs for a fixed-lag estimate, and what needs it (see :func:`checked_run`)."""
        lag = float(self.params.lag)
        return lag, f"the {lag:g} s window (lag) of GtsamFixedLagSmoother: every sample is then still in it"

    @checked_run
    def run(self, rec: Recording) -> Estimate:
        """Run over a whole recording."""
        t0 = time.perf_counter()
        q1, q2, j1, j2 = require_orientations(rec, "GtsamFixedLagSmoother")
        odo = uses_odometry(rec, self.params.gyro_odometry, "GtsamFixedLagSmoother")
        spec = self.params.graph_spec(odo)
        h1, h2, U, q2e, gaps = graph_inputs(rec, self.params, "GtsamFixedLagSmoother", odo)
        qdi = interval_q_delta(spec, rec.n, gaps)
        raw0 = raw_delta_first(h1, h2)
        init = initial_delta(rec if q2e is q2 else rec.replace(quat2=q2e), raw0)
        d = spec.dim
        noise = hinge_noise(spec)
        isam = gtsam.ISAM2Params()
        isam.setRelinearizeThreshold(float(self.params.relinearize_threshold))
        isam.relinearizeSkip = 1
        isam.setFactorization("QR")  # Cholesky flags the stiff drift factors (q_delta^2 dt ~ 1e-8) as indeterminate
        smoother = gtsam.IncrementalFixedLagSmoother(float(self.params.lag), isam)
        valid = np.isfinite(h1).all(axis=1) & np.isfinite(h2).all(axis=1)
        n = rec.n
        eps = np.full(n, np.nan)
        newest = np.full(n, np.nan)
        prev = np.zeros(d)
        oldest = 0  # first sample not yet final
        for i in range(n):
            g = gtsam.NonlinearFactorGraph()
            v = gtsam.Values()
            stamps = gtsam.FixedLagSmootherKeyTimestampMap()
            x0 = np.zeros(d)
            x0[0] = init[i]
            if i > 0 and d == 2:
                x0[1] = prev[1]
            v.insert(i, x0)
            stamps.insert((i, float(rec.t[i])))
            if valid[i]:
                g.add(hinge_custom_factor(i, h1[i], h2[i], noise, dim=d))
            if i == 0:
                g.add(prior_factor(spec, raw0))
            else:
                g.add(drift_factor(spec, i - 1, float(rec.t[i] - rec.t[i - 1]), float(qdi[i])))
            smoother.update(g, v, stamps)
            # every state still in the window: its latest estimate; the value it had when gtsam
            # marginalised it stays (the estimate at the lag)
            vals = smoother.calculateEstimate()
            while oldest < i and not vals.exists(oldest):
                oldest += 1
            for k in range(oldest, i + 1):
                eps[k] = vals.atVector(k)[0]
            prev = np.asarray(vals.atVector(i), dtype=float)
            newest[i] = prev[0]
        du = eps + U
        delta = wrap_to_pi(du)
        angle = joint_angle(q1, q2, j1, j2, delta, method=self.params.angle_method)
        info = {"method": self.name, "params": dataclasses.asdict(self.params), "delta_unwrapped": du, "odometry": U,
                "delta_newest": wrap_to_pi(newest + U), "solve_time": time.perf_counter() - t0}
        return Estimate(t=rec.t, angle=angle, delta=delta, quat1=np.array(q1), quat2=correct(q2, delta), info=info)
