"""``merbench tap`` against a "real robot" that is a bus emulator on a second pty.

The far bus (``FarBus``: the robot's devices, ``Bus`` + ``BusEngine``, wire timing) runs
in a thread of the test, so the test reads its registers directly: that is the ground
truth the tap's rebuilt files and its safe stop are checked against. The tap itself is
the ``merbench tap`` command in a child process, as a lab would start it; the firmware
is either the reference firmware or the test writing packets to the tap's pty.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import serial

from firmware_bridge.bus import Bus
from firmware_bridge.bus_spec import robot_bus_spec
from firmware_bridge.devices import build_devices
from firmware_bridge.engine import BusEngine
from firmware_bridge.protocol import BROADCAST_ID, Instruction, PacketParser, encode_instruction
from firmware_bridge.servo_io import ContactState
from firmware_bridge.transports.pty import PtyTransport

from bench.robot import load_robot
from bench.run.recorders.contacts import read_contacts
from bench.run.recorders.servos import read_servos

pytestmark = pytest.mark.slow  # real-time tap runs against a far bus on a pty

REPO = Path(__file__).resolve().parents[2]
ROBOT = "mer_n6_point"
FAST = "[servo]\nease_s = 0.2\n[gait]\nperiod_s = 0.5\n"


class FarBus:
    """The robot's bus on a pty, served from a thread: the tap's "real robot"."""

    def __init__(self):
        self.devices = build_devices(robot_bus_spec(ROBOT))
        self.by_id = {d.id: d for d in self.devices}
        self.transport = PtyTransport()
        self.path = self.transport.slave_path
        self.bus = Bus(self.transport, BusEngine(self.devices, time.monotonic), timing="wire")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)

    def _serve(self):
        # real servos answer in hardware time: this thread (only) at SCHED_FIFO where
        # permitted, so a loaded machine does not make the "robot" miss its replies
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(60))
        except (OSError, AttributeError):
            pass
        try:
            self.bus.serve_forever(self._stop, idle=0.002)
        except Exception:      # closed under it (the vanishing port)
            pass

    def reg(self, i: int, name: str) -> int:
        return self.by_id[i].table.get(name)

    def unplug(self) -> None:
        """The adapter pulled out: the far end closes."""
        self._stop.set()
        self._thread.join(5)
        self.bus.close()

    def __enter__(self) -> "FarBus":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        if not self._stop.is_set():
            self.unplug()


def tap(port: str, out: Path, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "bench.cli", "tap", "--port", port, "--robot", ROBOT,
           "--out", str(out), "--quiet", *args]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def wait_port(p: subprocess.Popen, timeout: float = 60.0) -> str:
    """The tap's pty path, from its first line."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = p.stdout.readline()
        if line.startswith("tap port: "):
            return line.split(": ", 1)[1].strip()
        if not line and p.poll() is not None:
            raise AssertionError(f"tap exited {p.returncode}: {p.stderr.read()}")
    raise AssertionError("the tap did not say its port")


def events(run: Path) -> list[dict]:
    return [json.loads(x) for x in (run / "events.jsonl").read_text().splitlines()]


def servo_ids() -> list[int]:
    robot = load_robot(ROBOT)
    return [robot.servo(j).id for j in robot.joint_names()]


class Client:
    """A minimal Protocol 2.0 host on the tap's pty (the test as the firmware)."""

    def __init__(self, port: str):
        self.ser = serial.Serial(port, 1_000_000, timeout=0)
        self.parser = PacketParser(accept_status=True)

    def xfer(self, packet: bytes, replies: int = 0, timeout: float = 2.0) -> list:
        self.ser.write(packet)
        got: list = []
        end = time.monotonic() + timeout
        while len(got) < replies and time.monotonic() < end:
            data = self.ser.read(4096)
            if data:
                got += self.parser.feed(data)
            else:
                time.sleep(0.0005)
        assert len(got) >= replies, f"{len(got)} of {replies} replies"
        return got

    def close(self):
        self.ser.close()


def u16(v: int) -> bytes:
    return bytes([v & 0xFF, v >> 8])


def joint_angle(robot, joint: str, counts: int) -> float:
    """Register counts -> joint angle, by docs/contracts.md (no Homing Offset, forward)."""
    s = robot.servo(joint)
    return (counts - s.zero) * 2 * math.pi / 4096 * s.direction


