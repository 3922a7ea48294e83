"""tools.logs.streaming.percentile is np.percentile (method 'linear'), bit for bit."""
import math

import numpy as np
import pytest

from tools.logs.streaming import percentile


@pytest.mark.parametrize("n", [1, 2, 3, 7, 100, 1001, 200_000])
def test_percentile_equals_numpy(n):
    rng = np.random.default_rng(n)
    for scale in (1e-3, 1.0, 1e6):
        x = rng.normal(size=n) * scale
        x[: n // 3] = x[0]                       # ties
        for q in (0, 1, 37.5, 50, 99, 99.9, 100):
            assert percentile(x, q) == np.percentile(x, q), (n, scale, q)


def test_percentile_of_a_series_with_nan_is_nan():
    assert math.isnan(percentile(np.array([1.0, np.nan, 3.0]), 50))
