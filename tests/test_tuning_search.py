"""The evidence search's line searches (estimators.tuning.line_max): their early ends on a bound and on a flat
stretch, and the rise past a flat stretch that they must not miss."""

from __future__ import annotations

import math

import pytest

from estimators.tuning import EDGE, line_max


class Counted:
    """``f`` with a count of its evaluations."""

    def __init__(self, f):
        self.f, self.n = f, 0

    def __call__(self, x: float) -> float:
        self.n += 1
        return self.f(x)


def best(pts: dict[float, float]) -> float:
    return max(pts, key=pts.__getitem__)


def test_a_start_on_a_bound_with_the_evidence_falling_inside_costs_one_probe() -> None:
    f = Counted(lambda x: -3.0 * x)  # largest at the lower bound 0
    pts = line_max(f, 0.0, 5.0, 0.25, {0.0: 0.0})
    assert best(pts) == 0.0 and f.n == 1 and min(pts.keys() - {0.0}) == pytest.approx(EDGE)


def test_a_clear_optimum_is_found_as_by_brent_alone() -> None:
    f = Counted(lambda x: -50.0 * (x - 1.3) ** 2)  # 50 nats per unit^2 of log theta: a clear optimum
    pts = line_max(f, -5.0, 5.0, 0.25, {0.0: f.f(0.0)}, ftol=0.1)
    plain = line_max(lambda x: -50.0 * (x - 1.3) ** 2, -5.0, 5.0, 0.25, {0.0: f.f(0.0)})
    assert best(pts) == pytest.approx(best(plain), abs=0.05) and best(pts) == pytest.approx(1.3, abs=0.1)


def test_a_flat_stretch_to_a_bound_ends_early_on_the_bound() -> None:
    # flat to 0.01 nat below -2, falling above (the drift density of an exact recording)
    f = Counted(lambda x: -0.01 * math.tanh(x + 5.0) - 20.0 * max(0.0, x + 2.0) ** 2)
    plain = Counted(f.f)
    pts = line_max(f, -7.0, 1.0, 0.7, {-3.0: f.f(-3.0)}, ftol=0.1)
    line_max(plain, -7.0, 1.0, 0.7, {-3.0: f.f(-3.0)})
    assert f.f(best(pts)) >= f.f(-7.0) - 0.1
    # measured: 4 evaluations with the flat end, 7 without (Brent crawling towards the bound); margin 1
    assert f.n <= plain.n - 2, (f.n, plain.n)


def test_a_rise_past_a_flat_stretch_is_followed_to_its_peak() -> None:
    # flat (with a dip of 0.02 nat) over most of the range, then a rise of 1.8 nats to a peak near the upper bound:
    # the shape of the heading graph's q_rate on a strong-disturbance recording
    def f(x: float) -> float:
        return -0.02 * math.exp(-(x + 6.0) ** 2) + 1.8 * math.exp(-((x + 2.7) / 1.5) ** 2)

    pts = line_max(f, math.log(1e-6), math.log(0.1), 0.7, {math.log(1e-3): f(math.log(1e-3))}, ftol=0.1)
    assert best(pts) == pytest.approx(-2.7, abs=0.3)
