"""OpenSense .sto orientation tables in, OpenSim .mot joint angles out, on hand-made files."""

import math

import numpy as np
import pytest

from imujoint import InputError, io
from imujoint import quat as Q
from imujoint.opensim import Y_UP_TO_Z_UP, load_sto, read_mot, write_mot
from imujoint_cli.main import main

# Hand-made case, OpenSim ground frame (y up): sensor 1 lies as the z-up earth frame (so in ground it is
# Rx(-90 deg), what OpenSense's default sensor_to_opensim_rotations makes of the identity); sensor 2 is the
# same turned by 0, 30, 60 deg about ground's vertical y. Written out by hand to 6 digits:
# Rx(-90) = (cos 45, -sin 45, 0, 0) and Ry(a) * Rx(-90) = cos 45 * (cos a/2, -cos a/2, sin a/2, sin a/2).
S = math.sqrt(0.5)
Y_UP = """DataRate=100.000000
DataType=Quaternion
version=3
OpenSimVersion=4.1
endheader
time\tfemur_r_imu\ttibia_r_imu\tpelvis_imu
0.00\t0.707107,-0.707107,0,0\t0.707107,-0.707107,0,0\t1,0,0,0
0.01\t0.707107,-0.707107,0,0\t0.683013,-0.683013,0.183013,0.183013\t1,0,0,0
0.02\t0.707107,-0.707107,0,0\t0.612372,-0.612372,0.353553,0.353553\t1,0,0,0
"""


def _write(tmp_path, text, name="walk_orientations.sto"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_hand_made_cells_are_the_rotations_they_claim():
    """The file's numbers are Ry(a) * Rx(-90 deg) for a = 0, 30, 60 deg (checks the hand-made file itself)."""
    rx = Q.from_axis_angle([1.0, 0, 0], -math.pi / 2)
    for a, cell in ((0, (S, -S, 0, 0)), (30, (0.683013, -0.683013, 0.183013, 0.183013)),
                    (60, (0.612372, -0.612372, 0.353553, 0.353553))):
        q = Q.mul(Q.from_axis_angle([0, 1.0, 0], math.radians(a)), rx)
        np.testing.assert_allclose(q, cell, atol=1e-6)


def test_y_up_table_becomes_z_up_earth(tmp_path):
    p = _write(tmp_path, Y_UP)
    rec = load_sto(p, sensors=("femur_r_imu", "tibia_r_imu"), world="y-up", axis1=[0, 0, 1], axis2=[0, 0, 1])
    np.testing.assert_allclose(rec.t, [0.0, 0.01, 0.02])
    # sensor 1 is the earth frame itself; sensor 2 is turned about earth z (up) by 0, 30, 60 deg
    np.testing.assert_allclose(Q.canonical(rec.quat1), np.tile([1.0, 0, 0, 0], (3, 1)), atol=1e-6)
    expect = Q.from_axis_angle([0, 0, 1.0], np.radians([0.0, 30.0, 60.0]))
    np.testing.assert_allclose(Q.canonical(rec.quat2), expect, atol=1e-6)
    assert rec.meta["rate"] == 100.0 and rec.meta["sensors"] == ["femur_r_imu", "tibia_r_imu"]
    # z-up (default): the cells as they are, normalised
    raw = load_sto(p, sensors=("femur_r_imu", "tibia_r_imu"))
    np.testing.assert_allclose(raw.quat1[0], [S, -S, 0, 0], atol=1e-6)
    np.testing.assert_allclose(Q.mul(Y_UP_TO_Z_UP, raw.quat2), rec.quat2, atol=1e-12)


def test_sto_to_mot_through_the_command_line(tmp_path, capsys):
    """30 and 60 deg about a vertical hinge come out of the .mot in degrees."""
    p = _write(tmp_path, Y_UP)
    out = tmp_path / "angles.mot"
    assert main(["estimate", str(p), "--method", "none", "--sensors", "femur_r_imu,tibia_r_imu",
                 "--sto-world", "y-up", "--axis1", "0,0,1", "--axis2", "0,0,1", "-o", str(out)]) == 0
    t, cols, header = read_mot(out)
    assert header["inDegrees"] == "yes" and header["nRows"] == "3" and header["nColumns"] == "3"
    np.testing.assert_allclose(t, [0.0, 0.01, 0.02])
    np.testing.assert_allclose(cols["hinge_angle"], [0.0, 30.0, 60.0], atol=1e-4)
    np.testing.assert_allclose(cols["heading_offset"], 0.0)


def test_mot_round_trip_with_dropouts(tmp_path):
    t = np.arange(5) * 0.01
    a = np.array([1.5, -2.25, np.nan, 1e-7, 179.0])
    p = write_mot(tmp_path / "x.mot", t, {"knee_angle_r": a})
    t2, cols, header = read_mot(p)
    np.testing.assert_array_equal(t2, t)
    np.testing.assert_array_equal(cols["knee_angle_r"], a)  # exact: written with repr, NaN as NaN
    assert p.read_text().splitlines()[0] == "imujoint"


@pytest.mark.parametrize("text, kw, msg", [
    (Y_UP, {}, r"expected exactly two IMU columns or sensors=\(name1, name2\)"),
    (Y_UP, {"sensors": ("femur_r_imu", "shank")}, "expected two of the IMU columns"),
    (Y_UP.replace("endheader\n", ""), {}, "no 'endheader'"),
    (Y_UP.replace("Quaternion", "Vec3"), {}, "expected DataType=Quaternion"),
    (Y_UP.replace("0.683013,-0.683013,0.183013,0.183013", "0.68,-0.68"), {"sensors": ("femur_r_imu", "tibia_r_imu")},
     "expected a quaternion w,x,y,z in every cell of column tibia_r_imu, got '0.68,-0.68' in data row 2"),
    (Y_UP.replace("\t1,0,0,0\n0.02", "\n0.02"), {"sensors": ("femur_r_imu", "tibia_r_imu")},
     "expected 4 tab-separated cells"),
])
def test_sto_errors(tmp_path, text, kw, msg):
    with pytest.raises(InputError, match=msg):
        load_sto(_write(tmp_path, text), **kw)


def test_io_load_reads_sto(tmp_path):
    two = "\n".join(ln.rsplit("\t", 1)[0] for ln in Y_UP.splitlines()[5:])  # drop the pelvis column
    p = _write(tmp_path, "\n".join(Y_UP.splitlines()[:5]) + "\n" + two + "\n")
    rec = io.load(p)
    assert rec.quat1.shape == (3, 4) and rec.meta["format"] == "opensense-sto"
