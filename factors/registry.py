"""The registry of factors: what every factor of :mod:`factors` declares so that one test checks them all.

A factor module defines its residual once, as a compiled row kernel, and registers a
:class:`FactorSpec` with :func:`register` at import. ``tests/test_factor_registry.py`` then
checks every registered factor with :func:`check_factor`: its analytic Jacobians against central
differences of its own residual, and its gtsam version (built-in or ``CustomFactor``)
against the kernel (``factor.error == 0.5 |r|^2`` of the whitened residual, and gtsam's
linearisation equal to the kernel's Jacobians). docs/factors.md adds one end to end.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["FactorSpec", "FACTORS", "register", "check_factor"]


@dataclass(frozen=True, kw_only=True)
class FactorSpec:
    """What a factor declares.

    Attributes
    ----------
    name : str
        Registry key.
    dims : tuple of int
        Tangent dimension of each variable it touches (one entry: unary; two: binary in time).
    residual : callable
        ``residual(data, *xs) -> (r, [J_0, J_1, ...])``: the whitened residual (nr,) and its
        Jacobians (nr, dim_i) at the variables ``xs`` (each (dim_i,)), from the kernel.
    gtsam_factor : callable
        ``gtsam_factor(data, keys) -> gtsam.NonlinearFactor`` on Vector variables with those keys.
    example : callable
        ``example(rng) -> (data, xs)``: a random instance (inputs and a linearisation point) for the checks.
    """

    name: str
    dims: tuple[int, ...]
    residual: Callable[..., tuple[np.ndarray, list[np.ndarray]]]
    gtsam_factor: Callable[[Any, list[int]], Any]
    example: Callable[[np.random.Generator], tuple[Any, list[np.ndarray]]]


#: Every registered factor, by name.
FACTORS: dict[str, FactorSpec] = {}


def register(spec: FactorSpec) -> FactorSpec:
    """Add ``spec`` to :data:`FACTORS` (a name registered twice is an error: one definition per factor)."""
    if spec.name in FACTORS and FACTORS[spec.name] is not spec:
        raise ValueError(f"factor {spec.name!r} is already registered (one definition per factor)")
    FACTORS[spec.name] = spec
    return spec


def check_factor(spec: FactorSpec, n: int = 5, seed: int = 0) -> None:
    """Check one factor on ``n`` random instances; ``AssertionError`` naming the factor on a mismatch.

    1. Each analytic Jacobian against central differences (step 1e-6) of the factor's own residual.
    2. Its gtsam version against the kernel: ``factor.error(values) == 0.5 |r|^2`` (rel. 1e-9), and
       gtsam's linearisation ``[A | b]`` equal to ``[J_0 J_1 ... | -r]`` (whitened, as
       ``NoiseModelFactor::linearize``).
    """
    import gtsam

    rng = np.random.default_rng(seed)
    for _ in range(n):
        data, xs = spec.example(rng)
        xs = [np.asarray(x, dtype=float) for x in xs]
        assert [x.size for x in xs] == list(spec.dims), f"{spec.name}: variables of sizes {[x.size for x in xs]}"
        r, Js = spec.residual(data, *xs)
        assert len(Js) == len(xs), f"{spec.name}: {len(Js)} Jacobians for {len(xs)} variables"
        for i, (x, J) in enumerate(zip(xs, Js)):
            num = np.zeros_like(J)
            for a in range(x.size):
                h = np.zeros_like(x)
                h[a] = 1e-6
                up = [y + h if j == i else y for j, y in enumerate(xs)]
                dn = [y - h if j == i else y for j, y in enumerate(xs)]
                num[:, a] = (spec.residual(data, *up)[0] - spec.residual(data, *dn)[0]) / 2e-6
            np.testing.assert_allclose(J, num, atol=1e-6 * max(1.0, float(np.abs(J).max())),
                                       err_msg=f"{spec.name}: Jacobian {i} vs central differences")
        f = spec.gtsam_factor(data, list(range(len(xs))))
        v = gtsam.Values()
        for k, x in enumerate(xs):
            v.insert(k, x)
        np.testing.assert_allclose(f.error(v), 0.5 * float(r @ r), rtol=1e-9, atol=1e-14,
                                   err_msg=f"{spec.name}: gtsam error vs the kernel")
        A = f.linearize(v).augmentedJacobian()
        np.testing.assert_allclose(A[:, -1], -r, rtol=1e-9, atol=1e-12, err_msg=f"{spec.name}: gtsam b vs -r")
        cols = np.cumsum([0, *spec.dims])
        for i, J in enumerate(Js):
            np.testing.assert_allclose(A[:, cols[i]:cols[i + 1]], J, rtol=1e-9, atol=1e-10,
                                       err_msg=f"{spec.name}: gtsam Jacobian {i} vs the kernel")
