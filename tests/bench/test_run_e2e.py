"""End to end: the reference firmware, as a child process on a wire-timed pty bus,
drives the simulated 12-legged MER.

The walks run under the lockstep clock (docs/clocks.md): the firmware's time is the
world's, so the machine's load changes nothing and the values are asserted tightly (a
2 s gait period in sim time, 200 control ticks a period, every Contact Mask the hub sent
counted by the firmware). The signal tests (a killed firmware, Ctrl-C, kill -9, serve)
stay on the wall clock, and the killed-firmware run is the wall clock's smoke test of the
reference firmware. They are the slow part of the suite (a few gait periods each, about
5-15 s of wall time on 2 idle cores); each asserts on the run directory a user would look at.
"""

import csv
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from bench.run import Run, RunConfig

pytestmark = pytest.mark.slow  # real runs of the reference firmware: see the docstring

SERVO_IDS = [*range(1, 6), *range(21, 26), *range(41, 53), *range(61, 73)]   # mer_n6_point
HUB, TORQUE_ENABLE = 200, 64

# head 1 m into the 3 m flat field: room for 4 cycles at ~0.4 BL/cycle before its edge
FLAT_START = (1.0, 0.0, 0.0)

FILES = ("meta.json", "truth.csv", "servos.csv", "contacts.csv", "bus_capture.jsonl",
         "events.jsonl", "summary.json", "trajectory.png", "displacement.png", "firmware.log")


def run(tmp_path, name, clock="lockstep", **kw) -> dict:
    cfg = RunConfig(run_dir=tmp_path / name, progress=False, clock=clock, **kw)
    res = Run(cfg).execute()
    return res


def events(run_dir: Path) -> list[dict]:
    return [json.loads(l) for l in (run_dir / "events.jsonl").read_text().splitlines()]


def periods(run_dir: Path) -> list[tuple[float, float]]:
    """(d_hat, A_p) the firmware printed at the end of each period."""
    out = []
    for line in (run_dir / "firmware.log").read_text().splitlines():
        if line.startswith("period "):
            kv = dict(w.split("=") for w in line.split()[2:])
            out.append((float(kv["d_hat"]), float(kv["A_p"])))
    return out


