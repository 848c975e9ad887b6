"""The part every chain-in-time problem shares: rows of unary, binary-in-time and prior factors into the core.

A problem evaluates its factors' whitened rows at a state (its ``_rows(x) -> cost``, from the
kernels of :mod:`factors`), into a workspace with the fields ``hr``, ``hJ``, ``hw`` (a unary
factor per step, weights 0 for none), ``dr``, ``dJ0``, ``dJ1`` (a factor per interval) and
``pr``, ``pJ`` (the prior on the first state); :class:`ChainProblem` turns them into the
:class:`~estimators.graph.optimize.GraphProblem` that :func:`~estimators.graph.optimize` takes.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .normal_equations import NormalEquations

__all__ = ["ChainProblem"]

Array = NDArray[np.float64]


class ChainProblem:
    """Cost and normal equations of a chain from one evaluation of its rows (states in a vector space).

    Subclasses set ``n``, ``d``, ``rows`` and implement ``_rows(x) -> cost``.
    """

    n: int
    d: int
    rows: Any

    def _rows(self, x: Array) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def rows_at(self, x: Array) -> Any:
        """The factors' rows evaluated at ``x`` (n, d) (a fused solver path need not fill them; the
        evidence and the tempering read them at the solution)."""
        self._rows(np.ascontiguousarray(x, dtype=float))
        return self.rows

    def cost(self, x: Array) -> float:
        """Cost at ``x`` (n, d), as gtsam's ``graph.error`` of the same factors."""
        c = float(self._rows(x))
        self._at = (x, c)
        return c

    def linearize(self, x: Array) -> tuple[NormalEquations, float]:
        """Normal equations and cost at ``x``, both from the same rows (not re-evaluated at the state just costed)."""
        at = getattr(self, "_at", None)
        c = at[1] if at is not None and at[0] is x else self.cost(x)
        R = self.rows
        k = np.arange(self.n)
        ne = NormalEquations(self.n, self.d)
        ne.add(k, R.hr, J0=R.hJ, w=R.hw)
        if self.n > 1:
            ne.add(k[:-1], R.dr, J0=R.dJ0, J1=R.dJ1)
        ne.add(k[:1], R.pr, J0=R.pJ)
        return ne, c

    def adopt_state(self, x: Array) -> Array:
        """Let :meth:`retract` reuse the memory of ``x`` (a C-contiguous float array the caller gives up, e.g.
        its copy of the initial state) as one of its two state buffers; returns ``x``."""
        self._states = [x, None]
        return x

    def retract(self, x: Array, dx: Array, dp: Array) -> Array:
        """``x + dx`` (the states are unwrapped angles, rates or small rotation vectors), into one of two
        state buffers the problem keeps (never ``x`` itself): an optimiser holds only its state and one
        candidate, so no fresh memory is touched per iteration. A state returned earlier stays valid
        until the next but one call."""
        bufs = getattr(self, "_states", None)
        if bufs is None or bufs[0].shape != np.shape(dx):
            bufs = self._states = [np.empty(np.shape(dx)), None]
        out = bufs[1] if bufs[0] is x else bufs[0]
        if out is None:
            out = bufs[1] = np.empty(np.shape(dx))
        return np.add(x, dx, out=out)