def test_rebuilt_servos_and_contacts_match_the_far_bus(tmp_path):
    """Sync, bulk, fast and indirect reads through the tap: servos.csv's last row is
    the far devices' own goal and present position, contacts.csv the hub's mask; the
    tap's Ctrl-C switches every servo's torque off."""
    robot = load_robot(ROBOT)
    ids = servo_ids()
    body, legs = ids[:len(ids) // 3], ids[len(ids) // 3:]
    with FarBus() as far:
        far.by_id[robot.hub_id].state_source = lambda: ContactState(mask=0b101)
        p = tap(far.path, tmp_path / "run", "--decode")
        c = Client(wait_port(p))
        try:
            c.xfer(encode_instruction(ids[0], Instruction.PING), 1)
            sync = lambda addr, n, vals: encode_instruction(  # noqa: E731
                BROADCAST_ID, Instruction.SYNC_WRITE,
                u16(addr) + u16(n) + b"".join(bytes([i]) + v.to_bytes(n, "little")
                                              for i, v in vals.items()))
            c.xfer(sync(64, 1, {i: 1 for i in ids}))
            goals = {i: 2048 + 3 * k - 50 for k, i in enumerate(ids)}
            c.xfer(sync(116, 4, goals))
            end = time.monotonic() + 20
            while time.monotonic() < end and any(
                    far.reg(i, "Present Position") != goals[i] for i in ids):
                time.sleep(0.05)
            # servo ids[0]: Indirect Address 1..4 -> Present Position, read as Indirect Data
            ind = far.by_id[ids[0]].spec.indirect[0]
            c.xfer(encode_instruction(ids[0], Instruction.WRITE, u16(ind.address)
                                      + b"".join(u16(132 + k) for k in range(4))), 1)
            c.xfer(encode_instruction(ids[0], Instruction.READ, u16(ind.data) + u16(4)), 1)
            c.xfer(encode_instruction(BROADCAST_ID, Instruction.FAST_SYNC_READ,
                                      u16(132) + u16(4) + bytes(body[1:])), 1)
            c.xfer(encode_instruction(BROADCAST_ID, Instruction.BULK_READ, b"".join(
                bytes([i]) + u16(128) + u16(8) for i in legs)), len(legs))
            c.xfer(encode_instruction(robot.hub_id, Instruction.READ,
                                      u16(far.by_id[robot.hub_id].spec.item("Contact Mask").address)
                                      + u16(far.by_id[robot.hub_id].spec.item("Contact Mask").size)), 1)
            time.sleep(0.3)                    # a few rows of servos.csv after the reads
            present = {i: far.reg(i, "Present Position") for i in ids}
            goal = {i: far.reg(i, "Goal Position") for i in ids}
        finally:
            c.close()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
        assert all(far.reg(i, "Torque Enable") == 0 for i in ids)
    # --decode: one line a transaction, live, in the project's decoder's words
    assert f"PING           id {ids[0]}" in out
    assert any(x.split()[1:2] == ["FAST_SYNC_READ"] and "Present Position=" in x
               for x in out.splitlines())
    run = tmp_path / "run"
    meta = json.loads((run / "meta.json").read_text())
    assert meta["kind"] == "real"
    h, rows = read_servos(run / "servos.csv")
    last = rows[-1]
    for j in robot.joint_names():
        i = robot.servo(j).id
        assert last[h.index(f"{j}_goal")] == pytest.approx(joint_angle(robot, j, goal[i]), abs=2e-5)
        assert last[h.index(f"{j}_present")] == pytest.approx(joint_angle(robot, j, present[i]),
                                                              abs=2e-5)
    hc, crow = read_contacts(run / "contacts.csv")
    assert crow[-1][hc.index("mask")] == 0b101
    s = json.loads((run / "summary.json").read_text())
    assert s["outcome"] == "completed" and s["bus"]["timeouts"] == 0
    assert s["safe_stop"]["confirmed"] == sorted(ids)
    # the capture is a merbench capture: the project's decoder reads it
    from firmware_bridge.decode import decode_capture
    lines = list(decode_capture(run / "bus_capture.jsonl"))
    assert any("FAST_SYNC_READ" in x for x in lines) and any("BULK_READ" in x for x in lines)


def reference_firmware(port: str, config: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "firmware.mer_gait", "--port", port, "--mode", "open",
            "--config", str(config), *args]


def test_reference_firmware_through_the_tap_gets_the_direct_outcome(tmp_path):
    """Exit code, the periods it ran, and the far bus's configuration and torque-off
    are the same through the tap as connected directly, one run each; and the tap was
    transparent: every byte the firmware and the tap's safe stop sent reached the far
    bus, and every byte the far bus sent was forwarded (counts on both sides, which no
    timing changes)."""
    cfg = tmp_path / "fast.toml"
    cfg.write_text(FAST)
    ids = servo_ids()
    watched = ("Torque Enable", "Operating Mode", "Profile Velocity", "Profile Acceleration",
               "Position P Gain", "Position D Gain", "Return Delay Time", "Bus Watchdog")

    def outcome(via_tap: bool):
        with FarBus() as far:
            if via_tap:
                run = tmp_path / "run"
                cmd = " ".join(reference_firmware("{port}", cfg, "--cycles", "2"))
                p = tap(far.path, run, "--firmware", cmd)
                out, err = p.communicate(timeout=180)
                log = (run / "firmware.log").read_text()
                summary = json.loads((run / "summary.json").read_text())
                code = summary["firmware_exit_code"]
                assert p.returncode == (0 if code == 0 else 3), err
                time.sleep(0.1)         # the far bus's last replies counted
                assert (summary["bus"]["bytes_out"], summary["bus"]["bytes_in"]) == \
                    (far.bus.bytes_in, far.bus.bytes_out)
                assert summary["bus"]["bytes_out"] > 0 and summary["bus"]["bytes_in"] > 0
            else:
                fw = subprocess.run(reference_firmware(far.path, cfg, "--cycles", "2"),
                                    cwd=REPO, capture_output=True, text=True, timeout=180)
                log, code = fw.stdout + fw.stderr, fw.returncode
            regs = {i: tuple(far.reg(i, name) for name in watched) for i in ids}
        periods = sum(1 for line in log.splitlines() if line.startswith("period "))
        return code, periods, regs

    direct, tapped = outcome(False), outcome(True)
    assert direct[:2] == (0, 2)
    assert tapped == direct


def test_firmware_killed_mid_run_leaves_every_servo_torque_off(tmp_path):
    cfg = tmp_path / "fast.toml"
    cfg.write_text(FAST)
    ids = servo_ids()
    with FarBus() as far:
        cmd = " ".join(reference_firmware("{port}", cfg))      # runs until stopped
        p = tap(far.path, tmp_path / "run", "--firmware", cmd)
        end = time.monotonic() + 120
        while time.monotonic() < end and not all(far.reg(i, "Torque Enable") for i in ids):
            time.sleep(0.1)
        assert all(far.reg(i, "Torque Enable") for i in ids), "the firmware never enabled torque"
        pid = next(e["pid"] for e in events(tmp_path / "run") if e["kind"] == "firmware_start")
        os.kill(pid, signal.SIGKILL)
        out, err = p.communicate(timeout=60)
        assert p.returncode == 3, err                      # the firmware failed
        off = [i for i in ids if far.reg(i, "Torque Enable") == 0]
        assert off == ids
    ev = events(tmp_path / "run")
    stop = next(e for e in ev if e["kind"] == "safe_stop")
    assert stop["confirmed"] == sorted(ids)
    assert any(e["kind"] == "firmware_crash" for e in ev)


def test_no_safe_stop_leaves_torque_on(tmp_path):
    """The safe stop is what switched torque off: without it, it stays on."""
    ids = servo_ids()
    with FarBus() as far:
        p = tap(far.path, tmp_path / "run", "--no-safe-stop")
        c = Client(wait_port(p))
        c.xfer(encode_instruction(BROADCAST_ID, Instruction.SYNC_WRITE, u16(64) + u16(1)
                                  + b"".join(bytes([i, 1]) for i in ids)))
        time.sleep(0.2)
        c.close()
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=60)
        assert p.returncode == 0
        assert all(far.reg(i, "Torque Enable") == 1 for i in ids)
    assert not any(e["kind"] == "safe_stop" for e in events(tmp_path / "run"))


