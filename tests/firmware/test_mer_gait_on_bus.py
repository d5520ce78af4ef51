"""The firmware as a separate process against the real bus emulator on a pty.

The bus (``firmware_bridge.bus.Bus`` + ``BusEngine`` + the default robot's devices,
wire timing) runs in a thread of the test; the firmware is ``python -m
firmware.mer_gait`` in a child process, exactly as a lab would start it. Servos with no
physics hold their goals as present positions; the hub reports what the test tells it.
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from firmware_bridge.bus import Bus
from firmware_bridge.bus_spec import BusSpec
from firmware_bridge.devices import ContactHubDevice, ServoDevice, build_devices
from firmware_bridge.engine import BusEngine
from firmware_bridge.servo_io import ContactState
from firmware_bridge.transports.pty import PtyTransport

pytestmark = pytest.mark.slow  # the firmware in real time against a pty bus

REPO = Path(__file__).resolve().parents[2]
BODY = [*range(1, 6), *range(21, 26)]
LEGS = [*range(41, 53), *range(61, 73)]
LIFTS = list(range(61, 73))  # lift_i_L = 61 + 2i (hub bit 2i), lift_i_R = 62 + 2i
FAST = "[servo]\nease_s = 0.2\n[gait]\nperiod_s = 0.5\n"


class BenchBus:
    """The default robot's bus served on a pty from a thread."""

    def __init__(self, missing: int | None = None):
        devs = [{"id": i, "model": "XL430-W250-T"} for i in BODY]
        devs += [{"id": i, "model": "XC330-M288-T"} for i in LEGS]
        devs += [{"id": 200, "model": "MERBENCH-CONTACT-HUB", "feet": 12}]
        devs = [d for d in devs if d["id"] != missing]
        spec = BusSpec.from_dict({"baud": 1_000_000, "eeprom": {"Return Delay Time": 0},
                                  "device": devs})
        self.devices = build_devices(spec)
        self.by_id = {d.id: d for d in self.devices}
        self.transport = PtyTransport()
        self.bus = Bus(self.transport, BusEngine(self.devices, time.monotonic), timing="wire")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self.bus.serve_forever, args=(self._stop,),
                                        kwargs={"idle": 0.002}, daemon=True)

    @property
    def hub(self) -> ContactHubDevice:
        return self.by_id[200]

    def servo(self, i: int) -> ServoDevice:
        return self.by_id[i]

    def reg(self, i: int, name: str) -> int:
        return self.by_id[i].table.get(name)

    def __enter__(self) -> "BenchBus":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5)
        self.bus.close()


def firmware(port: str, *args: str, config: Path | None = None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "firmware.mer_gait", "--port", port, *args]
    if config is not None:
        cmd += ["--config", str(config)]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def period_lines(stdout: str) -> list[dict[str, float]]:
    out = []
    for line in stdout.splitlines():
        if line.startswith("period "):
            fields = dict(f.split("=") for f in line.split()[2:])
            out.append({k: float(v) for k, v in fields.items()})
    return out


@pytest.fixture
def fast_config(tmp_path) -> Path:
    f = tmp_path / "fast.toml"
    f.write_text(FAST)
    return f


