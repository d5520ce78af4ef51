"""The parts of a run (bench/run/): the clock interface and the wall clock, stop rules,
recorders' schemas and readers, the summary's keys, and a clock plugged in from outside
(the bus served in the world's process) answering the official SDK."""

import json
import time
from types import SimpleNamespace

import numpy as np
import pytest

from bench.cli import main
from bench.run import CLOCKS, Clock, Run, RunConfig, StopReason, WallClock, parse_clock
from bench.run.recorders import ContactRecorder, ServoRecorder, TruthRecorder
from bench.run.recorders.contacts import read_contacts
from bench.run.recorders.servos import read_servos
from bench.run.recorders.truth import read_truth
from bench.run.stops import StopRules
from bench.run_dir import RunDirectory
from firmware_bridge.errors import MerbenchError


# -- the clock ------------------------------------------------------------------------
def test_an_unknown_clock_is_one_line_and_exit_2(tmp_path, capsys):
    for cmd in ("run", "serve"):
        out = tmp_path / cmd
        code = main([cmd, "--out", str(out), "--quiet", "--clock", "sundial"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1, err
        assert err[0].startswith("merbench: error: --clock sundial: unknown clock (known: wall")
        assert not out.exists()
    with pytest.raises(MerbenchError, match="takes no argument"):
        parse_clock("wall:2")
    assert isinstance(parse_clock("wall"), WallClock)


def test_the_firmwares_shutdown_grace_is_virtual_time_under_lockstep():
    # a loaded machine may take many wall seconds for a lockstep shutdown; a wall-time
    # grace would SIGKILL it in one run and not the other (different logs, one seed)
    fw = SimpleNamespace(poll=lambda: 0)              # exited, as the kernel sees it
    long_ago = time.monotonic() - 60.0
    wall = WallClock()
    assert wall.shutdown_over(long_ago, 1.2, 1.25, grace_s=3.0)
    assert wall.firmware_code(fw) == 0
    lock = parse_clock("lockstep")
    assert not lock.shutdown_over(long_ago, 1.2, 1.25, grace_s=3.0)
    assert lock.shutdown_over(long_ago, 1.2, 4.3, grace_s=3.0)
    # an exit is the host's to report once the firmware has run in virtual time
    lock._last = SimpleNamespace(instants=10)
    assert lock.firmware_code(fw) is None
    lock._exited = True
    assert lock.firmware_code(fw) == 0


def _bound_wall_clock(dt: float) -> WallClock:
    clock = WallClock()
    clock.bind(SimpleNamespace(dt=dt), bus=None)
    return clock


def test_the_wall_clock_never_gives_a_step_before_its_deadline():
    dt = 0.01
    clock = _bound_wall_clock(dt)
    t0 = time.monotonic()
    clock.start(t0)
    ticks = [clock.next_step() for _ in range(6)]
    for k, tick in enumerate(ticks):
        assert tick.wall >= t0 + k * dt
    assert ticks[0].poll and not ticks[1].poll          # polls every 50 ms of wall time
    assert clock.summary()["physics_steps"] == 6


def test_a_late_step_is_an_overrun_and_the_clock_catches_up_back_to_back():
    dt = 0.005
    clock = _bound_wall_clock(dt)
    clock.start(time.monotonic())
    clock.next_step()
    time.sleep(0.03)                                     # six periods lost
    late = clock.next_step()
    assert late.overrun and late.overruns == 1 and late.late > 0.02
    # the schedule stays fixed: the steps due meanwhile come at once
    a = time.monotonic()
    for _ in range(4):
        clock.next_step()
    assert time.monotonic() - a < 4 * dt
    s = clock.summary()
    assert s["overruns"] >= 1 and s["step_lateness_ms"]["max"] > 20
    assert s["fell_behind_realtime"] is True and s["overrun_threshold_ms"] == 2.0


def test_further_behind_than_max_lag_the_clock_resyncs():
    clock = WallClock(max_lag_s=0.02)
    clock.bind(SimpleNamespace(dt=0.005), bus=None)
    clock.start(time.monotonic())
    clock.next_step()
    time.sleep(0.05)
    tick = clock.next_step()
    assert tick.resync and clock.summary()["resyncs"] == 1


class _IdleBus:
    """A bus with nothing to serve: a descriptor that never becomes readable."""

    def __init__(self):
        import os
        self._r, self._w = os.pipe()

    def fileno(self):
        return self._r

    def service(self, now):
        pass

    def next_wakeup(self):
        return None


def test_a_scaled_clock_that_cannot_keep_pace_says_so():
    from bench.run.scaled_clock import ScaledClock

    clock = ScaledClock(2.0, max_lag_s=0.02)
    clock.bind(SimpleNamespace(dt=0.005), bus=_IdleBus())
    try:
        clock.start(time.monotonic())
        clock.next_step()
        time.sleep(0.1)                                  # a step that took 40 periods
        tick = clock.next_step()
        assert tick.resync
        (ev,) = clock.take_events()
        assert clock.take_events() == []                 # each reported once
        assert ev["kind"] == "scaled_behind" and ev["scale"] == 2.0
        # two steps of 5 ms of sim in over 0.1 s of wall: far under 2 x, and the
        # firmware's clock, at 2 x wall, ahead by about 2 x 0.1 s - 10 ms
        assert ev["achieved_scale"] < 0.2 and ev["firmware_ahead_s"] >= 0.18
        s = clock.summary()
        assert s["kept_pace"] is False and s["resyncs"] == 1
        assert s["achieved_scale"] < 0.2 and s["firmware_ahead_s"] >= 0.18
    finally:
        clock.close()


def test_the_clock_interface_defaults_add_nothing_to_the_firmware_or_the_bus():
    c = WallClock()
    assert c.firmware_env() == {} and c.bus_process_args() == [] and c.bus_time() is time.monotonic
    assert not c.bus_in_world
    with pytest.raises(TypeError):        # a clock must say what happens next
        type("Half", (Clock,), {})()


# -- stop rules -----------------------------------------------------------------------
def _check(rules, **kw):
    args = dict(t=1.0, bus_alive=True, bus_code=None, firmware_code=None, head=(0.5, 0.0),
                distance=lambda: 0.0)
    args.update(kw)
    return rules.check(**args)


def test_stop_rules_in_order_with_their_events():
    rules = StopRules(duration=2.0, distance=0.3, extent=((0.0, 1.0), (-0.4, 0.4)))
    assert _check(rules) is None
    s = _check(rules, bus_alive=False, bus_code=-9, firmware_code=3)
    assert s.reason is StopReason.ERROR and s.event == ("error", {"message": "the bus process died",
                                                                  "code": -9})
    s = _check(rules, firmware_code=3, t=2.5)
    assert s.reason is StopReason.FIRMWARE_CRASHED and s.event[1] == {"code": 3, "how": "exit code 3"}
    assert _check(rules, firmware_code=0).reason is StopReason.FIRMWARE_EXITED
    assert _check(rules, t=2.0).reason is StopReason.DURATION and _check(rules, t=2.0).at == 2.0
    assert _check(rules, distance=lambda: 0.31).reason is StopReason.DISTANCE
    assert _check(rules, head=(1.01, 0.0)).reason is StopReason.TERRAIN_EDGE
    assert _check(rules, head=None, t=1.5) is None        # nothing recorded yet
    assert StopRules().check(1e6, True, None, None, (99.0, 99.0), lambda: 99.0) is None
    assert json.dumps(StopReason.TERRAIN_EDGE) == '"terrain edge"'


# -- recorders --------------------------------------------------------------------------
class _World:
    joint_names = ("yaw_0", "pitch_0")
    foot_names = ("foot_0_L", "foot_0_R")

    def __init__(self):
        self.t = 0.0

    def head_pose(self):
        return np.array([self.t, 0.1, 0.02]), np.array([0.0, 0.0, 0.0, 1.0])

    def joint_positions(self):
        return np.array([0.1, -0.2])

    def servo_table(self):
        return (np.array([self.t, 0.0]), np.array([0.0, 0.0]), np.array([1.0, 0.0]),
                np.array([0.05, 0.0]))

    def foot_contacts(self):
        return np.array([True, self.t > 0.05])


def test_each_recorder_writes_its_schema_at_its_rate_and_its_reader_reads_it(tmp_path):
    rd = RunDirectory(tmp_path, path=tmp_path / "r")
    w = _World()
    robot = SimpleNamespace(hub_bit=lambda f: {"foot_0_L": 0, "foot_0_R": 1}[f])
    rows = []
    recs = [TruthRecorder(rd, w, on_row=lambda *a: rows.append(a)), ServoRecorder(rd, w),
            ContactRecorder(rd, w, robot)]
    for k in range(501):                       # 1 s at 500 Hz
        w.t = k / 500
        for r in recs:
            r.record(w.t, wall=w.t + 0.5)
    rd.close({}, interrupted=False)
    header, truth = read_truth(rd.file("truth.csv"))
    assert header == ["sim_time", "wall_time", "head_x", "head_y", "head_z", "head_qx",
                      "head_qy", "head_qz", "head_qw", "yaw_0", "pitch_0"]
    assert len(truth) == 121 == len(rows)      # 120 Hz over 1 s, both ends
    assert truth[-1, 1] == pytest.approx(truth[-1, 0] + 0.5)
    header, servos = read_servos(rd.file("servos.csv"))
    assert header[:5] == ["sim_time", "yaw_0_goal", "yaw_0_present", "yaw_0_velocity", "yaw_0_current"]
    assert len(servos) == 101
    t, goal = recs[1].goals()
    assert np.allclose(goal, servos[:, 1], atol=1e-5) and t[1] == pytest.approx(0.01)
    header, contacts = read_contacts(rd.file("contacts.csv"))
    assert header == ["sim_time", "mask", "foot_0_L", "foot_0_R"]
    # the mask has bit hub_bit(foot) per foot in contact
    assert contacts[0, 1] == 1 and contacts[-1, 1] == 3
    tc, m = recs[2].matrix()
    assert m.shape == (101, 2) and m[-1].all()


def test_a_reader_names_a_missing_column(tmp_path):
    p = tmp_path / "truth.csv"
    p.write_text("sim_time,head_x\n0,1\n")
    with pytest.raises(MerbenchError, match="missing columns head_y"):
        read_truth(p)


# -- a clock from outside, the bus in the world's process ---------------------------------
class InWorldWallClock(WallClock):
    name = "wall-in-world"

    def __init__(self):
        super().__init__(bus_in_world=True)


PROBE = """
import json, sys
import dynamixel_sdk.port_handler as handler
from dynamixel_sdk import PacketHandler, PortHandler
handler.LATENCY_TIMER = 250      # a correctness probe: a loaded machine must not time it out
port = PortHandler(sys.argv[1]); port.baudrate = 1_000_000; assert port.openPort()
ph = PacketHandler(2.0)
import time
ping = ph.ping(port, 1)[:2]
# the robot is placed just above the ground and lands within a few ms of sim time: read
# the hub until every foot is down (5 s of wall at most) instead of racing the landing
end, reads = time.monotonic() + 5, 0
while True:
    hub, reads = ph.read4ByteTxRx(port, 200, 128), reads + 1
    if hub[1] != 0 or hub[0] == (1 << 12) - 1 or time.monotonic() > end:
        break
    time.sleep(0.02)
got = {"ping": ping, "hub": hub, "hub_reads": reads, "pos": ph.read4ByteTxRx(port, 1, 132)}
open(sys.argv[2], "w").write(json.dumps(got))
"""


def test_a_registered_clock_serves_the_bus_in_the_worlds_process(tmp_path, monkeypatch):
    # A clock plugged in through CLOCKS decides where the bus runs; with the bus in the
    # world's process the official SDK (as the firmware) finds a servo and the hub and
    # reads the world's state.
    import shlex
    import sys

    from dynamixel_sdk import COMM_SUCCESS

    monkeypatch.setitem(CLOCKS, "wall-in-world", lambda arg, realtime=True: InWorldWallClock())
    out = tmp_path / "probe.json"
    fw = f"{shlex.quote(sys.executable)} -c {shlex.quote(PROBE)} {{port}} {shlex.quote(str(out))}"
    cfg = RunConfig(run_dir=tmp_path / "r", terrain="flat", start=(1.0, 0.0, 0.0), progress=False,
                    firmware=fw, duration=30, distance=None, mocap=False, plots=False,
                    clock="wall-in-world", rt_priority=0)
    res = Run(cfg).execute()
    s = res.summary
    assert s["stop_reason"] == "firmware exited" and s["firmware_exit_code"] == 0
    got = json.loads(out.read_text())
    assert tuple(got["ping"]) == (1060, COMM_SUCCESS)                   # XL430-W250-T
    mask, comm, err = got["hub"]
    assert (comm, err) == (COMM_SUCCESS, 0) and mask == (1 << 12) - 1   # all feet down
    pos, comm, err = got["pos"]
    assert comm == COMM_SUCCESS and abs(pos - 2048) < 20                # joint 0 at rest
    assert s["bus"]["replies"] == 2 + got["hub_reads"]
    meta = json.loads((res.run_dir / "meta.json").read_text())
    assert meta["bus"]["process_pid"] is None and s["bus_scheduler"] == "in the world's process"
    assert (res.run_dir / "bus_capture.jsonl").read_text().count('"d": "device"') == 2 + got["hub_reads"]


def test_step_lateness_is_counted_in_bounded_memory_as_numpy_counts_it():
    from bench.run.clock import StepLateness

    rng = np.random.default_rng(4)
    late = np.concatenate([rng.exponential(0.4e-3, 3 * StepLateness.BATCH + 123),
                           [0.001, 0.002, 0.9]])        # on both thresholds, beyond the limit
    rng.shuffle(late)
    counter = StepLateness()
    for x in late:
        counter.append(float(x))
    assert len(counter._buf) < StepLateness.BATCH         # handed on in batches
    s = counter.summary_ms()
    ms = late * 1e3
    assert s["steps"] == late.size
    assert s["over_1ms"] == int((ms > 1).sum()) and s["over_2ms"] == int((ms > 2).sum())
    assert s["max"] == 900.0
    assert s["p50"] == pytest.approx(np.median(ms), abs=0.55e-3)       # to 1 us bins
    assert s["p99"] == pytest.approx(np.percentile(ms, 99), abs=0.55e-3)
    assert StepLateness().summary_ms() == {}