def one_error_line(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1, err
    return lines[0]


def test_missing_port_one_line_complete_directory(tmp_path):
    p = tap(str(tmp_path / "ttyUSB9"), tmp_path / "run")
    out, err = p.communicate(timeout=60)
    assert p.returncode == 2
    assert "no such port" in one_error_line(err)
    run = tmp_path / "run"
    assert [e["cause"] for e in events(run) if e["kind"] == "port_error"] == ["missing"]
    s = json.loads((run / "summary.json").read_text())
    assert s["status"] == "completed" and s["exit_code"] == 2
    assert json.loads((run / "meta.json").read_text())["kind"] == "real"


def test_busy_port_one_line_complete_directory(tmp_path):
    with FarBus() as far:
        holder = serial.Serial(far.path, 1_000_000, exclusive=True)
        try:
            p = tap(far.path, tmp_path / "run")
            out, err = p.communicate(timeout=60)
        finally:
            holder.close()
    assert p.returncode == 2
    assert "busy" in one_error_line(err)
    assert [e["cause"] for e in events(tmp_path / "run") if e["kind"] == "port_error"] == ["busy"]


def test_port_vanishing_mid_run_one_line_complete_directory(tmp_path):
    ids = servo_ids()
    with FarBus() as far:
        p = tap(far.path, tmp_path / "run")
        c = Client(wait_port(p))
        c.xfer(encode_instruction(ids[0], Instruction.PING), 1)
        far.unplug()
        out, err = p.communicate(timeout=60)
        c.close()
    assert p.returncode == 1
    assert "gone" in one_error_line(err) or "hung up" in err
    run = tmp_path / "run"
    lost = [e for e in events(run) if e["kind"] == "port_lost"]
    assert len(lost) == 1 and lost[0]["cause"] == "lost"
    s = json.loads((run / "summary.json").read_text())
    assert s["outcome"] == "bench failure" and s["bus"]["packets_in"] >= 1
    assert (run / "servos.csv").exists() and (run / "bus_capture.jsonl").exists()


def test_replay_reproduces_a_lockstep_run(tmp_path):
    """A lockstep run's capture replayed on its terrain and start: the same trajectory
    and joint angles, row for row (measured: identical to the last digit written)."""
    run, rep = tmp_path / "run", tmp_path / "replay"
    subprocess.run([sys.executable, "-m", "bench.cli", "run", "--clock", "lockstep",
                    "--terrain", "flat", "--duration", "2.5", "--distance", "0", "--no-mocap",
                    "--no-plots", "--quiet", "--out", str(run)],
                   cwd=REPO, check=True, capture_output=True, timeout=300)
    r = subprocess.run([sys.executable, "-m", "bench.cli", "bus", "replay",
                        str(run / "bus_capture.jsonl"), "--out", str(rep), "--no-plots"],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    from bench.run.recorders.truth import read_truth
    h, a = read_truth(run / "truth.csv")
    h2, b = read_truth(rep / "truth.csv")
    assert h == h2 and len(a) == len(b) > 200
    assert np_max_abs(a[:, 0], b[:, 0]) == 0.0                 # the same sample times
    cols = [h.index(c) for c in h if c not in ("sim_time", "wall_time")]
    assert np_max_abs(a[:, cols], b[:, cols]) <= 1e-6
    moved = np_max_abs(a[:1, cols], a[-1:, cols])
    assert moved > 0.05                                         # it did walk
    meta = json.loads((rep / "meta.json").read_text())
    assert meta["kind"] == "replay" and meta["capture_kind"] == "run"


def np_max_abs(a, b) -> float:
    import numpy as np
    return float(np.nanmax(np.abs(np.asarray(a) - np.asarray(b))))


def test_twin_follows_a_simulated_real_robot(tmp_path):
    """The "real" robot is a simulated one (``merbench serve`` on flat ground, the
    bus on a pty); the twin, driven by the tapped writes, stays near it. The bound is
    measured on this 2-core machine (joint RMS 0.059 rad where the "real" world kept
    real time, 0.19 rad at a load average of 15 where it fell behind; docs/real-robot.md)."""
    cfg = tmp_path / "fast.toml"
    cfg.write_text(FAST)
    link = tmp_path / "ttyREAL"
    serve = subprocess.Popen([sys.executable, "-m", "bench.cli", "serve", "--terrain", "flat",
                              "--start", "0,0,0", "--link", str(link), "--no-mocap",
                              "--no-plots", "--quiet", "--out", str(tmp_path / "real")],
                             cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in serve.stdout:
            if line.startswith("waiting for a firmware"):
                break
        cmd = " ".join(reference_firmware("{port}", cfg, "--cycles", "2"))
        p = tap(str(link), tmp_path / "run", "--firmware", cmd, "--twin", "--terrain", "flat",
                "--start", "0,0,0")
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
    finally:
        serve.send_signal(signal.SIGINT)
        serve.communicate(timeout=60)
    run = tmp_path / "run"
    twin = json.loads((run / "summary.json").read_text())["twin"]
    assert twin["samples"] > 20
    assert twin["rms_rad"] < TWIN_RMS_BOUND_RAD, twin
    assert (run / "sim_vs_real.png").stat().st_size > 10_000
    table = (run / "sim_vs_real.csv").read_text().splitlines()[0].split(",")
    assert "yaw_0_real" in table and "yaw_0_sim" in table


TWIN_RMS_BOUND_RAD = 0.35


def test_natnet_recorded_into_the_tap_run_on_its_clock(tmp_path):
    """``--natnet``: a NatNet server (the bench's own, streaming the emulated rig at
    120 Hz from a thread) recorded by the tap into the run's mocap.csv, on the tap's
    clock; with nobody streaming the tap ends before it forwards, exit 2, one line."""
    import socket

    import numpy as np

    from bench.mocap.motive_csv import read_motive_csv
    from bench.mocap.recorder import MocapRecorder
    from bench.mocap.replay import ReplayScene
    from bench.mocap.rig import auto_rig
    from bench.robot import urdf_file

    def free_pair() -> int:
        while True:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a:
                a.bind(("127.0.0.1", 0))
                port = a.getsockname()[1]
                try:
                    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
                        b.bind(("127.0.0.1", port + 1))
                        return port
                except OSError:
                    continue

    spec = load_robot(ROBOT)
    world = ReplayScene(urdf_file(spec), spec.joint_names())
    port = free_pair()
    (tmp_path / "motive").mkdir()
    mocap = MocapRecorder(auto_rig((0.0, 1.2, -0.3, 0.3), top=0.2), spec, world,
                          tmp_path / "motive", natnet=f"127.0.0.1:{port}")
    stop = threading.Event()

    def motive():
        t0, k = time.monotonic(), 0
        while not stop.is_set():
            mocap.natnet.server.poll()
            if time.monotonic() - t0 >= k / 120:
                mocap.capture(k / 120)
                k += 1
            time.sleep(0.001)

    thread = threading.Thread(target=motive, daemon=True)
    thread.start()
    try:
        with FarBus() as far:
            p = tap(far.path, tmp_path / "run", "--natnet", f"127.0.0.1:{port}")
            wait_port(p)
            time.sleep(2.0)
            p.send_signal(signal.SIGINT)
            out, err = p.communicate(timeout=60)
            assert p.returncode == 0, err
    finally:
        stop.set()
        thread.join(5)
        mocap.close()
        world.close()
    run = tmp_path / "run"
    s = json.loads((run / "summary.json").read_text())
    got = read_motive_csv(run / "mocap.csv")
    assert s["mocap"]["frames"] == len(got.frames) > 10 and s["mocap"]["lost"] == 0
    assert "natnet_connected" in [e["kind"] for e in events(run)]
    # the tap's clock: the rows lie within the run, each at its Motive timestamp (frame
    # k is stamped k / 120 s) plus one offset that only falls, by the arrival jitter (a
    # loaded machine's sender that fell behind and caught up makes it fall for a while)
    assert 0 <= got.times[0] and got.times[-1] <= s["sim_time_s"]
    offset = got.times - got.frames / 120
    assert np.all(np.diff(offset) <= 2e-6)          # times are written to the microsecond
    assert offset[-1] == pytest.approx(s["mocap"]["clock_offset_s"], abs=1e-5)
    assert s["mocap"]["rate_hz"] == pytest.approx(120, rel=1e-3)
    meta = json.loads((run / "meta.json").read_text())
    assert isinstance(meta["started_unix"], float)
    with FarBus() as far:
        p = tap(far.path, tmp_path / "none", "--natnet", f"127.0.0.1:{free_pair()}")
        out, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "no NatNet server answered" in one_error_line(err)
    s = json.loads((tmp_path / "none" / "summary.json").read_text())
    assert s["exit_code"] == 2 and s["status"] == "completed"
