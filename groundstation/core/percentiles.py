"""Percentiles of a stream in fixed memory: for timings a long-running service keeps.

A histogram with logarithmic bins, not a sample: every value is counted (nothing is left to a
seed or to chance), the p99 of a run of days is as good as that of a minute, ``add`` is O(1),
and the memory is a fixed array of counts chosen at construction. The price is a bounded
relative error: every bin spans a factor ``1 + 2 * rel_error``, and a percentile is reported
at its bin's geometric centre, so it is within ``rel_error`` (1 % by default) of the value
``numpy.percentile`` gives on the whole list (with the same linear interpolation between
ranks). The smallest and largest values are kept exactly, and every answer is clamped to them.
A reservoir sample of the same size would have no error bound in the tail: its p99 rests on
the 1 % of the reservoir that happens to be there.

Values at or below ``lo`` share the first bin and values at or above ``hi`` the last (the
defaults, 1 us to 100 s in milliseconds, hold any decision time or latency of the service).
"""

from __future__ import annotations

import math


class Percentiles:
    """``add(value)``, then ``percentile(q)`` (q in 0..100, as numpy), ``count``, ``min``, ``max``, ``mean``."""

    def __init__(self, lo: float = 1e-3, hi: float = 1e5, rel_error: float = 0.01):
        if not (0 < lo < hi) or not (0 < rel_error < 0.5):
            raise ValueError("need 0 < lo < hi and 0 < rel_error < 0.5")
        self.lo, self.hi, self.rel_error = float(lo), float(hi), float(rel_error)
        self._log_g = math.log1p(2.0 * rel_error)
        self.bins = [0] * (int(math.ceil(math.log(hi / lo) / self._log_g)) + 1)
        self.count = 0
        self.total = 0.0
        self.min = math.inf
        self.max = -math.inf

    def __len__(self) -> int:
        return self.count

    def add(self, value: float) -> None:
        value = float(value)
        if math.isnan(value):
            raise ValueError("NaN is not a timing")
        self.bins[self._bin(value)] += 1
        self.count += 1
        self.total += value
        self.min = min(self.min, value)
        self.max = max(self.max, value)

    def extend(self, values) -> None:
        for v in values:
            self.add(v)

    @property
    def mean(self) -> float | None:
        return self.total / self.count if self.count else None

    def percentile(self, q: float) -> float | None:
        """The q-th percentile (numpy's default, linear between ranks), None when empty."""
        if not 0.0 <= q <= 100.0:
            raise ValueError(f"percentile {q} is not in 0..100")
        if not self.count:
            return None
        pos = q / 100.0 * (self.count - 1)
        below = math.floor(pos)
        a = self._at_rank(below)
        if pos == below:
            return a
        return a + (pos - below) * (self._at_rank(below + 1) - a)

    # ------------------------------------------------------------------------------------
    def _bin(self, value: float) -> int:
        if value <= self.lo:
            return 0
        if value >= self.hi:
            return len(self.bins) - 1
        return min(int(math.log(value / self.lo) / self._log_g), len(self.bins) - 1)

    def _at_rank(self, rank: int) -> float:
        """The value of the rank-th smallest (0-based): its bin's centre, clamped to min..max."""
        if rank <= 0:
            return self.min
        if rank >= self.count - 1:
            return self.max
        seen = 0
        for k, c in enumerate(self.bins):
            seen += c
            if seen > rank:
                centre = self.lo * math.exp((k + 0.5) * self._log_g)
                return min(max(centre, self.min), self.max)
        return self.max                                   # not reached: the counts sum to count
