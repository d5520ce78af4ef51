"""The tap's rebuilt ``servos.csv`` rows are due at the traffic's stamps, not at the
moments its bookkeeping happens to run: a bookkeeping thread that was kept off the CPU
for 60 ms still writes the rows of those 60 ms, each at its own time and with the state
the traffic had built by then."""

from __future__ import annotations

import math

import pytest

from firmware_bridge.bus_monitor import BusMonitor
from firmware_bridge.bus_spec import robot_bus_spec
from firmware_bridge.capture import Direction
from firmware_bridge.protocol import Instruction, encode_instruction, encode_status

from bench.robot import load_robot
from bench.run.recorders.rebuilt import RebuiltServoRecorder
from bench.run.recorders.servos import read_servos
from bench.run_dir import RunDirectory

ROBOT = "mer_n6_point"


def test_rows_of_a_late_call_are_every_due_row_with_the_state_at_its_time(tmp_path):
    robot = load_robot(ROBOT)
    joint = robot.joint_names()[0]
    sid = robot.servo(joint).id
    rd = RunDirectory(tmp_path, label="t")
    monitor = BusMonitor(robot_bus_spec(ROBOT))
    rec = RebuiltServoRecorder(rd, robot, monitor)
    # at 23 ms the servo reports Present Position (X series: address 132, 4 bytes)
    counts = robot.servo(joint).zero + 1024          # a quarter turn from the joint's zero
    rec.record(0.0230)                               # the rows due before that reply
    monitor.feed(0.0228, Direction.HOST,
                 encode_instruction(sid, Instruction.READ, bytes([132, 0, 4, 0])))
    monitor.feed(0.0230, Direction.DEVICE, encode_status(sid, 0, counts.to_bytes(4, "little")))
    rec.record(0.0600)                               # the bookkeeping's next turn, late
    rec.log.flush()
    h, rows = read_servos(rd.path / "servos.csv")
    times = [r[h.index("sim_time")] for r in rows]
    assert times == pytest.approx([k / 100 for k in range(7)], abs=1e-9)   # 0 .. 60 ms
    present = [r[h.index(f"{joint}_present")] for r in rows]
    assert all(math.isnan(v) for v in present[:3])   # 0, 10, 20 ms: not yet reported
    want = math.pi / 2 * robot.servo(joint).direction
    assert present[3:] == pytest.approx([want] * 4, abs=1e-4)
    rec.record(0.0600)                               # nothing new is due: no row
    rec.log.flush()
    assert len(read_servos(rd.path / "servos.csv")[1]) == 7
