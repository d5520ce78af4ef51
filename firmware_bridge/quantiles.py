"""A distribution kept in bounded memory: counts at a fixed resolution, for percentiles
of a run of any length.

``Quantiles(resolution, limit)`` counts each value ``x >= 0`` in the bin
``round(x / resolution)``; values of ``limit`` or more (rare by choice of ``limit``) are
kept exactly. Memory is at most ``limit / resolution`` counts (4 bytes each), however
many values come. ``percentile(q)`` is numpy's default (linear interpolation between
order statistics) over the values as binned, so it is exact to ``resolution / 2``;
``rms()``, ``max()`` and ``count`` are exact, and so is ``count_over(t)`` for each
threshold ``t`` named at construction (counted as values come, not from the bins).
"""

from __future__ import annotations

import math
from array import array

import numpy as np


class Quantiles:
    """Counts of non-negative values at ``resolution`` (their unit) below ``limit``."""

    def __init__(self, resolution: float, limit: float, thresholds: tuple[float, ...] = ()):
        if resolution <= 0 or limit <= resolution:
            raise ValueError("resolution must be > 0 and limit > resolution")
        self._over_t = {float(t): 0 for t in thresholds}   # values > t, exact
        self.resolution = float(resolution)
        self.limit = float(limit)
        self._bins = int(math.ceil(limit / resolution))
        self._counts = np.zeros(0, np.int32)     # grown to the largest bin used
        self._over = array("d")                  # values >= limit, exact
        self.count = 0
        self._sum_sq = 0.0
        self._max = -math.inf

    def add(self, values) -> None:
        """Count one value or an array of them (NaN is an error: filter first)."""
        v = np.asarray(values, float).ravel()
        if not v.size:
            return
        self.count += int(v.size)
        self._sum_sq += float(np.dot(v, v))
        self._max = max(self._max, float(v.max()))
        for t in self._over_t:
            self._over_t[t] += int(np.count_nonzero(v > t))
        big = v >= self.limit
        if big.any():
            self._over.extend(v[big].tolist())
            v = v[~big]
        if not v.size:
            return
        idx = np.rint(np.maximum(v, 0.0) / self.resolution).astype(np.int64)
        top = int(idx.max()) + 1
        if top > self._counts.size:                # grow by doubling, up to the limit
            grown = np.zeros(min(max(top, 2 * self._counts.size, 64), self._bins + 1),
                             np.int32)
            grown[:self._counts.size] = self._counts
            self._counts = grown
        self._counts[:top] += np.bincount(idx, minlength=top).astype(np.int32)

    def count_over(self, t: float) -> int:
        """How many values were greater than ``t``, exactly; ``t`` must be one of the
        thresholds given at construction (KeyError otherwise)."""
        return self._over_t[float(t)]

    def rms(self) -> float | None:
        return math.sqrt(self._sum_sq / self.count) if self.count else None

    def max(self) -> float | None:
        return self._max if self.count else None

    def _nth(self, k: int, cum: np.ndarray, over: np.ndarray) -> float:
        """The ``k``-th smallest value (0-based), as binned."""
        if k < cum[-1]:
            return float(np.searchsorted(cum, k, side="right")) * self.resolution
        return float(over[k - int(cum[-1])])

    def percentile(self, q: float) -> float | None:
        """The ``q``-th percentile (0..100), or None with no values."""
        if not self.count:
            return None
        cum = np.cumsum(self._counts) if self._counts.size else np.zeros(1, np.int64)
        over = np.sort(np.asarray(self._over, float))
        rank = q / 100 * (self.count - 1)
        lo = int(math.floor(rank))
        hi = min(lo + 1, self.count - 1)
        a, b = self._nth(lo, cum, over), self._nth(hi, cum, over)
        return a + (b - a) * (rank - lo)