def test_two_periods_then_torque_off_and_exit_0(fast_config):
    with BenchBus() as bench:
        # Feet are "down" exactly while the firmware commands the lift joint down.
        def commanded_stance() -> ContactState:
            mask = 0
            for bit, i in enumerate(LIFTS):
                if abs(bench.reg(i, "Goal Position") - 2048) < 10:
                    mask |= 1 << bit
            return ContactState(mask=mask)

        bench.hub.state_source = commanded_stance
        p = firmware(bench.transport.slave_path, "--cycles", "2", "--mode", "open",
                     "--ap", "pi/9", config=fast_config)
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
        for i in BODY + LEGS:
            assert bench.reg(i, "Torque Enable") == 0, f"servo {i} still has torque on"
            assert bench.reg(i, "Operating Mode") == 3
            assert bench.reg(i, "Profile Velocity") == round(8.0 / (0.229 * 2 * math.pi / 60))
        for i in LIFTS:  # start-up writes the lift servos' position gains (default config)
            assert (bench.reg(i, "Position P Gain"), bench.reg(i, "Position I Gain"),
                    bench.reg(i, "Position D Gain")) == (500, 0, 500)
        for i in BODY + [i for i in LEGS if i not in LIFTS]:  # the others keep theirs
            assert bench.reg(i, "Position P Gain") == (640 if i in BODY else 1100)
    periods = period_lines(out)
    assert len(periods) == 2
    # 50 tick slots a period at 100 Hz; a loaded machine makes the firmware skip some
    # (it says how many), so the check is on the count, not on the machine's speed
    skipped = int(re.search(r"skipped (\d+),", out).group(1))
    assert all(1 <= rec["ticks"] <= 50 for rec in periods)
    assert 100 <= sum(rec["ticks"] for rec in periods) + skipped
    for rec in periods:
        # lift goal down for the stance (d = 0.5) plus the default touchdown lead (0.55 rad)
        assert rec["d_hat"] == pytest.approx(0.5 + 0.55 / (2 * math.pi), abs=0.04)
        assert rec["A_p"] == pytest.approx(math.pi / 9, abs=1e-4)  # open loop: unchanged
    assert "Hz achieved (requested 100 Hz)" in out


def test_siso_sets_a_p_from_the_measured_duty_factor(fast_config):
    with BenchBus() as bench:
        # Four feet always down, eight never: d_hat = 1/3, so A_p = 3.2 (0.5 - 1/3).
        bench.hub.state_source = lambda: ContactState(mask=0b0000_0100_1001_0001)
        # (plain Sync Read here; the other tests use the default Fast Sync Read)
        p = firmware(bench.transport.slave_path, "--cycles", "2", "--mode", "siso",
                     "--no-fast-sync-read", config=fast_config)
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
    for rec in period_lines(out):
        assert rec["d_hat"] == pytest.approx(1 / 3, abs=1e-4)
        assert rec["A_p"] == pytest.approx(3.2 * (0.5 - 1 / 3), abs=1e-3)


def test_sigterm_stops_cleanly_and_mavlink_reports(fast_config):
    from pymavlink import mavutil

    rx = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="common")
    port = rx.port.getsockname()[1]
    try:
        with BenchBus() as bench:
            p = firmware(bench.transport.slave_path, "--mode", "siso", "--mavlink",
                         f"udpout:127.0.0.1:{port}", config=fast_config)
            got: dict[str, list[float]] = {"d_hat": [], "A_p": []}
            heartbeats = 0
            deadline = time.monotonic() + 30
            while len(got["A_p"]) < 2 and time.monotonic() < deadline:
                m = rx.recv_match(type=["HEARTBEAT", "NAMED_VALUE_FLOAT"], blocking=True,
                                  timeout=1)
                if m is None:
                    continue
                if m.get_type() == "HEARTBEAT":
                    heartbeats += 1
                else:
                    got[m.name].append(m.value)
            p.send_signal(signal.SIGTERM)
            out, err = p.communicate(timeout=30)
            assert p.returncode == 0, err
            assert all(bench.reg(i, "Torque Enable") == 0 for i in BODY + LEGS)
    finally:
        rx.close()
    assert heartbeats >= 1
    # No contacts (hub without a source): d_hat = 0, A_p = 3.2 * 0.5 clamped to pi/4.
    assert got["d_hat"][:2] == [0.0, 0.0]
    assert got["A_p"][:2] == pytest.approx([math.pi / 4] * 2, abs=1e-6)
    assert len(period_lines(out)) >= 2


def test_a_missing_servo_is_one_line_naming_it():
    with BenchBus(missing=23) as bench:
        p = firmware(bench.transport.slave_path, "--cycles", "1")
        out, err = p.communicate(timeout=60)
        # Nothing was switched on before the error.
        assert all(bench.reg(i, "Torque Enable") == 0 for i in BODY + LEGS if i != 23)
    assert p.returncode == 4
    assert err.strip() == f"mer_gait: error: servo ID 23 (pitch_2) did not answer ping on " \
                          f"{bench.transport.slave_path}"


