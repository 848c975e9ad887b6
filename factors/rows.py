"""The workspace of a chain's whitened factor rows, filled by compiled kernels and read by the graph core."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["ChainRows", "alloc_rows"]


class ChainRows(NamedTuple):
    """Whitened residual rows of a chain of ``n`` states of dimension ``d``.

    Unary factor per step: ``hr`` (n, nr), ``hJ`` (n, nr, d) d/dx_k, ``hw`` (n,) IRLS weight (0: no
    factor). Factor per interval: ``dr`` (n-1, d), ``dJ0``, ``dJ1`` (n-1, d, d). Prior on ``x_0``:
    ``pr`` (1, d), ``pJ`` (1, d, d).
    """

    hr: np.ndarray
    hJ: np.ndarray
    hw: np.ndarray
    dr: np.ndarray
    dJ0: np.ndarray
    dJ1: np.ndarray
    pr: np.ndarray
    pJ: np.ndarray


def alloc_rows(n: int, d: int, nr: int) -> ChainRows:
    """A :class:`ChainRows` workspace: ``n`` states of dimension ``d``, unary factors of ``nr`` residuals."""
    m = max(n - 1, 0)
    return ChainRows(hr=np.zeros((n, nr)), hJ=np.zeros((n, nr, d)), hw=np.zeros(n), dr=np.zeros((m, d)),
                     dJ0=np.zeros((m, d, d)), dJ1=np.zeros((m, d, d)), pr=np.zeros((1, d)), pJ=np.zeros((1, d, d)))
