"""Percentiles in fixed memory for the service's timings (issue 13)."""

import math

import numpy as np
import pytest

from groundstation.core.percentiles import Percentiles


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_within_the_relative_error_of_numpy(seed):
    rng = np.random.default_rng(seed)
    values = rng.lognormal(mean=1.0, sigma=1.2, size=20000)        # ms: a long tail, as latencies have
    est = Percentiles()
    est.extend(values)
    for q in (0, 1, 10, 50, 90, 99, 99.9, 100):
        exact = float(np.percentile(values, q))
        assert est.percentile(q) == pytest.approx(exact, rel=est.rel_error), q
    assert est.count == len(values) and est.min == values.min() and est.max == values.max()
    assert est.mean == pytest.approx(values.mean())


def test_memory_is_fixed():
    est = Percentiles()
    size = len(est.bins)
    for k in range(200_000):
        est.add(0.5 + (k % 977) * 0.37)
    assert len(est.bins) == size < 1000 and est.count == 200_000


def test_deterministic_and_exact_at_the_ends():
    a, b = Percentiles(), Percentiles()
    for v in (3.0, 1.0, 2.0, 40.0):
        a.add(v)
    for v in (40.0, 2.0, 1.0, 3.0):                    # order does not matter
        b.add(v)
    assert [a.percentile(q) for q in range(0, 101, 5)] == [b.percentile(q) for q in range(0, 101, 5)]
    assert a.percentile(0) == 1.0 and a.percentile(100) == 40.0
    c = Percentiles()
    c.extend([7.25] * 10)
    assert c.percentile(50) == c.percentile(99) == 7.25        # clamped to min..max: exact


def test_empty_small_large_and_bad_values():
    est = Percentiles(lo=0.01, hi=1000.0)
    assert est.percentile(50) is None and est.mean is None and len(est) == 0
    est.extend([0.0, 1e-9, 5e6])                      # below lo, above hi: the end bins
    assert est.percentile(0) == 0.0 and est.percentile(100) == 5e6
    assert 0.0 <= est.percentile(50) <= 5e6
    with pytest.raises(ValueError):
        est.add(math.nan)
    with pytest.raises(ValueError):
        est.percentile(101)
    with pytest.raises(ValueError):
        Percentiles(lo=1.0, hi=0.5)