def test_a_port_that_cannot_be_opened_is_one_line(tmp_path):
    p = firmware(str(tmp_path / "ttyNONE"), "--cycles", "1")
    out, err = p.communicate(timeout=30)
    assert p.returncode == 3
    assert err.count("\n") == 1 and err.startswith("mer_gait: error: cannot open port")


# -- exit codes (docs/firmware.md): 5 for a bus failure, 2 for bad input -----------------
def wait_ready(p: subprocess.Popen, timeout: float = 30.0) -> str:
    """The firmware's first stdout line, once it says it is ready (torque is on)."""
    line = p.stdout.readline()
    assert "ready on" in line, (line, p.stderr.read() if p.poll() is not None else "")
    return line


def test_a_servo_reporting_a_hardware_error_stops_start_up_with_5():
    from firmware_bridge.servo_io import HardwareError, ServoState

    with BenchBus() as bench:
        bench.servo(43).state_source = lambda: ServoState(
            present_position=math.pi, hardware_error=HardwareError.OVERLOAD)
        p = firmware(bench.transport.slave_path, "--cycles", "1")
        out, err = p.communicate(timeout=60)
        # it refused before switching anything on
        assert all(bench.reg(i, "Torque Enable") == 0 for i in BODY + LEGS)
    assert p.returncode == 5
    assert err.strip() == ("mer_gait: error: servo ID 43 (shoulder_1_L) reports Hardware "
                           "Error Status 0x20; reboot it before running")


def test_50_failed_ticks_in_a_row_end_the_run_with_5(fast_config):
    # slow-ish (a few s): 50 ticks that each wait out the SDK's read timeout
    with BenchBus() as bench:
        p = firmware(bench.transport.slave_path, "--mode", "open", config=fast_config)
        wait_ready(p)
        bench.hub.table.set("Status Return Level", 0)     # the hub now answers pings only
        out, err = p.communicate(timeout=60)
        assert all(bench.reg(i, "Torque Enable") == 0 for i in BODY + LEGS)   # still off
    assert p.returncode == 5
    assert err.strip() == (f"mer_gait: error: 50 control ticks in a row failed on "
                           f"{bench.transport.slave_path} (is the robot powered and connected?)")


def test_an_unconfirmed_torque_off_exits_5_naming_the_servo(fast_config):
    with BenchBus() as bench:
        p = firmware(bench.transport.slave_path, "--mode", "open", "--cycles", "1",
                     config=fast_config)
        wait_ready(p)
        # servo 23 stops sending status to writes (reads still answered): the gait goes on
        # (Sync Write needs no status) but its torque-off write is never confirmed
        bench.servo(23).table.set("Status Return Level", 1)
        out, err = p.communicate(timeout=60)
        assert bench.reg(23, "Torque Enable") == 0           # it was written, just not confirmed
    assert p.returncode == 5
    assert err.strip() == "mer_gait: error: torque off not confirmed by servo ID 23 (pitch_2) " \
                          "and 0 more"
    assert "1 periods" in out


@pytest.mark.parametrize("args, message", [
    (["--cycles", "0"], "--cycles: must be at least 1, got 0"),
    (["--rate", "0"], "bus.rate_hz"),
    (["--mode", "mimo"], "invalid choice: 'mimo'"),
])
def test_bad_input_exits_2_in_one_line(args, message, tmp_path, capsys):
    from firmware.mer_gait.__main__ import main

    try:
        code = main(["--port", str(tmp_path / "ttyNONE"), *args])
    except SystemExit as e:                                # argparse's own errors
        code = e.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert message in err[-1] and "mer_gait: error: " in err[-1]


def test_a_bad_config_file_exits_2_naming_the_field(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[gait]\nperiod_s = -1\n")
    p = firmware(str(tmp_path / "ttyNONE"), "--cycles", "1", config=bad)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 2
    assert err.count("\n") == 1 and "gait.period_s" in err
