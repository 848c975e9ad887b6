"""The ``cost_rtol`` stop rule of estimators.graph.optimize on a problem that converges linearly by construction."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.graph import NormalEquations, optimize


class _Halving:
    """Cost ``0.5 |x|^2 + c0``; its normal equations claim twice the true curvature (as IRLS weights or a
    neglected second-order term do), so every Gauss-Newton step goes half-way: ``x_k = x_0 / 2^k``."""

    def __init__(self, c0: float) -> None:
        self.c0 = c0

    def cost(self, x: np.ndarray) -> float:
        return 0.5 * float(x @ x) + self.c0

    def linearize(self, x: np.ndarray) -> tuple[NormalEquations, float]:
        ne = NormalEquations(x.size, 1, 0)
        k = np.arange(x.size)
        ne.add(k, x[:, None], J0=np.ones((x.size, 1, 1)))
        ne.add_diag(k, np.ones((x.size, 1, 1)))
        return ne, self.cost(x)

    def retract(self, x: np.ndarray, dx: np.ndarray, dp: np.ndarray) -> np.ndarray:
        return x + dx[:, 0]


def test_cost_rtol_stops_at_the_first_window_below_the_rate() -> None:
    prob, x0 = _Halving(c0=1.0), np.full(4, 1.0)
    rtol, window = 1e-6, 5
    # closed form: c_k = 2 / 4^k + 1; the rule fires at the first k >= window with
    # c_{k-window} - c_k < rtol * window * c_{k-window}
    c = [prob.cost(x0 / 2.0**k) for k in range(60)]
    expected = next(k for k in range(window, 60) if c[k - window] - c[k] < rtol * window * c[k - window])
    x, info = optimize(prob, x0, method="gn", max_iter=100, tol=1e-300, cost_rtol=rtol, cost_window=window)
    assert info.converged and info.reason == "cost decrease below 1e-06 per iteration"
    assert info.iterations == expected  # 13 here
    np.testing.assert_allclose(info.cost_history, c[:expected + 1], rtol=1e-15)
    np.testing.assert_allclose(x, x0 / 2.0**expected, rtol=1e-13)  # the block solve: 3e-15
    # without the rule the step rule (tol) or the 1e-12 relative-decrease rule ends it, much later
    _, off = optimize(prob, x0, method="gn", max_iter=100, tol=1e-300)
    assert off.iterations > expected + 5 and off.reason == "cost stopped decreasing"
    # Levenberg-Marquardt: the same rule (damping 1e-12 changes the steps by 1e-12)
    _, lm = optimize(prob, x0, method="lm", max_iter=100, tol=1e-300, initial_damping=1e-12, cost_rtol=rtol,
                     cost_window=window)
    assert lm.iterations == expected


def test_cost_rtol_arguments_checked() -> None:
    prob = _Halving(c0=1.0)
    with pytest.raises(ValueError, match="cost_rtol >= 0"):
        optimize(prob, np.ones(2), cost_rtol=-1.0)
    with pytest.raises(ValueError, match="cost_window an integer >= 1"):
        optimize(prob, np.ones(2), cost_rtol=1e-6, cost_window=0)


def test_model_rtol_stops_before_a_step_of_negligible_predicted_decrease() -> None:
    prob, x0 = _Halving(c0=1.0), np.full(4, 1.0)
    rtol = 1e-6
    # the model's decrease at x_k = x0 / 2^k (gradient x_k, claimed curvature 2, step -x_k / 2): |x_k|^2 / 4
    expected = next(k for k in range(60) if 0.25 * float(x0 @ x0) / 4.0**k < rtol * prob.cost(x0 / 2.0**k))
    x, info = optimize(prob, x0, method="lm", max_iter=100, tol=1e-300, initial_damping=1e-12, model_rtol=rtol)
    assert info.converged and info.reason == "predicted decrease below 1e-06"
    assert info.iterations == expected  # 10 here: the step not taken is not counted
    np.testing.assert_allclose(x, x0 / 2.0**expected, rtol=1e-9)  # damping 1e-12 per step
    with pytest.raises(ValueError, match="model_rtol >= 0"):
        optimize(prob, x0, model_rtol=-1.0)


class _Counting(_Halving):
    """:class:`_Halving` whose ``cost`` linearises (as the joint graph's does) and which has a ``cost_only``."""

    def __init__(self) -> None:
        super().__init__(c0=1.0)
        self.calls = {"cost": 0, "cost_only": 0, "linearize": 0}

    def cost(self, x: np.ndarray) -> float:
        self.calls["cost"] += 1
        return super().cost(x)

    def cost_only(self, x: np.ndarray) -> float:
        self.calls["cost_only"] += 1
        return super().cost(x)

    def linearize(self, x: np.ndarray) -> tuple[NormalEquations, float]:
        self.calls["linearize"] += 1
        return super().linearize(x)


def test_linearize_last_false_evaluates_the_last_candidate_by_its_cost_alone() -> None:
    x0 = np.full(3, 1.0)
    prob = _Counting()
    x, info = optimize(prob, x0, method="lm", max_iter=3, tol=1e-300, initial_damping=1e-12, linearize_last=False)
    # the initial linearisation and those after the first two steps; the third candidate by cost_only, not linearised
    assert prob.calls["linearize"] == 3 and prob.calls["cost_only"] == 1
    assert info.iterations == 3 and info.normal_equations is None and info.reason == "iteration limit"
    ref = _Counting()
    xr, inf_r = optimize(ref, x0, method="lm", max_iter=3, tol=1e-300, initial_damping=1e-12)
    assert ref.calls["linearize"] == 4 and ref.calls["cost_only"] == 0 and inf_r.normal_equations is not None
    np.testing.assert_array_equal(x, xr)
    assert info.cost == inf_r.cost
