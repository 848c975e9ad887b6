"""The paper's filter against a slow, obviously correct reference and hand-made cases."""

import math

import numpy as np
import pytest

from estimators import HeadingFilter
from imujoint import InputError, Recording
from imujoint import quat as Q
from imujoint.angles import hinge_angle_eq11, hinge_angle_eq13, joint_angle, relative_segment_quat


# --- a slow reference, written from the paper's equations with plain Python floats -----------------
def _qm(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)


def _rot(q, v):
    w, x, y, z = _qm(_qm(q, (0.0, *v)), (q[0], -q[1], -q[2], -q[3]))
    return x, y, z


def _wrap(a):
    while a > math.pi:
        a -= 2 * math.pi
    while a <= -math.pi:
        a += 2 * math.pi
    return a


def _to_z(j):
    # shortest arc z -> j, written out by hand
    c = (-j[1], j[0], 0.0)  # z x j
    d = j[2]
    if d < -1 + 1e-12:
        return (0.0, 1.0, 0.0, 0.0)
    n = math.sqrt((1 + d) ** 2 + c[0] ** 2 + c[1] ** 2)
    return ((1 + d) / n, c[0] / n, c[1] / n, 0.0)


def reference_filter(t, q1, q2, j1, j2, tau=0.05, clip=0.2):
    deltas, angles = [], []
    df = None
    r1, r2 = _to_z(j1), _to_z(j2)
    for k in range(len(t)):
        e1 = _rot(tuple(q1[k]), j1)
        e2 = _rot(tuple(q2[k]), j2)
        dk = _wrap(math.atan2(e2[1], e2[0]) - math.atan2(e1[1], e1[0]))  # eq. 8
        rk = min(math.hypot(e1[0], e1[1]), math.hypot(e2[0], e2[1]))   # eq. 14
        if df is None:
            df = dk
        else:
            inn = max(-clip, min(clip, _wrap(dk - df)))
            df = _wrap(df + rk * (1 - math.exp(-(t[k] - t[k - 1]) / tau)) * inn)  # eq. 15
        q2c = _qm((math.cos(-df / 2), 0.0, 0.0, math.sin(-df / 2)), tuple(q2[k]))
        s1 = _qm(tuple(q1[k]), r1)
        s2 = _qm(q2c, r2)
        qr = _qm((s1[0], -s1[1], -s1[2], -s1[3]), s2)
        angles.append(_wrap(2 * math.atan2(qr[3], qr[0])))  # eq. 13
        deltas.append(df)
    return np.array(deltas), np.array(angles)


def _random_rec(n=3000, seed=1, vertical_every=None):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    # smooth random orientation of segment 1 and a hinge angle, plus a drifting heading offset
    rv = np.cumsum(rng.standard_normal((n, 3)) * 0.03, axis=0)
    q1 = Q.from_rotvec(rv)
    j = np.array([0.3, 0.9, 0.3])
    j /= np.linalg.norm(j)
    alpha = 1.2 * np.sin(2 * np.pi * 0.4 * t)
    q2_true = Q.mul(q1, Q.from_axis_angle(j, alpha))
    delta = 0.8 * np.sin(2 * np.pi * 0.05 * t) + 0.3
    q2 = Q.mul(Q.rot_z(delta), q2_true)
    q2 = Q.normalize(q2 + rng.standard_normal(q2.shape) * 0.01)
    return Recording(t=t, quat1=q1, quat2=q2, axis1=j, axis2=j), alpha, delta


def test_fast_equals_reference():
    rec, _, _ = _random_rec()
    est = HeadingFilter().run(rec)
    d_ref, a_ref = reference_filter(rec.t, rec.quat1, rec.quat2, tuple(rec.axis1), tuple(rec.axis2))
    assert np.max(np.abs(Q.wrap_to_pi(est.delta - d_ref))) < 1e-12
    assert np.max(np.abs(Q.wrap_to_pi(est.angle - a_ref))) < 1e-12


def test_fast_equals_reference_other_params_and_axes():
    rec, _, _ = _random_rec(n=800, seed=7)
    rec = rec.replace(axis1=[0.0, 0.0, -1.0], axis2=[1.0, 0.2, 0.0])
    est = HeadingFilter(tau=0.3, clip=0.05).run(rec)
    d_ref, a_ref = reference_filter(rec.t, rec.quat1, rec.quat2, tuple(rec.axis1), tuple(rec.axis2), 0.3, 0.05)
    assert np.max(np.abs(Q.wrap_to_pi(est.delta - d_ref))) < 1e-12
    assert np.max(np.abs(Q.wrap_to_pi(est.angle - a_ref))) < 1e-12


