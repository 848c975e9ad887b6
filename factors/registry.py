"""The registry of factors: what every factor of :mod:`factors` declares so that one test checks them all.

A factor module defines its residual once, as a compiled row kernel, and registers a
:class:`FactorSpec` with :func:`register` at import. ``tests/test_factor_registry.py`` then
checks every registered factor with :func:`check_factor`: its analytic Jacobians against central
differences of its own residual (a rotation variable is perturbed on the manifold, ``R Exp(h)``, the
right perturbation of gtsam's ``Rot3.retract``), and its gtsam version (built-in or ``CustomFactor``)
against the kernel (``factor.error == 0.5 |r|^2`` of the whitened residual, and gtsam's
linearisation equal to the kernel's Jacobians). docs/factors.md adds one end to end.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import so3

__all__ = ["FactorSpec", "FACTORS", "VARIABLE_KINDS", "register", "check_factor"]

#: Kinds of variable a factor may touch: ``"vector"`` (R^d, gtsam ``Vector``) and ``"rot3"`` (a rotation
#: matrix (3, 3), gtsam ``Rot3``, tangent dimension 3, right perturbations).
VARIABLE_KINDS = ("vector", "rot3")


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
        Jacobians (nr, dim_i) at the variables ``xs`` (each (dim_i,), or (3, 3) for a rotation),
        from the kernel.
    gtsam_factor : callable
        ``gtsam_factor(data, keys) -> gtsam.NonlinearFactor`` on variables with those keys.
    example : callable
        ``example(rng) -> (data, xs)``: a random instance (inputs and a linearisation point) for the checks.
    kinds : tuple of str, optional
        Kind of each variable (:data:`VARIABLE_KINDS`); default all ``"vector"``.
    """

    name: str
    dims: tuple[int, ...]
    residual: Callable[..., tuple[np.ndarray, list[np.ndarray]]]
    gtsam_factor: Callable[[Any, list[int]], Any]
    example: Callable[[np.random.Generator], tuple[Any, list[np.ndarray]]]
    kinds: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        kinds = self.kinds if self.kinds is not None else ("vector",) * len(self.dims)
        if len(kinds) != len(self.dims) or any(k not in VARIABLE_KINDS for k in kinds):
            raise ValueError(f"factor {self.name!r}: kinds must be one of {VARIABLE_KINDS} per variable "
                             f"({len(self.dims)}), got {self.kinds!r}")
        if any(k == "rot3" and d != 3 for k, d in zip(kinds, self.dims)):
            raise ValueError(f"factor {self.name!r}: a rot3 variable has tangent dimension 3, dims {self.dims}")
        object.__setattr__(self, "kinds", tuple(kinds))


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

    1. Each analytic Jacobian against central differences (step 1e-6) of the factor's own residual
       (``x + h`` for a vector, ``R Exp(h)`` for a rotation).
    2. Its gtsam version against the kernel: ``factor.error(values) == 0.5 |r|^2`` (rel. 1e-9), and
       gtsam's linearisation ``[A | b]`` equal to ``[J_0 J_1 ... | -r]`` (whitened, as
       ``NoiseModelFactor::linearize``).
    """
    import gtsam

    rng = np.random.default_rng(seed)
    for _ in range(n):
        data, xs = spec.example(rng)
        xs = [np.asarray(x, dtype=float) for x in xs]
        sizes = [3 if kind == "rot3" else x.size for x, kind in zip(xs, spec.kinds)]
        assert sizes == list(spec.dims), f"{spec.name}: variables of sizes {sizes}"
        for x, kind in zip(xs, spec.kinds):
            if kind == "rot3":
                assert x.shape == (3, 3) and np.allclose(x.T @ x, np.eye(3), atol=1e-12) \
                    and np.linalg.det(x) > 0, f"{spec.name}: a rot3 variable must be a rotation matrix"
        r, Js = spec.residual(data, *xs)
        assert len(Js) == len(xs), f"{spec.name}: {len(Js)} Jacobians for {len(xs)} variables"
        for i, (J, kind) in enumerate(zip(Js, spec.kinds)):
            num = np.zeros_like(J)
            for a in range(spec.dims[i]):
                h = np.zeros(spec.dims[i])
                h[a] = 1e-6
                up = [_perturbed(y, h, kind) if j == i else y for j, y in enumerate(xs)]
                dn = [_perturbed(y, -h, kind) if j == i else y for j, y in enumerate(xs)]
                num[:, a] = (spec.residual(data, *up)[0] - spec.residual(data, *dn)[0]) / 2e-6
            np.testing.assert_allclose(J, num, atol=1e-6 * max(1.0, float(np.abs(J).max())),
                                       err_msg=f"{spec.name}: Jacobian {i} vs central differences")
        f = spec.gtsam_factor(data, list(range(len(xs))))
        v = gtsam.Values()
        for k, (x, kind) in enumerate(zip(xs, spec.kinds)):
            v.insert(k, gtsam.Rot3(x) if kind == "rot3" else x)
        np.testing.assert_allclose(f.error(v), 0.5 * float(r @ r), rtol=1e-9, atol=1e-14,
                                   err_msg=f"{spec.name}: gtsam error vs the kernel")
        A = f.linearize(v).augmentedJacobian()
        np.testing.assert_allclose(A[:, -1], -r, rtol=1e-9, atol=1e-12, err_msg=f"{spec.name}: gtsam b vs -r")
        cols = np.cumsum([0, *spec.dims])
        for i, J in enumerate(Js):
            np.testing.assert_allclose(A[:, cols[i]:cols[i + 1]], J, rtol=1e-9, atol=1e-10,
                                       err_msg=f"{spec.name}: gtsam Jacobian {i} vs the kernel")


def _perturbed(x: np.ndarray, h: np.ndarray, kind: str) -> np.ndarray:
    """``x + h`` for a vector, ``x Exp(h)`` for a rotation (:func:`factors.so3.exp`)."""
    return x + h if kind == "vector" else x @ so3.exp(h)
