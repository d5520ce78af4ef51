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


def test_the_tracks_end_with_the_gait_window_not_with_the_shutdown(tmp_path):
    # the robot walks until the gait window ends at 9 s, then stands through the
    # firmware's shutdown: that standing is no fault's, so recovery is not "never"
    import json

    import pandas as pd

    from bench.study.robustness import _speed_curve

    t = np.arange(0.0, 9.6, 1 / 120)
    x = np.minimum(V * t, V * 9.0)
    pd.DataFrame({"sim_time": t, "head_x": x, "head_y": 0 * t}).to_csv(tmp_path / "truth.csv",
                                                                        index=False)
    (tmp_path / "summary.json").write_text(json.dumps({"gait_window_s": [1.0, 9.0]}))
    tt, fwd = _speed_curve(tmp_path, 0.0)
    assert tt[-1] <= 9.0 and recovery_time(tt, fwd, 4.0, V) == 0.0
    assert recovery_time(t, x, 4.0, V) is None          # the whole track: "never"