def test_fast_equals_reference_irregular_sampling():
    # the kernel recomputes the gain only when dt changes: jittered and repeated intervals both exercised
    rec, _, _ = _random_rec(n=900, seed=3)
    rng = np.random.default_rng(4)
    dt = np.where(rng.uniform(size=899) < 0.5, 0.01, rng.uniform(0.002, 0.03, 899))
    rec = rec.replace(t=np.concatenate([[0.0], np.cumsum(dt)]))
    est = HeadingFilter().run(rec)
    d_ref, a_ref = reference_filter(rec.t, rec.quat1, rec.quat2, tuple(rec.axis1), tuple(rec.axis2))
    assert np.max(np.abs(Q.wrap_to_pi(est.delta - d_ref))) < 1e-12
    assert np.max(np.abs(Q.wrap_to_pi(est.angle - a_ref))) < 1e-12


def test_step_equals_run_bitwise():
    rec, _, _ = _random_rec(n=500)
    est = HeadingFilter().run(rec)
    f = HeadingFilter()
    f.reset(rec.axis1, rec.axis2)
    out = [f.step(t, a, b) for t, a, b in zip(rec.t, rec.quat1, rec.quat2)]
    np.testing.assert_array_equal([o.angle for o in out], est.angle)
    np.testing.assert_array_equal([o.delta for o in out], est.delta)
    np.testing.assert_array_equal(np.array([o.quat2 for o in out]), est.quat2)


def test_state_save_restore_split_run():
    rec, _, _ = _random_rec(n=600)
    full = HeadingFilter().run(rec)
    f = HeadingFilter()
    f.reset(rec.axis1, rec.axis2)
    for k in range(300):
        f.step(rec.t[k], rec.quat1[k], rec.quat2[k])
    saved = f.state
    g = HeadingFilter()
    g.reset(rec.axis1, rec.axis2)
    g.state = saved
    second = [g.step(rec.t[k], rec.quat1[k], rec.quat2[k]).angle for k in range(300, 600)]
    np.testing.assert_array_equal(second, full.angle[300:])


def test_constant_offset_horizontal_axis_recovered_exactly():
    # joint axis horizontal at all times: rating 1, the filter converges to the true offset
    n = 400
    t = np.arange(n) * 0.01
    j = np.array([0.0, 1.0, 0.0])
    q1 = Q.from_axis_angle([0, 0, 1.0], 0.5 * np.sin(t))  # turns about vertical: axis stays horizontal
    alpha = 0.7 * np.sin(3 * t)
    q2_true = Q.mul(q1, Q.from_axis_angle(j, alpha))
    delta = 0.4
    q2 = Q.mul(Q.rot_z(np.full(n, delta)), q2_true)
    est = HeadingFilter().run(Recording(t=t, quat1=q1, quat2=q2, axis1=j, axis2=j))
    np.testing.assert_allclose(est.delta, delta, atol=1e-14)
    np.testing.assert_allclose(est.info["rating"], 1.0, atol=1e-14)
    # corrected orientation equals the truth; the angle is the true one, for the axis-to-z zero convention
    np.testing.assert_allclose(Q.canonical(est.quat2), Q.canonical(q2_true), atol=1e-14)
    np.testing.assert_allclose(est.angle, joint_angle(q1, q2_true, j, j), atol=1e-14)
    np.testing.assert_allclose(est.angle, alpha, atol=1e-14)


def test_holds_estimate_when_axis_exactly_vertical():
    n = 200
    t = np.arange(n) * 0.01
    j = np.array([0.0, 0.0, 1.0])
    q1 = np.tile([1.0, 0, 0, 0], (n, 1))
    q1[:100] = Q.from_axis_angle([1.0, 0, 0], np.pi / 2)  # axis horizontal for the first half
    q2 = Q.mul(Q.rot_z(np.full(n, 0.3)), Q.mul(q1, Q.from_axis_angle(j, np.linspace(0, 2, n))))
    # second half: heading offset jumps, but the axis is vertical (rating 0)
    q2[100:] = Q.mul(Q.rot_z(np.full(100, 1.3)), q2[100:])
    est = HeadingFilter().run(Recording(t=t, quat1=q1, quat2=q2, axis1=j, axis2=j))
    np.testing.assert_array_equal(est.info["rating"][100:], 0.0)
    assert np.all(est.delta[100:] == est.delta[99])
    assert abs(est.delta[99] - 0.3) < 1e-12


def test_clip_limits_each_update():
    n = 3
    t = np.arange(n) * 0.01
    j = np.array([1.0, 0, 0])
    q1 = np.tile([1.0, 0, 0, 0], (n, 1))
    q2 = Q.rot_z(np.array([0.0, 2.0, 2.0]))
    est = HeadingFilter(tau=1e-9, clip=0.2).run(Recording(t=t, quat1=q1, quat2=q2, axis1=j, axis2=j))
    np.testing.assert_allclose(est.delta, [0.0, 0.2, 0.4], atol=1e-15)


def test_dropout_rows_hold_and_resume():
    rec, _, _ = _random_rec(n=300)
    q2 = np.array(rec.quat2)
    q2[100:120] = np.nan
    est = HeadingFilter().run(rec.replace(quat2=q2))
    assert np.isnan(est.angle[100:120]).all() and np.isfinite(est.angle[120:]).all()
    np.testing.assert_array_equal(est.delta[100:120], est.delta[99])


