"""Fault scripts on real runs of the reference firmware.

Two lockstep runs with one seed and one script (a dead servo that comes back, a latched
overload, packet loss at random moments, a stuck foot sensor, occluded markers) apply
the same faults at the same virtual times and write identical logs; the firmware names
what failed, walks on, reboots the latched servo (``--reboot-latched``) and leaves no
torque on. A third run, told to stop on a dead servo, stops with every torque off; a
fourth, on the wall clock, applies its fault too. The four go at once.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # four runs of 2.5-4 s of sim time at once

SCRIPT = """
[[fault]]
kind = "servo_dead"
id = 23
at_s = 1.6
duration_s = 1.0

[[fault]]
kind = "servo_error"
id = 3
error = "overload"
at_s = 1.5

[[fault]]
kind = "packet_drop"
direction = "both"
rate = 0.2
rate_hz = 2.0
duration_s = 0.2

[[fault]]
kind = "contact_stuck"
foot = 1
value = 1
at_cycle = 0

[[fault]]
kind = "markers_occluded"
markers = ["head_0"]
at_s = 0.5
duration_s = 0.5
"""

STOP = """
[[fault]]
kind = "servo_dead"
id = 41
at_s = 1.5
"""

WALL = """
[[fault]]
kind = "hub_silent"
at_s = 3.0
duration_s = 1.0
"""


def _argv(out, faults, clock, duration, fw_args):
    return [sys.executable, "-m", "bench.cli", "run", "--clock", clock, "--terrain", "flat",
            "--seed", "2", "--duration", str(duration), "--distance", "0", "--out", str(out),
            "--faults", str(faults), "--quiet", "--no-plots", f"--firmware-args={fw_args}"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("faults")
    for name, text in (("script", SCRIPT), ("stop", STOP), ("wall", WALL)):
        (root / f"{name}.toml").write_text(text)
    jobs = {
        "a": _argv(root / "a", root / "script.toml", "lockstep", 4.0, "--reboot-latched"),
        "b": _argv(root / "b", root / "script.toml", "lockstep", 4.0, "--reboot-latched"),
        "stop": _argv(root / "stop", root / "stop.toml", "lockstep", 2.5, "--on-dead-servo stop"),
        "wall": _argv(root / "wall", root / "wall.toml", "wall", 5.0, ""),
    }
    procs = {k: subprocess.Popen(v, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for k, v in jobs.items()}
    codes = {}
    for k, p in procs.items():
        log, _ = p.communicate(timeout=400)
        codes[k] = (p.returncode, log)
    return root, codes


def _events(rd, kinds=("fault", "fault_end", "hardware_error")):
    out = []
    for line in (rd / "events.jsonl").read_text().splitlines():
        e = json.loads(line)
        if e["kind"] in kinds:
            e.pop("t_wall")
            out.append(e)
    return out


def _until_stop(path, stop_s=4.0):
    """A CSV log's rows (sim time first) up to the run's stop instant, header included."""
    lines = path.read_text().splitlines()
    return lines[:1] + [ln for ln in lines[1:] if float(ln.split(",")[0]) < stop_s]


def _summary(rd):
    return json.loads((rd / "summary.json").read_text())


def test_the_same_seed_gives_the_same_faults_at_the_same_virtual_times(runs):
    root, codes = runs
    assert codes["a"][0] == 0, codes["a"][1][-2000:]
    a, b = _events(root / "a"), _events(root / "b")
    assert a == b
    started = [(e["fault"], e["t_sim"]) for e in a if e["kind"] == "fault"]
    # the timed ones at the first poll (50 ms of sim time) at or after their time
    assert ("servo_dead", 1.6) in started and ("servo_error", 1.5) in started
    assert ("markers_occluded", 0.5) in started
    assert any(k == "packet_drop" for k, _ in started)          # random, seeded
    assert started[0] == ("contact_stuck", 0.05)                # cycle 0: the first poll
    assert _summary(root / "a")["faults"] == _summary(root / "b")["faults"]
    # up to the stop (the firmware's shutdown after SIGTERM now and then starts 5 us
    # later: a known defect, docs/clocks.md)
    for name in ("truth.csv", "contacts.csv", "servos.csv"):
        assert _until_stop(root / "a" / name) == _until_stop(root / "b" / name), name
    # the Motive CSV's header names its take (the run directory): the frames must agree
    frames = [(root / r / "mocap.csv").read_text().splitlines()[7:] for r in "ab"]
    assert frames[0] == frames[1]


def test_every_fault_applied_is_an_event_and_in_the_summary(runs):
    root, _ = runs
    s = _summary(root / "a")["faults"]
    ev = [e for e in _events(root / "a") if e["kind"] == "fault"]
    assert [(a["n"], a["occurrence"], a["t_start_s"]) for a in s["applied"]] == \
        [(e["n"], e["occurrence"], round(e["t_sim"], 4)) for e in ev]
    dead = next(a for a in s["applied"] if a["fault"] == "servo_dead")
    assert dead["t_end_s"] == pytest.approx(2.6)
    assert s["bus"].get("dropped_to_host", 0) + s["bus"].get("dropped_to_servos", 0) > 0
    # the overload as the servo raises it: its Hardware Error Status, at once
    hw = [e for e in _events(root / "a") if e["kind"] == "hardware_error" and e["id"] == 3]
    assert hw and hw[0]["t_sim"] == 1.5 and hw[0]["bits"] == "OVERLOAD"
    # the occluded marker is missing from the Motive CSV for those 0.5 s
    rows = (root / "a" / "mocap.csv").read_text().splitlines()
    assert any(",," in r for r in rows[7:])


def test_the_reference_firmware_names_the_faults_walks_on_and_reboots(runs):
    root, _ = runs
    log = (root / "a" / "firmware.log").read_text()
    assert "fault: servo ID 23 (pitch_2) is not answering: walking on without it" in log
    assert "fault: servo ID 23 (pitch_2) answers again: re-configured, back in the gait" in log
    assert ("fault: servo ID 3 (yaw_2) reports Hardware Error Status 0x20 (overload), torque "
            "off (Shutdown): rebooted and re-configured") in log
    s = _summary(root / "a")
    assert s["firmware_exit_code"] == 0 and s["torque_on_at_end"] == []
    assert "recovered by a retry" in log


def test_the_rebooted_servo_tracks_its_goal_again(runs):
    """After the firmware's REBOOT (instruction 0x08 to ID 3 in the capture) the latched
    yaw servo is powered and follows the gait again, as a real one does."""
    import pandas as pd

    root, _ = runs
    rd = root / "a"
    reboot = None
    for line in (rd / "bus_capture.jsonl").read_text().splitlines()[1:]:
        e = json.loads(line)
        b = e.get("x", "").split()
        if e.get("d") == "host" and len(b) > 7 and b[4] == "03" and b[7] == "08":
            reboot = e["t"]
    assert reboot is not None and reboot < 3.6   # the run stops at 4 s
    sv = pd.read_csv(rd / "servos.csv")
    after = sv[(sv["sim_time"] > reboot + 0.2) & (sv["sim_time"] <= 4.0)]
    assert len(after) >= 20
    error = (after["yaw_2_goal"] - after["yaw_2_present"]).abs()
    assert error.median() < 0.1, error.describe()          # limp, it lags by 0.3-1 rad
    assert (after["yaw_2_current"] != 0).mean() > 0.9      # powered


def test_told_to_stop_the_firmware_stops_with_every_torque_off(runs):
    root, codes = runs
    s = _summary(root / "stop")
    assert s["firmware_exit_code"] == 6, codes["stop"][1][-2000:]
    assert s["sim_time_s"] < 2.5                        # it stopped itself
    assert s["torque_on_at_end"] == []
    assert "fault: servo ID 41 (shoulder_0_L) is not answering: stopping, torque off" in \
        (root / "stop" / "firmware.log").read_text()


def test_faults_apply_on_the_wall_clock_too(runs):
    root, codes = runs
    ev = _events(root / "wall")
    assert [e["fault"] for e in ev if e["kind"] == "fault"] == ["hub_silent"], codes["wall"][1][-2000:]
    start = next(e for e in ev if e["kind"] == "fault")["t_sim"]
    end = next(e for e in ev if e["kind"] == "fault_end")["t_sim"]
    assert 3.0 <= start < 3.3 and 1.0 <= end - start < 1.3
    # (what the firmware made of it depends on how far it got on a loaded machine's
    # wall clock: only the bench's side is asserted here)
    applied = _summary(root / "wall")["faults"]["applied"]
    assert [a["fault"] for a in applied] == ["hub_silent"] and applied[0]["t_end_s"] is not None
