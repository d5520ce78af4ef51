"""The fault script loader: a good script parses into its faults; every bad one fails in
one line naming the file and the field, like the project's other spec loaders."""

from __future__ import annotations

import pytest

from bench.faults import check_against, load_faults
from bench.robot import load_robot
from firmware_bridge.errors import SpecError

GOOD = """
seed = 4
[[fault]]
kind = "servo_dead"
joint = "pitch_2"
downstream = true
at_s = 2.5
duration_s = 1.5

[[fault]]
kind = "packet_corrupt"
direction = "to_host"
rate = 0.1
rate_hz = 0.2
duration_s = 0.5

[[fault]]
kind = "servo_error"
id = 3
error = "overheating"
at_cycle = 2

[[fault]]
kind = "markers_swapped"
markers = ["head_0", "head_1"]
at_distance_cm = 10
"""


def _load(tmp_path, text):
    p = tmp_path / "faults.toml"
    p.write_text(text)
    return load_faults(p)


def test_a_good_script_gives_its_faults_in_order(tmp_path):
    s = _load(tmp_path, GOOD)
    assert s.seed == 4
    assert [f.kind for f in s.faults] == ["servo_dead", "packet_corrupt", "servo_error",
                                          "markers_swapped"]
    dead, noise, err, swap = s.faults
    assert (dead.trigger, dead.value, dead.duration_s) == ("at_s", 2.5, 1.5)
    assert dead.params == {"joint": "pitch_2", "downstream": True}
    assert (noise.trigger, noise.value, noise.params["direction"]) == ("rate_hz", 0.2, "to_host")
    assert (err.trigger, err.value, err.duration_s) == ("at_cycle", 2.0, None)
    assert swap.trigger == "at_distance_cm" and swap.params["markers"] == ["head_0", "head_1"]


def test_targets_are_resolved_on_the_robot(tmp_path):
    robot = load_robot("mer_n6_point")
    s = check_against(_load(tmp_path, GOOD), robot, tuple(m.name for m in robot.markers))
    assert s.faults[0].params["id"] == 23          # pitch_2 on the canonical robot


BAD = [
    ("", "fault: is required"),
    ("[[fault]]\nkind = 'servo_melt'\nat_s = 1", "fault[0].kind: must be one of"),
    ("[[fault]]\nkind = 'hub_silent'", "fault[0].at_s: give exactly one of"),
    ("[[fault]]\nkind = 'hub_silent'\nat_s = 1\nat_cycle = 2", "(got at_s, at_cycle)"),
    ("[[fault]]\nkind = 'hub_silent'\nat_s = -1", "fault[0].at_s: must be from 0"),
    ("[[fault]]\nkind = 'hub_silent'\nrate_hz = 1", "fault[0].duration_s: is required with rate_hz"),
    ("[[fault]]\nkind = 'servo_dead'\nat_s = 1", "fault[0].id: give the servo's id or its joint"),
    ("[[fault]]\nkind = 'packet_drop'\nat_s = 1\nrate = 1.5", "fault[0].rate: must be from 0 to 1"),
    ("[[fault]]\nkind = 'packet_drop'\nat_s = 1\nrate = 0.1\ndirection = 'up'",
     "fault[0].direction: must be one of"),
    ("[[fault]]\nkind = 'baud_stuck'\nat_s = 1\nbaud = 12345", "fault[0].baud: must be an X-series baud"),
    ("[[fault]]\nkind = 'contact_stuck'\nat_s = 1\nfoot = 0\nvalue = 2", "fault[0].value: must be from 0 to 1"),
    ("[[fault]]\nkind = 'hub_silent'\nat_s = 1\ncolour = 'red'", "fault[0].colour: unknown field"),
    ("[[fault]]\nkind = 'markers_swapped'\nat_s = 1\nmarkers = ['a']", "fault[0].markers: must name two"),
    ("seed = -3\n[[fault]]\nkind = 'hub_silent'\nat_s = 1", "seed: must be at least 0"),
    ("fault = 3", "fault: must be an array of tables"),
    ("[[fault]\n", "not valid TOML"),
    ("[[fault]]\nkind = 'hub_silent'\nat_cycle = 1\nwindow_s = 2", "fault[0].window_s: goes with at_s only"),
    ("[[fault]]\nkind = 'hub_silent'\nat_s = 1\nwindow_s = -2", "fault[0].window_s: must be from 0"),
]


