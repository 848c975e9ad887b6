"""The joint graph's hinge axes: identified from the gyroscopes by default, the recording's on request."""

from __future__ import annotations

import numpy as np
import pytest

from estimators import JointGraphSmoother
from estimators.joint_graph import JointGraphParams, _hinge_axes
from eval.metrics import rmse_deg


@pytest.fixture(scope="module")
def misaligned():
    """Finger scale, sensors mounted 3 deg off the nominal axes (ES), no field disturbance."""
    from sim.scenario import simulate

    return simulate("finger", disturbance=None, orientation="vqf6d", seed=0, es_deg=3.0, duration=12.0)


def test_identified_axes_beat_misaligned_given_ones(misaligned):
    rec = misaligned
    ident = JointGraphSmoother().run(rec)
    given = JointGraphSmoother(axes="given").run(rec)
    assert ident.info["axes_source"].startswith("identified") and given.info["axes_source"] == "given"
    a, b = (rmse_deg(e.angle, rec.truth.angle, remove_mean=True) for e in (ident, given))
    # measured here (one 12 s run) 0.030 vs 0.142 deg (3 seeds of 22 s: 0.021 vs 0.145); bound 3x better
    assert a < b / 3.0
    # the angle keeps the recording's axes (they define it): identical axes give the same angle definition
    a1, a2 = ident.info["axes_identified"]
    assert float(a1 @ rec.axis1) > 0.99 and float(a2 @ rec.axis2) > 0.99


def test_fallback_and_validation(misaligned):
    rec = misaligned
    # motion about the axis only: the identification warns, the recording's axes are used
    still = rec.replace(gyr1=np.outer(np.sin(rec.t), rec.axis1), gyr2=np.outer(np.sin(rec.t), rec.axis2))
    j1, j2, how = _hinge_axes(still, JointGraphParams())
    assert how["axes_source"].startswith("given: the ")
    np.testing.assert_array_equal(j1, rec.axis1)
    # too uncertain for the limit: the recording's axes, and the reason (measured uncertainty 0.04 deg here)
    j1, _, how = _hinge_axes(rec, JointGraphParams(axes_max_uncertainty=0.01))
    assert how["axes_source"].startswith("given: the identified axes are too uncertain")
    np.testing.assert_array_equal(j1, rec.axis1)
    with pytest.raises(ValueError, match='invalid axes "sensor"'):
        JointGraphParams(axes="sensor")
