"""Estimators by name, for the command line and the evaluation harness."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np

from imujoint import Estimate, Recording
from imujoint.angles import joint_angle

from .axes import AxesFirst
from .base import Estimator, checked_run, require_orientations
from .fixed_lag import FixedLagSmoother
from .fixed_lag_gtsam import GtsamFixedLagSmoother
from .heading_filter import HeadingFilter
from .heading_smoother import HeadingSmoother
from .joint_graph import JointGraphSmoother
from .joint_graph_fixed_lag import JointGraphFixedLag
from .relative_smoother import RelativeSmoother

__all__ = ["NoCorrection", "METHODS", "REFERENCE_ONLY", "make", "is_causal"]


class NoCorrection:
    """The joint angle of the orientations as given (delta = 0): the uncorrected baseline."""

    name = "none"

    @checked_run
    def run(self, rec: Recording) -> Estimate:
        q1, q2, j1, j2 = require_orientations(rec, "NoCorrection")
        return Estimate(t=rec.t, angle=joint_angle(q1, q2, j1, j2), delta=np.zeros(rec.n), quat1=np.array(q1),
                        quat2=np.array(q2), info={"method": self.name})


#: name -> factory taking keyword parameters. Filled further by the estimators that register below.
METHODS: dict[str, Callable[..., Estimator]] = {
    "none": NoCorrection,
    "filter": HeadingFilter,
    "mhe": FixedLagSmoother,
    "smoother": HeadingSmoother,
    # the smoothers on the orientations alone, as the paper's filter (no gyroscope odometry)
    "mhe_ori": functools.partial(FixedLagSmoother, gyro_odometry="off"),
    "smoother_ori": functools.partial(HeadingSmoother, gyro_odometry="off"),
    # heading and relative tilt, joint axes identified from the data
    "smoother_rel": RelativeSmoother,
    # the moving horizon on gtsam's IncrementalFixedLagSmoother (reference; ~25x slower than "mhe")
    "mhe_gtsam": GtsamFixedLagSmoother,
    # both orientations, gyroscope biases and the hinge from the raw signals in one factor graph
    "graph": JointGraphSmoother,
    # its fixed-lag (online) variant
    "graph_mhe": JointGraphFixedLag,
}

#: Methods left out of studies by default (slow references; the online raw-IMU graph runs at a few times real time).
REFERENCE_ONLY: tuple[str, ...] = ("mhe_gtsam", "graph_mhe")


def make(name: str, **params: Any) -> Estimator:
    """An estimator by name; ``ValueError`` naming the valid names otherwise.

    Its ``name`` (and so ``info["method"]`` of its estimates) is the registry name. A recording
    without joint axes gets them identified first (:class:`~estimators.axes.AxesFirst`, the one place
    for every estimator; the identified axes in ``info["identified_axes"]``).
    """
    if name not in METHODS:
        raise ValueError(f'invalid method "{name}" (valid: {", ".join(METHODS)})')
    est = METHODS[name](**params)
    est.name = name  # type: ignore[attr-defined]
    return AxesFirst(est)  # type: ignore[return-value]


def is_causal(name: str) -> bool:
    """Whether the registered estimator ``name`` runs causally (online): its class's ``causal`` attribute where it
    declares one, else whether it has an online ``step``. The orientation stage follows it
    (:func:`imujoint.orientation.auto_method`): online fusion for a causal estimator, offline otherwise."""
    if name not in METHODS:
        raise ValueError(f'invalid method "{name}" (valid: {", ".join(METHODS)})')
    factory = METHODS[name]
    cls = factory.func if isinstance(factory, functools.partial) else factory
    declared = getattr(cls, "causal", None)
    return bool(declared) if declared is not None else callable(getattr(cls, "step", None))
