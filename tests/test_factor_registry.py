"""Every registered factor (factors.registry.FACTORS) checked the same way (factors.registry.check_factor):
analytic Jacobians against central differences of its own residual, its gtsam version against the kernel."""

from __future__ import annotations

import pytest

import factors
from factors.registry import FACTORS, check_factor


def test_the_factors_are_registered() -> None:
    assert {"hinge", "drift_random_walk", "drift_constant_velocity", "tilt_hinge", "tilt_walk"} <= set(FACTORS)
    assert factors.FACTORS is FACTORS


@pytest.mark.parametrize("name", sorted(FACTORS))
def test_registered_factor(name: str) -> None:
    check_factor(FACTORS[name])


def test_a_wrong_jacobian_is_caught() -> None:
    """The check can fail: the hinge factor with its Jacobian's sign flipped."""
    spec = FACTORS["hinge"]

    def wrong(data, x):
        r, (J,) = spec.residual(data, x)
        return r, [-J]

    with pytest.raises(AssertionError, match="hinge: Jacobian 0"):
        check_factor(type(spec)(name="hinge", dims=spec.dims, residual=wrong, gtsam_factor=spec.gtsam_factor,
                                example=spec.example))
