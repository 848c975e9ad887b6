"""The evidence search's line searches (estimators.tuning.line_max): their early ends on a bound and on a flat
stretch, and the rise past a flat stretch that they must not miss; the gradient ascent (estimators.tuning.
gradient_ascent): its variables scaled by the densities' curvature, its restart probe."""

from __future__ import annotations

import math

import pytest

from estimators.tuning import EDGE, RESTART_MARGIN, gradient_ascent, line_max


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


def _ridge(ca: float, cb: float, rho: float, curvature: bool):
    """A quadratic log-evidence in ``log a``, ``log b`` with curvatures ``2 ca``, ``2 cb`` (ca >> cb: a hinge's
    sigma against a walk's density) and a ridge of correlation ``rho / 2``; maximum 0 at log a = 1, log b = -0.5."""
    k = rho * math.sqrt(ca * cb)

    def fg(v):
        a, b = math.log(v["a"]) - 1.0, math.log(v["b"]) + 0.5
        f = -ca * a * a - cb * b * b - k * a * b
        g = {"a": -2 * ca * a - k * b, "b": -2 * cb * b - k * a}
        return (f, g, {"a": ca, "b": cb}) if curvature else (f, g)
    return fg


@pytest.mark.parametrize("rho", [0.0, 1.6, 1.9])
def test_the_ascent_in_curvature_scaled_variables_takes_fewer_evaluations(rho: float) -> None:
    bounds = {"a": (math.exp(-5), math.exp(5)), "b": (math.exp(-5), math.exp(5))}
    start = {"a": math.exp(-1.0), "b": math.exp(2.0)}
    _, f_s, n_s = gradient_ascent(Counted(_ridge(5000.0, 5.0, rho, True)), bounds)(dict(start), -math.inf)
    _, f_u, n_u = gradient_ascent(Counted(_ridge(5000.0, 5.0, rho, False)), bounds)(dict(start), -math.inf)
    # measured: 2 / 6 / 7 evaluations scaled against 8 / 9 / 10 unscaled, both within 1e-3 nats of the maximum
    # (the scaled ascent stops at a projected gradient of GRAD_TOL in its own variables: about 1e-3 nats); bound 0.01
    assert f_s > -0.01 and f_u > -0.01
    assert n_s < n_u, (n_s, n_u)


def test_the_restart_probe_is_not_taken_far_below_the_first_maximum() -> None:
    # log-evidence -z^2 in z = log a on [0, 10], largest on the lower bound; the restart point z = 8 has a quadratic
    # model (its gradient and the curvature scale c = 10 given) peaking at -64 + 256 / 40 = -57.6 nats, more than
    # RESTART_MARGIN below the first maximum (0): the probe stops after that one evaluation
    def fg(v):
        z = math.log(v["a"])
        return -z * z, {"a": -2 * z}, {"a": 10.0}

    f = Counted(fg)
    bounds = {"a": (1.0, math.exp(10.0))}
    vals, fv, n = gradient_ascent(f, bounds, restart={"a": math.exp(8.0)})({"a": math.exp(0.5)}, -0.25)
    assert math.log(vals["a"]) == pytest.approx(0.0, abs=1e-6) and fv == pytest.approx(0.0, abs=1e-9)
    first = n - 1  # the ascent from the start, then the probe's one evaluation
    assert -64.0 + 256.0 / 40.0 < -RESTART_MARGIN
    g = Counted(fg)
    gradient_ascent(g, bounds)({"a": math.exp(0.5)}, -0.25)
    assert g.n == first and f.n == g.n + 1


def test_the_restart_probe_finds_a_higher_maximum_inside() -> None:
    # two maxima in z = log a on [0, 10]: 0 on the lower bound, 5 nats at z = 6 (a bump of width 1); the ascent from
    # z = 0.5 ends on the bound, the restart from z = 5 (model within the margin) climbs to the higher one
    def fg(v):
        z = math.log(v["a"])
        e1, e2 = math.exp(-z * z), 5.0 * math.exp(-((z - 6.0) ** 2))
        return e1 + e2 - 1.0, {"a": -2 * z * e1 - 2 * (z - 6.0) * e2}, {"a": 1.0}

    vals, fv, _ = gradient_ascent(fg, {"a": (1.0, math.exp(10.0))}, restart={"a": math.exp(5.0)})(
        {"a": math.exp(0.5)}, -math.inf)
    assert math.log(vals["a"]) == pytest.approx(6.0, abs=0.05) and fv == pytest.approx(4.0, abs=0.01)
