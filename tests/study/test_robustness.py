"""The robustness study's recovery time, on head tracks whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from bench.study.robustness import recovery_time

T = np.arange(0.0, 12.0, 1 / 120)
V = 0.05                                   # m/s, the baseline's speed


def test_a_robot_that_never_slows_recovers_at_once():
    assert recovery_time(T, V * T, 4.0, V) == 0.0


def test_a_robot_that_stops_for_two_seconds_recovers_when_its_window_is_back_to_half():
    # stands still from 4 s to 6 s, then walks on at full speed: the 1 s window's speed
    # is back at half (0.5 V) when half of it is walking, at 6.5 s
    fwd = np.where(T < 4, V * T, np.where(T < 6, 4 * V, 4 * V + V * (T - 6)))
    assert recovery_time(T, fwd, 4.0, V) == pytest.approx(2.5, abs=1 / 120 + 1e-9)


def test_a_robot_that_never_walks_again_never_recovers():
    fwd = np.minimum(V * T, 4 * V)
    assert recovery_time(T, fwd, 4.0, V) is None
    assert recovery_time(T, fwd, 4.0, 0.0) is None          # no baseline speed: no answer
