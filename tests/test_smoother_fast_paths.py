"""The batch smoothers' fused output passes, reused buffers and the re-run of a heading stage: the numbers of
the paths they replace."""

from __future__ import annotations

import numpy as np
import pytest

from estimators import HeadingSmoother
from estimators.base import with_axes
from estimators.graph.chain import ChainProblem
from estimators.graph.heading import heading_outputs, smoother_outputs
from estimators.graph.normal_equations import AlternatingNormalEquations
from estimators.graph.relative import compose, relative_outputs
from estimators.relative_smoother import RelativeSmoother
from imujoint import Recording
from imujoint import quat as Q
from imujoint.angles import hinge_angle_eq13, joint_angle
from imujoint.scalar import exp_quat


def _recording(n: int = 3000, rate: float = 100.0, seed: int = 4) -> Recording:
    """Smooth motion across a hinge about sensor y, a drifting heading offset, gyroscopes from the orientations."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    f, ph = rng.uniform(0.05, 0.4, (3, 3)), rng.uniform(0, 2 * np.pi, (3, 3))
    q1 = Q.from_rotvec(sum(np.sin(2 * np.pi * f[:, k] * t[:, None] + ph[:, k]) for k in range(3)) * 0.8)
    j = np.array([0.0, 1.0, 0.0])
    alpha = np.sin(2 * np.pi * 0.5 * t) + 0.3 * np.sin(2 * np.pi * 1.7 * t)
    q2 = Q.mul(Q.rot_z(0.4 * np.sin(2 * np.pi * t / 20.0) + 0.01 * t), Q.mul(q1, Q.from_axis_angle(j, alpha)))

    def rates(q: np.ndarray) -> np.ndarray:
        w = Q.to_rotvec(Q.mul(Q.conj(q[:-1]), q[1:])) * rate
        return np.vstack([w, w[-1:]])

    q2[700:760] = np.nan  # a dropout
    return Recording(t=t, quat1=q1, quat2=q2, gyr1=rates(q1), gyr2=rates(q2), axis1=j, axis2=j)


def test_exp_quat_is_from_rotvec() -> None:
    rng = np.random.default_rng(0)
    rv = np.vstack([rng.normal(size=(500, 3)) * s for s in (1e-10, 1e-6, 0.1, 1.0, 3.0)] + [[np.nan, 0.0, 0.0]])
    got = np.array([exp_quat(*r) for r in rv])
    # the same formula; numpy's and libm's sin/cos may differ by an ulp (measured: equal here; bound 4e-16)
    np.testing.assert_allclose(got, Q.from_rotvec(rv), rtol=0, atol=4e-16)
    assert np.isnan(got[-1]).all()


@pytest.mark.parametrize("method", ["eq13", "eq11"])
def test_relative_outputs_equal_the_numpy_steps(method: str) -> None:
    rng = np.random.default_rng(1)
    n = 2000
    rec = _recording(n)
    eps = rng.normal(size=(n, 3)) * 0.02
    q2c = Q.mul(Q.rot_z(rng.uniform(-1, 1, n)), rec.quat2)
    delta = rng.uniform(-np.pi, np.pi, n)
    q2f, d, angle, tilt = relative_outputs(eps, rec.quat1, q2c, delta, rec.axis1, rec.axis2, method)
    C = Q.from_rotvec(eps)
    ref_q2f = compose(C, q2c)
    # the row functions of the numpy path (bound 1e-15: numpy's sin/cos against libm's, measured equal)
    np.testing.assert_allclose(q2f, ref_q2f, rtol=0, atol=1e-15, equal_nan=True)
    np.testing.assert_allclose(d, Q.wrap_to_pi(delta - hinge_angle_eq13(C)), rtol=0, atol=1e-15)
    np.testing.assert_allclose(angle, joint_angle(rec.quat1, ref_q2f, rec.axis1, rec.axis2, method=method),
                               rtol=0, atol=1e-14, equal_nan=True)
    assert np.isnan(angle[700:760]).all()
    assert tilt == pytest.approx(np.degrees(np.sqrt(np.mean(np.sum(eps[:, :2] ** 2, axis=1)))), rel=1e-13)


def test_smoother_outputs_equal_heading_outputs_of_the_wrapped_offset() -> None:
    rng = np.random.default_rng(2)
    rec = _recording(1500)
    x = np.stack([rng.uniform(-12, 12, rec.n), rng.normal(size=rec.n)], axis=1)
    U = rng.uniform(-4, 4, rec.n)
    h1, h2 = rng.normal(size=(rec.n, 2)), rng.normal(size=(rec.n, 2))
    angle, q2c, info, delta, du = smoother_outputs(rec.quat1, rec.quat2, rec.axis1, rec.axis2, x, U, h1, h2, 0.1,
                                                   "eq13")
    np.testing.assert_array_equal(du, x[:, 0] + U)
    np.testing.assert_array_equal(delta, Q.wrap_to_pi(x[:, 0] + U))  # wrap_mod: wrap_to_pi's formula
    ref = heading_outputs(rec.quat1, rec.quat2, rec.axis1, rec.axis2, delta, h1, h2, 0.1, "eq13")
    for a, b in zip((angle, q2c, info), ref):
        np.testing.assert_array_equal(a, b)


def test_rerun_on_other_axes_equals_run() -> None:
    rec = _recording()
    hs = HeadingSmoother()
    first = hs.run(rec)
    assert first.info["odometry_gaps"] is not None and first.info["odometry_gaps"][700]
    other = with_axes(rec, [0.05, 1.0, -0.03], [-0.02, 1.0, 0.04])
    a, b = hs.run(other), hs.rerun(other, first)
    for f in ("angle", "delta", "quat2", "delta_std"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    np.testing.assert_array_equal(a.info["delta_unwrapped"], b.info["delta_unwrapped"])
    # without odometry (another setting) it is run
    off = HeadingSmoother(gyro_odometry="off")
    np.testing.assert_array_equal(off.rerun(other, first).angle, off.run(other).angle)


def test_relative_smoother_unchanged_by_the_reused_stage() -> None:
    """RelativeSmoother (its second heading stage by rerun, the fused outputs) against the same steps composed
    from the public pieces with a fresh heading run on the identified axes."""
    rec = _recording()
    est = RelativeSmoother().run(rec)
    j1, j2 = est.info["axes"]
    head = HeadingSmoother().run(with_axes(rec, j1, j2))
    np.testing.assert_array_equal(head.quat2, est.info["heading_estimate"].quat2)
    C = Q.from_rotvec(est.info["eps"])
    np.testing.assert_allclose(est.quat2, compose(C, head.quat2), rtol=0, atol=1e-15, equal_nan=True)
    np.testing.assert_allclose(est.angle, joint_angle(rec.quat1, compose(C, head.quat2), rec.axis1, rec.axis2),
                               rtol=0, atol=1e-14, equal_nan=True)


def test_retract_keeps_the_caller_state_and_alternates_two_buffers() -> None:
    class P(ChainProblem):
        n, d = 5, 2

    p = P()
    x0 = np.ones((5, 2))
    dx = np.full((5, 2), 0.5)
    a = p.retract(x0, dx, np.zeros(0))
    b = p.retract(a, dx, np.zeros(0))
    c = p.retract(b, dx, np.zeros(0))
    np.testing.assert_array_equal(x0, 1.0)  # never written
    assert a is not b and c is a  # two buffers, taking turns
    np.testing.assert_array_equal(c, 2.5)
    np.testing.assert_array_equal(b, 2.0)  # the state c was retracted from is intact


def test_alternating_normal_equations_reuse_only_after_an_undamped_solve() -> None:
    alt = AlternatingNormalEquations(4, 1)
    x0, x1 = object(), object()

    def cost(x: object) -> float:
        ne = alt.fill()
        ne.H_diag[:] = 2.0
        ne.g_x[:] = 1.0
        alt.filled(x, ne, 1.0)
        return 1.0

    ne0, _ = alt.linearize(x0, cost)
    ne0.solve(1e-3)  # damped (Levenberg-Marquardt): kept, the next fill uses the other set
    cost(x1)
    assert alt._last[1] is not ne0
    ne1, _ = alt.linearize(x1, cost)
    ne1.solve(0.0)  # a Gauss-Newton step taken: its set is filled next
    cost(x0)
    assert alt._last[1] is ne1


def test_predict_tol_stops_when_the_distance_left_is_below_tol() -> None:
    """On a problem converging linearly by construction (the normal equations claim 1.01 times the curvature,
    so x_k = x_0 r^k with r = 0.01 / 1.01 and the predicted distance |s_k| r / (1 - r) is |x_k| exactly),
    predict_tol stops at the first iterate within tol / 10 of the solution, one step before the step rule."""
    from estimators.graph import NormalEquations, optimize

    class Halving:
        def cost(self, x: np.ndarray) -> float:
            return 0.5 * float(x @ x)

        def linearize(self, x: np.ndarray) -> tuple[NormalEquations, float]:
            ne = NormalEquations(x.size, 1, 0)
            k = np.arange(x.size)
            ne.add(k, x[:, None], J0=np.ones((x.size, 1, 1)))
            ne.add_diag(k, np.full((x.size, 1, 1), 0.01))
            return ne, self.cost(x)

        def retract(self, x: np.ndarray, dx: np.ndarray, dp: np.ndarray) -> np.ndarray:
            return x + dx[:, 0]

    x0, tol = np.ones(3), 1e-5
    x, info = optimize(Halving(), x0, method="gn", max_iter=100, tol=tol, predict_tol=True)
    k = info.iterations
    assert info.converged and info.reason == "predicted distance to the solution below tol"
    r = 0.01 / 1.01
    assert k == 3 and np.abs(x).max() < 0.1 * tol <= np.abs(x0 * r ** (k - 1)).max()
    np.testing.assert_allclose(x, x0 * r**k, rtol=1e-12)
    _, full = optimize(Halving(), x0, method="gn", max_iter=100, tol=tol)
    assert full.reason == "step below tol" and full.iterations == k + 1
