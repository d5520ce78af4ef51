"""The twin's gaps against hand-made real and simulated logs with known differences."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from bench.robot import load_robot
from bench.run.recorders.contacts import columns as contact_columns
from bench.run.recorders.servos import columns as servo_columns
from bench.twin import DIVERGED_RAD, compare

ROBOT = load_robot("mer_n6_point")


def write_servos(path, t, present):
    joints = ROBOT.joint_names()
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(servo_columns(joints))
        for k, tk in enumerate(t):
            row = [f"{tk:.6f}"]
            for j in range(len(joints)):
                row += ["0", f"{present[k, j]:.5f}", "0", "0"]
            w.writerow(row)


def write_contacts(path, t, on):
    feet = [f.foot for f in sorted(ROBOT.feet, key=lambda f: f.hub_bit)]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(contact_columns(feet))
        for k, tk in enumerate(t):
            w.writerow([f"{tk:.6f}", 0, *([int(on[k])] * len(feet))])


def test_gaps_are_the_known_offsets(tmp_path):
    n = len(ROBOT.joint_names())
    t = np.arange(0, 4, 0.01)
    real = np.tile(0.3 * np.sin(2 * math.pi * t / 0.5)[:, None], (1, n))
    real[t > 3.0] = real[t <= 3.0][-1]          # the real robot stopped reporting at 3 s
    sim = real.copy()
    sim[:, 0] += 0.05                           # joint 0: a constant 0.05 rad gap
    sim[t >= 1.0, 1] += 0.2                     # joint 1: diverges at 1.0 s
    write_servos(tmp_path / "servos.csv", t, real)
    write_servos(tmp_path / "twin_servos.csv", t, sim)
    stance = (t % 0.5) < 0.3                    # duty factor 0.6 in both
    write_contacts(tmp_path / "contacts.csv", t, stance)
    write_contacts(tmp_path / "twin_contacts.csv", t, stance)
    g = compare(tmp_path, ROBOT, plots=True)
    joints = ROBOT.joint_names()
    assert g["window_s"][1] == pytest.approx(3.0, abs=0.02)
    window = (t <= g["window_s"][1] + 1e-9)
    assert g["per_servo_rms_rad"][joints[0]] == pytest.approx(0.05, abs=1e-4)
    expected = 0.2 * math.sqrt(np.mean(t[window] >= 1.0))
    assert g["per_servo_rms_rad"][joints[1]] == pytest.approx(expected, abs=1e-3)
    assert g["per_servo_rms_rad"][joints[2]] == pytest.approx(0.0, abs=1e-5)
    assert g["diverged_at_s"] == {joints[1]: pytest.approx(1.0, abs=0.011)}
    assert 0.2 > DIVERGED_RAD > 0.05
    assert g["worst_joint"] == joints[1]
    assert g["period_s"]["real"] == pytest.approx(0.5, rel=0.02)
    assert g["duty_factor"]["real"] == pytest.approx(0.6, abs=0.02)
    assert g["duty_factor"]["sim"] == g["duty_factor"]["real"]
    assert (tmp_path / "sim_vs_real.png").stat().st_size > 10_000
    json.dumps(g)                                # plain JSON for summary.json


def test_head_paths_side_by_side_with_real_mocap(tmp_path):
    """With a real mocap.csv in the run (Motive CSV, Y-up), the twin's head path is set
    beside the real one: a path 1 cm to the side of the twin's is a 1 cm gap."""
    from bench.mocap.motive_csv import MotiveCsvWriter
    from bench.run.recorders.truth import columns as truth_columns

    n = len(ROBOT.joint_names())
    t = np.arange(0, 4, 0.01)
    q = np.tile(0.3 * np.sin(2 * math.pi * t / 0.5)[:, None], (1, n))
    write_servos(tmp_path / "servos.csv", t, q)
    write_servos(tmp_path / "twin_servos.csv", t, q)
    x = 0.05 * t                                   # 5 cm/s: 2.5 cm a 0.5 s period
    with open(tmp_path / "twin_truth.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(truth_columns(ROBOT.joint_names()))
        for k, tk in enumerate(t):
            w.writerow([f"{tk:.6f}", "", f"{x[k]:.6f}", "0", "0.05", "0", "0", "0", "1",
                        *(["0"] * n)])
    tm = np.arange(0, 4, 1 / 120)
    with MotiveCsvWriter(tmp_path / "mocap.csv", ["m1"], 120.0) as mw:
        for tk in tm:
            head = np.array([0.05 * tk, 0.01, 0.05])
            mw.write_frame(tk, head[None, :], (head, np.array([0, 0, 0, 1.0])))
    g = compare(tmp_path, ROBOT, plots=True)
    assert g["trajectory_gap_m"]["rms"] == pytest.approx(0.01, abs=1e-4)
    assert g["trajectory_gap_m"]["frames"] >= 470
    assert g["stride_m"]["real"] == pytest.approx(0.025, abs=1e-3)
    assert g["stride_m"]["sim"] == pytest.approx(g["stride_m"]["real"], abs=1e-3)
    json.dumps(g)