def csv_table(path: Path) -> tuple[list[str], np.ndarray]:
    """A run CSV read with the standard library (not the project's readers); an empty
    cell is NaN."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array([[v if v else "nan" for v in r] for r in rows[1:]], dtype=float)


def capture_packets(run_dir: Path) -> list[tuple[str, object]]:
    """("host" | "device", Packet) for every packet in bus_capture.jsonl, in order."""
    from firmware_bridge.capture import CaptureReader, Direction
    from firmware_bridge.protocol import PacketParser

    parsers = {Direction.HOST: PacketParser(), Direction.DEVICE: PacketParser()}
    return [(e.direction.value, p) for e in CaptureReader(run_dir / "bus_capture.jsonl")
            for p in parsers[e.direction].feed(e.data)]


def torque_off_replies(packets) -> dict[int, tuple[int, int | None]]:
    """Per servo ID: (value of its last Torque Enable write, error byte of the status
    that answered it, or None when none did), from the wire."""
    out, pending = {}, None
    for direction, p in packets:
        if direction == "host":
            pending = None
            if p.instruction == 0x03 and p.params[:2] == bytes([TORQUE_ENABLE, 0]):
                out[p.id] = (p.params[2], None)
                pending = p.id
        elif pending is not None and p.id == pending:
            out[pending] = (out[pending][0], p.error)
            pending = None
    return out


def hub_masks(packets) -> list[int]:
    """Every Contact Mask the firmware read from the hub (ID 200, address 128), in order."""
    masks, asked = [], False
    for direction, p in packets:
        if direction == "host":
            asked = p.id == HUB and p.instruction == 0x02 and p.params[:2] == bytes([128, 0])
        elif asked and p.id == HUB and p.error == 0 and len(p.params) == 4:
            masks.append(int.from_bytes(p.params, "little"))
            asked = False
    return masks


def assert_rate(sim_times: np.ndarray, hz: float, physics_dt: float) -> None:
    """Rows at ``hz`` of sim time: each at the first physics step past its due time, so
    every gap is 1/hz to within one physics step, and they average 1/hz."""
    gaps = np.diff(sim_times)
    assert np.all(np.abs(gaps - 1 / hz) <= physics_dt + 1e-6), (gaps.min(), gaps.max())
    assert (sim_times[-1] - sim_times[0]) / len(gaps) == pytest.approx(1 / hz, rel=0.01)


def period_ticks(run_dir: Path) -> list[int]:
    """The tick count the firmware printed for each period."""
    return [int(line.rsplit("ticks=", 1)[1]) for line in
            (run_dir / "firmware.log").read_text().splitlines() if line.startswith("period ")]


def assert_complete(run_dir: Path) -> dict:
    for f in FILES:
        assert (run_dir / f).exists(), f
    summary = json.loads((run_dir / "summary.json").read_text())
    meta = json.loads((run_dir / "meta.json").read_text())
    assert meta["robot"] == "mer_n6_point" and "git_commit" in meta
    rows = (run_dir / "truth.csv").read_text().splitlines()
    assert len(rows) > 10 and rows[0].startswith("sim_time,wall_time,head_x")
    return summary


@pytest.fixture(scope="module")
def flat_walk(tmp_path_factory):
    """The open-loop walk on flat ground (4 periods at A_p = 0) that the walk, log,
    duty-factor and MAVLink tests all read, one run for them all: its MAVLink mocap
    stream (ATT_POS_MOCAP and ODOMETRY) goes to a ground station listening here.
    Returns (the run, the message types the station heard with their counts, the
    systems they came from)."""
    import threading

    from pymavlink import mavutil

    listener = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="common")
    port = listener.port.getsockname()[1]
    heard: dict[str, int] = {}
    sources: set[int] = set()
    done = threading.Event()

    def listen():
        while not done.is_set():
            msg = listener.recv_match(blocking=True, timeout=0.2)
            if msg is not None and msg.get_type() != "BAD_DATA":
                heard[msg.get_type()] = heard.get(msg.get_type(), 0) + 1
                sources.add(msg.get_srcSystem())

    thread = threading.Thread(target=listen, daemon=True)
    thread.start()
    try:
        res = run(tmp_path_factory.mktemp("flat"), "ap0", terrain="flat", start=FLAT_START,
                  firmware_mode="open", firmware_args="--ap 0 --cycles 4", distance=None,
                  duration=30, mavlink=f"udpout:127.0.0.1:{port}", mavlink_odometry=True)
        time.sleep(0.3)                                  # the last datagrams in flight
    finally:
        done.set()
        thread.join(5)
        listener.close()
    return res, heard, sources


@pytest.fixture(scope="module")
def flat_open(flat_walk):
    return flat_walk[0]


def test_reference_firmware_walks_forward_on_flat(flat_open):
    s = assert_complete(flat_open.run_dir)
    assert s["stop_reason"] == "firmware exited" and s["firmware_exit_code"] == 0
    assert s["bl_per_cycle"] > 0.15
    # in lockstep the firmware's 2 s period is sim time: the log's estimate is 2 s to
    # within a physics step or two, and the firmware ran 4 periods of 200 ticks, none
    # skipped; a tick may start late by the firmware's own work in virtual time (its
    # per-period health check), never by a tenth of a tick
    assert s["gait_period_s"] == pytest.approx(2.0, abs=0.01)
    assert period_ticks(flat_open.run_dir) == [200] * 4
    log = (flat_open.run_dir / "firmware.log").read_text()
    assert "800 ticks in 8.000 s = 100.00 Hz achieved (requested 100 Hz), late " in log
    assert ", skipped 0, " in log
    worst = re.search(r"worst lateness ([0-9.]+) ms", log)
    assert worst is None or float(worst.group(1)) < 1.0, log
    assert s["bus"]["reply_lateness_ms"]["over_sdk_timeout"] == 0
    # heading drift: the path's direction stays within 15 degrees of the start heading
    assert abs(s["heading_drift_rad"]) < math.radians(15)
    ev = [e["kind"] for e in events(flat_open.run_dir)]
    assert ev[0] == "firmware_start" and "firmware_exit" in ev
    # the firmware left torque off: on the wire, every servo's last Torque Enable write
    # was 0, and each servo answered it with a clean status (read back from the capture)
    assert s["bus"]["errors"] == 0
    assert torque_off_replies(capture_packets(flat_open.run_dir)) == \
        {i: (0, 0) for i in SERVO_IDS}


def test_the_logs_have_their_rates_columns_and_ranges(flat_open):
    run_dir = flat_open.run_dir
    head, truth = csv_table(run_dir / "truth.csv")
    truth_joints = head[9:]
    assert head[:9] == ["sim_time", "wall_time", "head_x", "head_y", "head_z", "head_qx",
                        "head_qy", "head_qz", "head_qw"] and len(head) == 9 + 34
    physics_dt = 1 / json.loads((run_dir / "meta.json").read_text())["physics"]["rate"]
    assert_rate(truth[:, 0], 120, physics_dt)
    assert np.isnan(truth[:, 1]).all()                 # lockstep logs no wall time (docs/clocks.md)
    assert np.linalg.norm(truth[:, 5:9], axis=1) == pytest.approx(1.0, abs=1e-5)
    head, servos = csv_table(run_dir / "servos.csv")
    names = [h[:-len("_goal")] for h in head[1::4]]
    assert len(names) == 34 and names[0] == "yaw_0" and "lift_5_R" in names
    assert head[1:] == [f"{n}_{q}" for n in names for q in ("goal", "present", "velocity",
                                                           "current")]
    assert names == truth_joints
    assert_rate(servos[:, 0], 100, physics_dt)
    goal, present = servos[:, 1::4], servos[:, 2::4]
    # joint angles within +-pi/2 (every joint's travel), and present follows goal: over
    # the run, the typical gap is well under the gait's amplitudes (~0.5 rad)
    assert np.abs(goal).max() < math.pi / 2 and np.abs(present).max() < math.pi / 2
    assert np.median(np.abs(goal - present)) < 0.05
    assert np.isfinite(servos).all()
    head, contacts = csv_table(run_dir / "contacts.csv")
    feet = head[2:]
    assert head[:2] == ["sim_time", "mask"] and len(feet) == 12 and feet[0] == "foot_0_L"
    assert_rate(contacts[:, 0], 100, physics_dt)
    down = contacts[:, 2:]
    assert set(np.unique(down)) <= {0.0, 1.0}
    # the mask is the feet's bits (docs/bus.md: foot i_L is bit 2i, i_R bit 2i + 1)
    bits = [2 * int(f.split("_")[1]) + (f.endswith("_R")) for f in feet]
    assert (contacts[:, 1] == (down * (1 << np.array(bits))).sum(axis=1)).all()
    assert 0.3 < down.mean() < 0.7                            # walking: about half down
    for png in ("trajectory.png", "displacement.png"):
        img = cv2.imread(str(run_dir / png))
        assert img is not None and img.shape[0] > 200 and img.shape[1] > 200
        assert img.std() > 10                                 # a picture, not a blank


def test_duty_factor_is_half_without_and_lower_with_a_vertical_wave(flat_open, tmp_path):
    d0 = flat_open.summary["duty_factor"]
    assert d0 == pytest.approx(0.5, abs=0.05)
    # two periods suffice: in open loop every period lifts the feet alike
    res = run(tmp_path, "ap20", terrain="flat", start=FLAT_START, firmware_mode="open",
              firmware_args="--ap pi/9 --cycles 2", distance=None, duration=30, plots=False)
    d1 = res.summary["duty_factor"]
    # the vertical wave lifts each foot for part of its stance: well below (0.33 here)
    assert d1 < d0 - 0.1, (d0, d1)
    assert period_ticks(res.run_dir) == [200] * 2


def test_siso_raises_the_vertical_wave_when_feet_miss_contact_on_rg032(tmp_path):
    res = run(tmp_path, "siso", terrain="rg032", seed=3, firmware_mode="siso",
              firmware_args="--cycles 3", distance=None, duration=30, plots=False)
    p = periods(res.run_dir)
    assert len(p) == 3
    # d_hat from the wire: the Contact Masks the hub sent, one per control tick, split
    # into the periods by the tick counts the firmware printed (ticks=N)
    masks = hub_masks(capture_packets(res.run_dir))
    ticks = period_ticks(res.run_dir)
    feet = np.array([[m >> b & 1 for b in range(12)] for m in masks], dtype=float)
    d_printed = np.array([d for d, _ in p])
    # in lockstep no reply is ever late: one mask a tick, 200 ticks a period, each
    # period's d_hat the mean of its masks (printed to 4 decimals)
    assert ticks == [200] * 3 and len(masks) == sum(ticks)
    ends = np.cumsum(ticks)
    d_wire = [feet[e - n:e].mean() for e, n in zip(ends, ticks)]
    assert d_printed == pytest.approx(d_wire, abs=5e-5 + 1e-9)
    # the paper's law on each period: A_p = 3.2 (d - d_hat), d = 0.5, clamped to [0, pi/4]
    for d, a in p:
        assert a == pytest.approx(min(max(3.2 * (0.5 - d), 0.0), math.pi / 4), abs=2e-4)
    # the world agrees: over the run's gait window (the three periods, in sim time), the
    # feet's stance fraction in contacts.csv (100 Hz) is the firmware's (its 100 Hz reads
    # of the hub fall between the same physics steps)
    s = res.summary
    lo, hi = s["gait_window_s"]
    assert hi - lo == pytest.approx(3 * 2.0, abs=0.05)
    _, contacts = csv_table(res.run_dir / "contacts.csv")
    gait = contacts[(contacts[:, 0] >= lo) & (contacts[:, 0] < hi)]
    d_world = gait[:, 2:].mean()
    assert d_world == pytest.approx(np.average(d_printed, weights=ticks), abs=0.005)
    # on the blocks the feet miss contact: d_hat below the commanded 0.5 in some period,
    # and A_p rose above 0 there
    assert d_printed.min() < 0.45 and max(a for _, a in p) > 0.1


@pytest.mark.alone(reason="wall clock: its start-up waits are real time")
def test_a_killed_firmware_leaves_a_complete_run(tmp_path):
    # The firmware dies mid-gait (SIGKILL): the run logs the crash and ends cleanly
    # (its Bus Watchdogs stopping the servos: tests/firmware/test_bus_watchdog.py). On the
    # wall clock (the default), killed 4 s of wall time in: the wall clock's smoke test.
    cfg = RunConfig(run_dir=tmp_path / "kill", terrain="flat", start=FLAT_START, progress=False,
                    firmware_mode="open", distance=None, duration=30)
    assert cfg.clock == "wall"
    r = Run(cfg)
    killer_done = []

    def kill_later(port):
        import threading

        def go():
            time.sleep(4.0)
            os.killpg(r.firmware.pid, signal.SIGKILL)
            killer_done.append(True)
        threading.Thread(target=go, daemon=True).start()

    r.on_ready = kill_later
    res = r.execute()
    s = assert_complete(res.run_dir)
    assert killer_done and s["stop_reason"] == "firmware crashed"
    assert s["firmware_exit_code"] == -signal.SIGKILL and s["interrupted"] is False
    crash = [e for e in events(res.run_dir) if e["kind"] == "firmware_crash"]
    assert crash and crash[0]["how"] == "killed by SIGKILL"


@pytest.mark.alone(reason="wall clock: its start-up waits are real time")
def test_interrupting_merbench_stops_the_firmware_and_flags_the_run(tmp_path):
    out = tmp_path / "int"
    p = subprocess.Popen([sys.executable, "-m", "bench.cli", "run", "--terrain", "flat",
                          "--start", "1.0,0,0",
                          "--out", str(out), "--quiet", "--distance", "0"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 30
    while not (out / "firmware.log").exists() or "ready" not in (out / "firmware.log").read_text():
        assert time.monotonic() < deadline and p.poll() is None, p.stdout.read() if p.poll() else ""
        time.sleep(0.2)
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    text, _ = p.communicate(timeout=30)
    assert p.returncode == 130, text
    s = assert_complete(out)
    assert s["interrupted"] is True and s["status"] == "interrupted"
    assert s["stop_reason"] == "interrupted"
    fw = [e for e in events(out) if e["kind"] in ("firmware_exit", "firmware_crash")]
    assert fw and fw[-1]["during"] == "shutdown"
    # the bus stayed alive while the firmware switched torque off: on the wire, every
    # servo's last Torque Enable write is 0 and was answered by a clean status
    assert torque_off_replies(capture_packets(out)) == {i: (0, 0) for i in SERVO_IDS}
    assert fw[-1]["kind"] == "firmware_exit" and fw[-1]["code"] == 0
    # the firmware is gone
    pid = json.loads((out / "events.jsonl").read_text().splitlines()[0])["pid"]
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_mavlink_user_listener_gets_every_message_while_the_firmware_runs(flat_walk):
    # With --mavlink the bench streams ATT_POS_MOCAP (and, asked, ODOMETRY) to the user's
    # address, and gives the reference firmware its own copy on a port of its own: a
    # ground station listening on the user's port receives every message the bench sent
    # (the run's .tlog holds them), while the firmware's HEARTBEAT and NAMED_VALUE_FLOATs
    # come back into the .tlog, all read with pymavlink.
    from pymavlink import mavutil

    res, heard, sources = flat_walk
    assert res.summary["firmware_exit_code"] == 0
    log = mavutil.mavlink_connection(str(res.run_dir / "mavlink.tlog"))
    seen: dict[tuple[str, int], int] = {}
    names = set()
    while (msg := log.recv_match()) is not None:
        key = (msg.get_type(), msg.get_srcSystem())
        seen[key] = seen.get(key, 0) + 1
        if msg.get_type() == "NAMED_VALUE_FLOAT":
            names.add(msg.name)
    sent = seen.get(("ATT_POS_MOCAP", 200), 0)
    assert sent > 50                                       # the bench's stream, system 200
    assert heard.get("ATT_POS_MOCAP") == sent              # every one reached the user
    assert heard.get("ODOMETRY") == seen.get(("ODOMETRY", 200)) == sent
    assert sources == {200}                                # none of the firmware's
    assert seen.get(("HEARTBEAT", 1), 0) >= 2              # the firmware, at 1 Hz
    assert {"d_hat", "A_p"} <= names


def test_mavlink_odometry_needs_mavlink(tmp_path):
    from bench.cli import main

    assert main(["run", "--mavlink-odometry", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()


@pytest.mark.alone(reason="wall clock: its start-up waits are real time")
def test_a_kill_9_of_merbench_takes_the_bus_process_with_it(tmp_path):
    # SIGKILL gives merbench no chance to clean up: the bus process must still go (its
    # stdin closes), the shared-memory seam must not be left in /dev/shm (it is unlinked
    # as soon as both sides have mapped it), and the logs flushed so far stay readable.
    out = tmp_path / "k9"
    shm_before = set(os.listdir("/dev/shm")) if os.path.isdir("/dev/shm") else set()
    p = subprocess.Popen([sys.executable, "-m", "bench.cli", "run", "--terrain", "flat",
                          "--start", "1.0,0,0", "--out", str(out), "--quiet", "--distance", "0"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 30
    while not (out / "firmware.log").exists() or "ready" not in (out / "firmware.log").read_text():
        assert time.monotonic() < deadline and p.poll() is None
        time.sleep(0.2)
    time.sleep(1.0)
    meta = json.loads((out / "meta.json").read_text())
    bus_pid = meta["bus"]["process_pid"]
    fw_pid = events(out)[0]["pid"]
    p.kill()
    p.wait(timeout=10)
    try:
        deadline = time.monotonic() + 10
        while True:
            try:
                os.kill(bus_pid, 0)
            except ProcessLookupError:
                break
            # a zombie of the dead parent is reaped by init; /proc tells it is gone or dead
            stat = Path(f"/proc/{bus_pid}/stat")
            if stat.exists() and stat.read_text().split()[2] == "Z":
                break
            assert time.monotonic() < deadline, "the bus process outlived merbench"
            time.sleep(0.1)
    finally:
        try:
            os.killpg(fw_pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    if shm_before or os.path.isdir("/dev/shm"):
        # a seam of another run going at the same time (tests in parallel) lives only
        # until its bus process maps it: wait a while for those; a leaked one stays
        deadline = time.monotonic() + 10
        while left := {f for f in set(os.listdir("/dev/shm")) - shm_before
                       if f.startswith("merbench-seam")}:
            assert time.monotonic() < deadline, left
            time.sleep(0.2)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "running"          # what a kill -9 leaves: the last flush
    assert len((out / "truth.csv").read_text().splitlines()) > 10


@pytest.mark.alone(reason="wall clock: its start-up waits are real time")
def test_serve_answers_an_external_firmware_until_ctrl_c(tmp_path):
    # `merbench serve`: world and bus up, no child firmware; an SDK client started by
    # hand finds every servo and the hub (feet at rest on flat ground all in contact).
    from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

    link, out = tmp_path / "ttyMER0", tmp_path / "serve"
    p = subprocess.Popen([sys.executable, "-m", "bench.cli", "serve", "--terrain", "flat",
                          "--start", "1.0,0,0", "--link", str(link), "--out", str(out),
                          "--quiet", "--no-mocap", "--no-plots"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = ""
        deadline = time.monotonic() + 30
        while "bench port" not in line:
            assert time.monotonic() < deadline and p.poll() is None
            line = p.stdout.readline()
        assert str(link) in line
        port = PortHandler(str(link))
        port.baudrate = 1_000_000
        assert port.openPort()
        ph = PacketHandler(2.0)
        # the feet settle on the floor: wait for 0.5 s of sim time (a servo's Realtime
        # Tick, address 120, counts it in ms), however long that takes on this machine
        deadline = time.monotonic() + 30
        while (tick := ph.read2ByteTxRx(port, 1, 120))[1] != COMM_SUCCESS or tick[0] < 500:
            assert time.monotonic() < deadline and p.poll() is None
            time.sleep(0.05)
        ids = json.loads((out / "meta.json").read_text())
        assert ph.ping(port, 1)[:2] == (1060, COMM_SUCCESS)          # XL430-W250-T
        assert ph.ping(port, 41)[:2] == (1240, COMM_SUCCESS)         # XC330-M288-T
        mask, res, err = ph.read4ByteTxRx(port, 200, 128)            # Contact Mask
        assert (res, err) == (COMM_SUCCESS, 0) and mask == (1 << 12) - 1
        port.closePort()
        assert ids["bus"]["port"] == str(link)
    finally:
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=30)
    assert p.returncode == 0                         # Ctrl-C is how serve is meant to end
    s = json.loads((out / "summary.json").read_text())
    assert s["stop_reason"] == "interrupted" and s["bus"]["replies"] >= 3
    assert not link.exists()


# A firmware that arms yaw_0's Bus Watchdog (100 ms) mid-move and then goes quiet, and
# drives lift_0_L into the floor with a tiny PWM limit so it overloads (e-manual: torque
# saturated for a while sets Overload Error).
WATCHDOG_FIRMWARE = """
import sys, time
from dynamixel_sdk import PacketHandler, PortHandler
port = PortHandler(sys.argv[1])
port.openPort()
port.setBaudRate(1000000)
ph = PacketHandler(2.0)
def w(size, dxl_id, address, value):
    fn = {1: ph.write1ByteTxRx, 2: ph.write2ByteTxRx, 4: ph.write4ByteTxRx}[size]
    for _ in range(5):
        if fn(port, dxl_id, address, value)[0] == 0:
            return
    sys.exit(f"write {dxl_id}:{address} failed")