@pytest.mark.parametrize("text,message", BAD)
def test_a_bad_script_fails_in_one_line_naming_the_field(tmp_path, text, message):
    with pytest.raises(SpecError) as e:
        _load(tmp_path, text)
    line = str(e.value)
    assert message in line and "\n" not in line and line.startswith(str(tmp_path))


@pytest.mark.parametrize("body,message", [
    ("kind = 'servo_weak'\nid = 99\ntorque_fraction = 0.5", "fault[0].id: mer_n6_point has no servo with ID 99"),
    ("kind = 'encoder_offset'\njoint = 'tail'\noffset_deg = 5", "fault[0].joint: mer_n6_point has no joint 'tail'"),
    ("kind = 'contact_dropout'\nfoot = 30\nrate = 0.5", "fault[0].foot: mer_n6_point has no foot on hub bit 30"),
    ("kind = 'markers_occluded'\nmarkers = ['nose']", "fault[0].markers[0]: no marker 'nose'"),
])
def test_a_target_the_robot_lacks_is_named(tmp_path, body, message):
    robot = load_robot("mer_n6_point")
    s = _load(tmp_path, f"[[fault]]\n{body}\nat_s = 1\n")
    with pytest.raises(SpecError, match=message.replace("[", r"\[").replace("]", r"\]")):
        check_against(s, robot, tuple(m.name for m in robot.markers))


def test_merbench_run_refuses_a_bad_script_before_writing_anything(tmp_path):
    import subprocess
    import sys

    p = tmp_path / "f.toml"
    p.write_text("[[fault]]\nkind = 'servo_dead'\nid = 99\nat_s = 1\n")
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "bench.cli", "run", "--faults", str(p), "--out",
                        str(out), "--clock", "lockstep", "--quiet"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().count("\n") == 0 and "fault[0].id" in r.stderr
    assert not out.exists()


class _Contacts:
    touchdowns = ()


class _World:
    """What FaultTimeline reads of a world, for a hub fault: its time and contacts."""

    servo_ids = ()
    time = 0.0

    def contact_state(self):
        return _Contacts()


def _start_of(script, seed):
    from bench.faults.timeline import FaultTimeline

    w, events = _World(), []
    tl = FaultTimeline(script, seed, w, bus=type("Bus", (), {"apply_fault": lambda *a: None})(),
                       emit=lambda kind, **f: events.append(kind), distance=lambda: 0.0)
    while "fault" not in events:
        w.time = round(w.time + 0.05, 6)       # the run loop's polls, 50 ms of sim time
        tl.poll()
    return w.time


def test_a_window_draws_the_start_per_seed_uniformly_in_it(tmp_path):
    # at_s = 4 with window_s = 2: each seed starts it at its own moment of [4, 6) s, the
    # same moment again for the same seed; a poll comes every 50 ms
    s = _load(tmp_path, "[[fault]]\nkind = 'hub_silent'\nat_s = 4.0\nwindow_s = 2.0\n")
    assert s.faults[0].window_s == 2.0
    starts = [_start_of(s, seed) for seed in range(10)]
    assert all(4.0 <= t < 6.05 for t in starts)
    assert len(set(starts)) >= 7                 # 40 slots: ten seeds rarely share one
    assert starts == [_start_of(s, seed) for seed in range(10)]
    fixed = _load(tmp_path, "[[fault]]\nkind = 'hub_silent'\nat_s = 4.0\n")
    assert {_start_of(fixed, seed) for seed in range(3)} == {4.0}