def test_eq13_equals_eq11_on_pure_hinge_motion():
    rng = np.random.default_rng(3)
    n = 500
    q1 = Q.random(n, rng)
    for j in ([0, 1.0, 0], [0.6, 0.0, 0.8], [0, 0, -1.0]):
        alpha = rng.uniform(-np.pi + 1e-6, np.pi - 1e-6, n)
        q2 = Q.mul(q1, Q.from_axis_angle(j, alpha))
        qr = relative_segment_quat(q1, q2, j, j)
        np.testing.assert_allclose(hinge_angle_eq13(qr), alpha, atol=1e-12)
        np.testing.assert_allclose(hinge_angle_eq11(qr), alpha, atol=1e-12)
    # with a rotation about another axis the two differ
    qr = Q.mul(Q.from_axis_angle([1.0, 0, 0], 0.3), Q.from_axis_angle([0, 0, 1.0], 0.5))
    assert abs(hinge_angle_eq13(qr) - hinge_angle_eq11(qr)) > 1e-3


def test_filter_angle_method_eq11_option():
    rec, _, _ = _random_rec(n=200)
    a13 = HeadingFilter().run(rec).angle
    a11 = HeadingFilter(angle_method="eq11").run(rec).angle
    assert 0 < np.max(np.abs(a13 - a11)) < 0.05


@pytest.mark.parametrize("kw, msg", [
    ({"tau": 0.0}, r"invalid tau=0.0 \(valid: \(0.0, inf\)\)"),
    ({"tau": -1.0}, "invalid tau=-1.0"),
    ({"clip": 4.0}, r"invalid clip=4.0 \(valid: \(0.0, 3.14"),
    ({"angle_method": "eq12"}, r'invalid angle_method="eq12" \(valid: eq13, eq11\)'),
])
def test_params_validation(kw, msg):
    with pytest.raises(ValueError, match=msg):
        HeadingFilter(**kw)


def test_missing_fields_and_step_misuse():
    with pytest.raises(InputError, match="HeadingFilter needs Recording fields quat1, quat2, axis1, axis2"):
        HeadingFilter().run(Recording(t=[0.0, 1.0]))
    f = HeadingFilter()
    with pytest.raises(InputError, match="call reset"):
        f.step(0.0, [1.0, 0, 0, 0], [1.0, 0, 0, 0])
    f.reset([0, 1.0, 0], [0, 1.0, 0])
    f.step(1.0, [1.0, 0, 0, 0], [1.0, 0, 0, 0])
    with pytest.raises(InputError, match=r"expected t > 1.0"):
        f.step(1.0, [1.0, 0, 0, 0], [1.0, 0, 0, 0])


# --- the branch-free forms of the kernel's SIMD passes against the row functions they restate --------------
def test_branch_free_rows_bitwise_equal_row_functions():
    """The branch-free heading_offset_row and angle_row(eq. 13) (selects, for the filter's SIMD passes) equal the
    plain branching statements of eqs. (8) and (13) to the last bit, on random projections and joint
    orientations and on the zero (vertical-axis) and signed-zero cases."""
    import numba

    from imujoint.angles import angle_row, heading_offset_row
    from imujoint.scalar import atan2, wrap

    @numba.njit
    def plain_eq8(h1x, h1y, h2x, h2y):  # the reference: eq. (8) with branches
        if h1x == 0.0 and h1y == 0.0:
            return wrap(atan2(h2y, h2x))
        if h2x == 0.0 and h2y == 0.0:
            return wrap(-atan2(h1y, h1x))
        return wrap(atan2(h2y * h1x - h2x * h1y, h2x * h1x + h2y * h1y))

    @numba.njit
    def both(h, out):
        for i in range(h.shape[0]):
            out[i, 0] = plain_eq8(h[i, 0], h[i, 1], h[i, 2], h[i, 3])
            out[i, 1] = heading_offset_row(h[i, 0], h[i, 1], h[i, 2], h[i, 3])
            out[i, 2] = wrap(2.0 * atan2(h[i, 3], h[i, 0]))
            out[i, 3] = angle_row(h[i, 0], h[i, 1], h[i, 2], h[i, 3], 0)

    rng = np.random.default_rng(5)
    h = rng.normal(size=(20_000, 4))
    h[::7, :2] = 0.0  # sensor 1's axis vertical
    h[3::7, 2:] = 0.0  # sensor 2's
    h[5::11] = 0.0  # both
    h[6::13] = [-0.0, 0.0, -1.0, -0.0]
    h[8::17, 2] = -1.0
    h[8::17, 3] = -0.0  # atan2(-0, -1): -pi, wrapped to pi
    out = np.empty_like(h)
    both(h, out)
    for a, b in ((0, 1), (2, 3)):
        np.testing.assert_array_equal(out[:, b], out[:, a])
        assert np.array_equal(np.signbit(out[:, b]), np.signbit(out[:, a]))