w(4, 1, 112, 10)             # yaw_0: Profile Velocity 10 x 0.229 rpm (0.24 rad/s)
w(1, 1, 98, 5)               # Bus Watchdog 5 x 20 ms
w(1, 1, 64, 1)               # torque on
w(4, 1, 116, 2048 + 300)     # a goal 0.46 rad away: about 2 s of travel
w(2, 61, 100, 40)            # lift_0_L: Goal PWM 40 of 885
w(1, 61, 64, 1)
w(4, 61, 116, 2048 - 400)    # lift < 0: the foot pushed into the floor
print("armed", flush=True)
time.sleep(60)               # silent: the watchdog expires
"""


def test_a_watchdog_expiry_and_an_overload_in_a_run(tmp_path):
    script = tmp_path / "fw.py"
    script.write_text(WATCHDOG_FIRMWARE)
    res = run(tmp_path, "wd", terrain="flat", start=FLAT_START, mocap=False, rt_priority=0,
              firmware=f"{sys.executable} {script} {{port}}", distance=None, duration=3.0,
              plots=False)
    assert res.summary["stop_reason"] == "duration"
    ev = events(res.run_dir)
    wd = [e for e in ev if e["kind"] == "watchdog_expired"]
    hw = [e for e in ev if e["kind"] == "hardware_error"]
    assert [(e["id"], e["joint"]) for e in wd] == [(1, "yaw_0")]
    assert [(e["id"], e["joint"]) for e in hw] == [(61, "lift_0_L")]
    assert hw[0]["status"] & 0x20 and "OVERLOAD" in hw[0]["bits"]
    # the overload needs the torque saturated for the servo's overload time (1.5 s)
    assert hw[0]["t_sim"] >= 1.5
    # the world's response: yaw_0 stopped where it was when the watchdog expired, far
    # short of its goal, and stayed there (Profile Velocity 0, goal := present)
    head, truth = csv_table(res.run_dir / "truth.csv")
    yaw = truth[:, head.index("yaw_0")]
    after = truth[:, 0] >= wd[0]["t_sim"] + 0.2
    assert 0.0 < yaw[after][0] < 0.2                       # moved a little, then stopped
    assert np.ptp(yaw[after]) < 0.01


def test_the_default_job_stops_at_its_distance_and_says_when_rt_is_refused(tmp_path, monkeypatch,
                                                                            capsys):
    # The default job (reference firmware, SISO) with a short distance, where SCHED_FIFO
    # is refused (as for a user without rtprio; here the call is made to fail), and the
    # image path in the loop at 1 Hz; then `merbench mocap render` over the run.
    from bench.cli import build_parser, main
    from bench.mocap.motive_csv import read_motive_csv

    assert RunConfig().distance == 0.60                                  # the paper's 60 cm
    assert build_parser("run").parse_args(["run"]).distance == 0.60
    real = os.sched_setscheduler

    def refuse_fifo(pid, policy, param):
        if policy & ~getattr(os, "SCHED_RESET_ON_FORK", 0) == os.SCHED_FIFO:
            raise PermissionError(1, "Operation not permitted")
        return real(pid, policy, param)

    monkeypatch.setattr(os, "sched_setscheduler", refuse_fifo)
    res = run(tmp_path, "dist", terrain="flat", start=FLAT_START, distance=0.05,
              duration=30, mocap_image_rate=1.0)
    s = assert_complete(res.run_dir)
    assert s["stop_reason"] == "distance"
    assert 0.05 <= s["distance_m"] < 0.08                 # stopped once it got there
    assert s["scheduler"] == "normal (SCHED_FIFO not permitted)"
    rt = [e for e in events(res.run_dir) if e["kind"] == "realtime_priority_unavailable"]
    assert len(rt) == 1 and rt[0]["requested"] == 50
    # the image path ran in the loop: about one frame a second of sim time
    live = read_motive_csv(res.run_dir / "mocap_image.csv", to_world="y")
    assert abs(len(live.frames) - s["sim_time_s"]) <= 1.5 and len(live.frames) >= 1
    assert np.diff(live.times) == pytest.approx(1.0, abs=0.05)
    # the offline render over the same run: every 12th truth row (10 Hz), a video too
    capsys.readouterr()
    assert main(["mocap", "render", str(res.run_dir), "--every", "12", "--size", "320x256"]) == 0
    summary = json.loads(capsys.readouterr().out.split("least visible")[0])
    rendered = read_motive_csv(res.run_dir / "mocap_image.csv", to_world="y")
    assert summary["frames"] == len(rendered.frames) >= 10 * s["sim_time_s"] - 1
    assert np.diff(rendered.times) == pytest.approx(0.1, abs=0.005)
    assert 0 < summary["error_rms_m"] < 5e-3
    videos = list(res.run_dir.glob("mocap_overhead.*"))
    assert videos and videos[0].stat().st_size > 1000


def test_rt_priority_0_and_no_pin_are_in_the_summary(tmp_path):
    # two runs of a trivial firmware: --rt-priority 0 (normal scheduling, asked for), and
    # the default priority with --no-pin (SCHED_FIFO where permitted, but unpinned)
    from bench.cli import main

    quiet = f"{sys.executable} -c 'import time; time.sleep(30)' {{port}}"
    base = ["run", "--terrain", "flat", "--start", "1.0,0,0", "--no-mocap", "--quiet",
            "--distance", "0", "--duration", "0.3", "--no-plots", "--firmware", quiet]
    assert main([*base, "--out", str(tmp_path / "rt0"), "--rt-priority", "0"]) == 0
    s = json.loads((tmp_path / "rt0" / "summary.json").read_text())
    assert (s["scheduler"], s["bus_scheduler"]) == ("normal", "normal")
    assert "realtime_priority_unavailable" not in s["events"]
    assert main([*base, "--out", str(tmp_path / "nopin"), "--no-pin"]) == 0
    s = json.loads((tmp_path / "nopin" / "summary.json").read_text())
    if s["scheduler"].startswith("SCHED_FIFO"):             # permitted (root, or rtprio)
        assert s["scheduler"] == "SCHED_FIFO 50" and "CPU" not in s["scheduler"]
        assert s["bus_scheduler"].startswith("SCHED_FIFO 51")
    else:
        assert s["scheduler"] == "normal (SCHED_FIFO not permitted)"
        assert s["events"]["realtime_priority_unavailable"] == 1
