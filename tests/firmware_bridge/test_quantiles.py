"""Quantiles in bounded memory against numpy on the same values, and its memory bound."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_bridge.quantiles import Quantiles


def test_percentiles_match_numpy_to_half_the_resolution():
    rng = np.random.default_rng(1)
    values = np.abs(rng.normal(0, 1e-3, 20_000))
    values[:5] = [0.2, 0.5, 0.3, 0.15, 0.4]          # a few beyond the limit, kept exact
    q = Quantiles(1e-6, 0.1)
    for chunk in np.array_split(values, 37):
        q.add(chunk)
    assert q.count == values.size
    for p in (0, 1, 50, 95, 99, 99.99, 100):
        assert q.percentile(p) == pytest.approx(np.percentile(values, p), abs=0.5e-6), p
    assert q.rms() == pytest.approx(math.sqrt(np.mean(values ** 2)), rel=1e-12)
    assert q.max() == 0.5


def test_counts_over_thresholds_match_numpy_exactly():
    # values on and within half a bin of the thresholds, where binned counts would be wrong
    rng = np.random.default_rng(3)
    values = np.concatenate([rng.exponential(0.5e-3, 50_000), [1e-3, 2e-3, 1e-3 + 1e-9,
                                                                2e-3 - 1e-9, 0.3]])
    rng.shuffle(values)
    q = Quantiles(1e-6, 0.1, thresholds=(1e-3, 2e-3))
    for chunk in np.array_split(values, 13):
        q.add(chunk)
    assert q.count_over(1e-3) == int((values > 1e-3).sum())
    assert q.count_over(2e-3) == int((values > 2e-3).sum())
    with pytest.raises(KeyError):
        q.count_over(5e-3)


def test_values_on_the_grid_are_exact():
    # 150 values: 0 mm fifty times, then 1..100 mm; rank 0.95 * 149 = 141.55 lies between
    # 92 and 93 mm
    q = Quantiles(1e-6, 0.1)
    q.add([0.0] * 50)
    for k in range(1, 101):
        q.add(k * 1e-3)
    assert q.percentile(95) == pytest.approx(92.55e-3, abs=1e-12)
    assert q.percentile(50) == pytest.approx(np.percentile([0] * 50 + list(range(1, 101)), 50)
                                             * 1e-3, abs=1e-12)


def test_memory_does_not_grow_with_the_count():
    q = Quantiles(1e-6, 0.01)
    rng = np.random.default_rng(2)
    q.add(rng.uniform(0, 0.01, 1000))
    size = q._counts.nbytes
    for _ in range(50):
        q.add(rng.uniform(0, 0.01, 10_000))
    assert q._counts.nbytes == size <= 4 * (10_001 + 1)
    assert q.count == 501_000


def test_empty_and_bad_arguments():
    q = Quantiles(1.0, 10.0)
    assert q.percentile(50) is None and q.rms() is None and q.max() is None
    with pytest.raises(ValueError):
        Quantiles(0.0, 1.0)
