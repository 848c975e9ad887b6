"""eval.joint_graph_rig: the gyroscope-only inter-sensor time offset on an exact hinge; the command line."""

from __future__ import annotations

import numpy as np
import pytest
from test_joint_centre import _hinge

from eval import joint_graph_rig


@pytest.fixture(scope="module")
def hinge():
    return _hinge(n=2000)


def test_inter_sensor_offset_of_an_exact_hinge(hinge):
    # no offset: measured 2e-7 s; bound 1e-4 s (0.1 ms, a fifth of the grid step of 0.5 ms)
    assert abs(joint_graph_rig.inter_sensor_offset(hinge)) < 1e-4
    # sensor 2's gyroscope 4 ms late: its sample at t shows the motion of t - 4 ms
    t = hinge.t
    late = np.stack([np.interp(t - 0.004, t, hinge.gyr2[:, k]) for k in range(3)], axis=1)
    tau = joint_graph_rig.inter_sensor_offset(hinge.replace(gyr2=late))
    assert tau == pytest.approx(0.004, abs=2e-4)  # measured within 3e-6 s


def test_main_rejects_a_bad_segment(capsys):
    assert joint_graph_rig.main(["--segment", "0"]) == 2
    assert "expected --segment > 0 s" in capsys.readouterr().err
