"""Accelerometer biases of the joint graph: the closed-form fit, and the estimate on simulated biased sensors."""

from __future__ import annotations

import numpy as np
import pytest

from estimators import JointGraphSmoother
from estimators.acc_bias import fit_acc_bias
from imujoint import quat as Q


def _random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.standard_normal((n, 4))
    return Q.to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))


def test_fit_recovers_biases_from_exact_residuals() -> None:
    """Hand-built case: joint-centre vectors that agree exactly once the biases are removed."""
    rng = np.random.default_rng(3)
    n = 400
    R1, R2 = _random_rotations(rng, n), _random_rotations(rng, n)
    c = rng.standard_normal((n, 3)) * 5.0  # the common joint-centre specific force (world)
    b1, b2 = np.array([0.1, -0.05, 0.2]), np.array([-0.15, 0.08, 0.03])
    u1 = np.einsum("nji,nj->ni", R1, c) + b1  # sensor frames: R^T c + b
    u2 = np.einsum("nji,nj->ni", R2, c) + b2
    d1, d2, cov = fit_acc_bias(R1, u1, R2, u2, np.ones(n), prior_std=1e3, robust="none")
    # free rotations: every component observable; exact up to the prior's pull (1e-6 relative)
    np.testing.assert_allclose(d1, b1, atol=1e-6)
    np.testing.assert_allclose(d2, b2, atol=1e-6)
    assert cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(cov) > 0)


def test_fit_holds_the_unobservable_hinge_combination_at_zero() -> None:
    """Hinge: R1 j1 = R2 j2, so equal biases along both axes change no residual; with the axes given the
    estimate has no such component (the prior would otherwise be all that holds it)."""
    rng = np.random.default_rng(4)
    n = 300
    j = np.array([0.0, 1.0, 0.0])
    R1 = _random_rotations(rng, n)
    ang = rng.uniform(-1.0, 1.0, n)
    Rh = np.stack([np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]) for a in ang])
    R2 = np.matmul(R1, Rh)  # R2 j = R1 Rh j = R1 j
    c = rng.standard_normal((n, 3)) * 5.0
    u1 = np.einsum("nji,nj->ni", R1, c) + 0.3 * j
    u2 = np.einsum("nji,nj->ni", R2, c) + 0.3 * j
    d1, d2, _ = fit_acc_bias(R1, u1, R2, u2, np.ones(n), axes=np.stack([j, j]), robust="none")
    assert abs(d1 @ j + d2 @ j) < 1e-9
    with pytest.raises(ValueError, match="prior_std"):
        fit_acc_bias(R1, u1, R2, u2, np.ones(n), prior_std=0.0)


def test_graph_estimates_simulated_accelerometer_biases() -> None:
    """Horizontal-axis simulation with accelerometer biases of 0.15 m/s^2 per axis: the angle improves.
    Measured (22 s runs, seeds 0-3): 0.25 -> 0.07 deg
    on the mean; this 12 s run (seed 1; seed 0's biases happen not to move the angle): 0.196 -> 0.092."""
    from eval.metrics import rmse_deg
    from sim.imu import ImuParams
    from sim.scenario import simulate

    rec = simulate("horizontal", disturbance=None, orientation="vqf6d", seed=1, duration=12.0,
                   imu=ImuParams(acc_bias_std=0.15))
    tr = rec.truth
    on = JointGraphSmoother().run(rec)
    off = JointGraphSmoother(acc_bias="off").run(rec)
    assert on.info["acc_bias_source"].startswith("estimated")
    assert off.info["acc_bias_source"] == "off" and not np.any(off.info["acc_bias1"])
    e_on = rmse_deg(on.angle, tr.angle, remove_mean=True)
    e_off = rmse_deg(off.angle, tr.angle, remove_mean=True)
    assert e_on < 0.7 * e_off, (e_on, e_off)  # measured ratio 0.47
    # the estimate is finite and bounded by a few times the simulated bias std (it also takes up the lever arms'
    # error: with identified lever arms the simulated biases are not recovered component by component)
    for i in (1, 2):
        assert np.all(np.isfinite(on.info[f"acc_bias{i}"])) and np.linalg.norm(on.info[f"acc_bias{i}"]) < 1.0


def _fit_reference(R1, u1, R2, u2, inv_sigma, scale, axes, current, prior_std, robust, k, rounds):
    """The fit written out with dense numpy rows (3 N x 6), the slow obvious form of the compiled sums."""
    from factors.robust import robust_weight

    s1, s2 = scale
    e = np.einsum("nij,nj->ni", R1, u1) - np.einsum("nij,nj->ni", R2, u2)
    A = np.concatenate([s1 * R1, -s2 * R2], axis=2)
    nvec = np.r_[axes[0] / s1, axes[1] / s2]
    nvec /= np.linalg.norm(nvec)
    P = np.linalg.svd(np.eye(6) - np.outer(nvec, nvec))[0][:, :5]
    ok = (inv_sigma > 0) & np.isfinite(e).all(axis=1)
    e, w0 = e[ok], inv_sigma[ok]
    Ak = (A[ok] @ P).reshape(-1, 5)
    b0 = P.T @ current
    y = np.zeros(5)
    for _ in range(rounds):
        r = e - (Ak @ y).reshape(-1, 3)
        w = np.repeat(w0**2 * robust_weight(w0 * np.linalg.norm(r, axis=1), robust, k), 3)
        H = (Ak * w[:, None]).T @ Ak + np.eye(5) / prior_std**2
        y = np.linalg.solve(H, (Ak * w[:, None]).T @ e.reshape(-1) - b0 / prior_std**2)
    x = P @ y
    return x[:3], x[3:], P @ np.linalg.inv(H) @ P.T


@pytest.mark.parametrize("robust", ["huber", "cauchy", "none"])
def test_compiled_sums_equal_the_dense_rows(robust: str) -> None:
    """The compiled normal sums against dense rows: outliers (robust rounds), dropped samples, a prior."""
    rng = np.random.default_rng(11)
    n = 500
    R1, R2 = _random_rotations(rng, n), _random_rotations(rng, n)
    u1, u2 = rng.standard_normal((n, 3)), rng.standard_normal((n, 3))
    u1[::37] += 30.0  # outliers for the robust rounds
    u2[5] = np.nan  # a dropout
    w = rng.uniform(0.5, 2.0, n)
    w[::11] = 0.0  # no factor
    axes = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]])
    cur = rng.standard_normal(6) * 0.1
    args = (R1, u1, R2, u2, w, (1.02, 0.97))
    kw = dict(axes=axes, current=cur, prior_std=0.5, robust=robust, k=1.345, rounds=3)
    got = fit_acc_bias(*args, **kw)
    want = _fit_reference(*args, axes, cur, 0.5, robust, 1.345, 3)
    for a, b in zip(got, want):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
