"""imujoint.stats: the fast medians bitwise equal to numpy's."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from imujoint.stats import median, nanmedian


def _same(a: float, b: float) -> bool:
    """Equal bit for bit, but for the sign of a zero (numpy's is that of whichever zero its partition put in the
    middle)."""
    return (math.isnan(a) and math.isnan(b)) or (a == b and (a == 0 or math.copysign(1, a) == math.copysign(1, b)))


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 8, 100, 101, 3000, 15383])
def test_median_and_nanmedian_equal_numpy_bitwise(n: int) -> None:
    rng = np.random.default_rng(n)
    for trial in range(20):
        x = rng.standard_normal(n) * 10.0 ** rng.uniform(-5, 5)
        if trial % 3 == 1:
            x = np.round(x, 1)  # ties
        if trial % 3 == 2 and n > 1:
            x[rng.integers(0, n, size=max(1, n // 5))] = np.nan
        assert _same(median(x), float(np.median(x)))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # numpy's all-NaN warning
            ref = float(np.nanmedian(x))
        assert _same(nanmedian(x), ref)


def test_median_edges() -> None:
    assert math.isnan(median([])) and math.isnan(nanmedian([np.nan, np.nan]))
    assert median([[3.0, 1.0], [2.0, 4.0]]) == 2.5  # every element, as np.median without an axis
    assert median([np.inf, 1.0, 2.0]) == 2.0 and math.isnan(median([-np.inf, np.inf]))  # as numpy: inf - inf
    assert math.isnan(median([1.0, 2.0, np.nan])) and nanmedian([1.0, 2.0, np.nan]) == 1.5
    x = np.array([3.0, 1.0, 2.0])
    median(x)
    assert x.tolist() == [3.0, 1.0, 2.0]  # the input is left as it was
