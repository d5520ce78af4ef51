"""``merbench run`` and ``serve`` under the lockstep clock, through the command line: the
faults (a firmware that hangs without blocking, one that dies mid-run, one that cannot
take the shim) and a hand-run firmware joining a serve with ``merbench attach``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

MERBENCH = [sys.executable, "-m", "bench.cli"]
PING_1 = "FFFFFD0001030001194E"                      # e-manual: PING to ID 1


def merbench(*args, timeout=120):
    return subprocess.run([*MERBENCH, *args], capture_output=True, text=True, timeout=timeout)


def summary(run_dir):
    return json.loads((run_dir / "summary.json").read_text())


def kinds(run_dir):
    return [json.loads(line)["kind"] for line in (run_dir / "events.jsonl").read_text().splitlines()]


def script(tmp_path, name, body):
    p = tmp_path / name
    p.write_text(textwrap.dedent(body))
    return f"{sys.executable} {p} {{port}}"


@pytest.mark.slow  # a run, and its watchdog's 1 s of wall time
def test_a_firmware_spinning_without_blocking_is_stopped_by_the_watchdog(tmp_path):
    fw = script(tmp_path, "spin.py", f"""
        import sys, time, serial
        s = serial.Serial(sys.argv[1], 1000000, timeout=0.05)
        s.write(bytes.fromhex("{PING_1}")); s.read(14)
        time.sleep(0.2)
        while True:        # no clock read, no wait: virtual time cannot move
            pass
    """)
    out = tmp_path / "run"
    r = merbench("run", "--clock", "lockstep", "--terrain", "flat", "--no-mocap", "--watchdog",
                 "1", "--firmware", fw, "--out", str(out), "--quiet", "--no-plots")
    assert r.returncode == 3, r.stderr                 # a firmware failure
    s = summary(out)
    assert s["stop_reason"] == "firmware hung" and s["status"] != "running"
    ev = kinds(out)
    assert "firmware_hung" in ev and ev.index("firmware_hung") < ev.index("firmware_stop")
    # it hung 0.2 s in, by its own virtual clock, and the world stopped there
    assert 0.2 <= s["sim_time_s"] < 0.3
    assert len((out / "truth.csv").read_text().splitlines()) > 20


def test_a_firmware_dying_mid_run_leaves_a_complete_run_directory(tmp_path):
    fw = script(tmp_path, "die.py", f"""
        import os, signal, sys, time, serial
        s = serial.Serial(sys.argv[1], 1000000, timeout=0.05)
        for i in range(50):
            s.write(bytes.fromhex("{PING_1}")); s.read(14)
            time.sleep(0.01)
        print("50 pings answered; dying", flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    out = tmp_path / "run"
    r = merbench("run", "--clock", "lockstep", "--terrain", "flat", "--no-mocap",
                 "--firmware", fw, "--out", str(out), "--quiet")
    assert r.returncode == 3, r.stderr
    s = summary(out)
    assert s["stop_reason"] == "firmware crashed" and s["firmware_exit"] == "killed by SIGKILL"
    # 50 pings 10 ms apart: it died 0.5 s in, seen at the next 50 ms poll
    assert 0.5 <= s["sim_time_s"] <= 0.6
    for name in ("meta.json", "truth.csv", "servos.csv", "contacts.csv", "bus_capture.jsonl",
                 "events.jsonl", "firmware.log", "trajectory.png"):
        assert (out / name).stat().st_size > 0, name
    assert "dying" in (out / "firmware.log").read_text()
    hosts = [json.loads(line) for line in (out / "bus_capture.jsonl").read_text().splitlines()[1:]]
    assert sum(e["d"] == "host" for e in hosts) == 50


def test_a_static_firmware_is_refused_in_one_line_before_the_run(tmp_path):
    src = tmp_path / "fw.c"
    src.write_text("int main(void) { return 0; }\n")
    subprocess.run(["cc", "-static", "-o", str(tmp_path / "fw"), str(src)], check=True)
    out = tmp_path / "run"
    r = merbench("run", "--clock", "lockstep", "--firmware", f"{tmp_path / 'fw'} {{port}}",
                 "--out", str(out))
    assert r.returncode == 2
    lines = [x for x in r.stderr.splitlines() if x.startswith("merbench:")]
    assert len(lines) == 1 and "statically linked" in lines[0] and "--clock wall" in lines[0]
    assert "Traceback" not in r.stderr
    assert not out.exists()


def test_cpu_scale_needs_lockstep(tmp_path):
    r = merbench("run", "--clock", "wall", "--cpu-scale", "2", "--out", str(tmp_path / "r"))
    assert r.returncode == 2 and "--cpu-scale needs --clock lockstep" in r.stderr


def test_a_hand_run_firmware_attaches_to_a_lockstep_serve(tmp_path):
    out = tmp_path / "serve"
    serve = subprocess.Popen([*MERBENCH, "serve", "--clock", "lockstep", "--terrain", "flat",
                              "--no-mocap", "--no-plots", "--out", str(out), "--quiet"],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        attach_file = out / "attach.json"
        end = time.monotonic() + 60
        while not attach_file.exists():
            assert serve.poll() is None and time.monotonic() < end, serve.stdout.read()
            time.sleep(0.1)
        client = tmp_path / "client.py"
        client.write_text(textwrap.dedent(f"""
            import sys, time, serial
            s = serial.Serial(sys.argv[1], 1000000, timeout=0.05)
            for i in range(5):
                t0 = time.monotonic_ns()
                s.write(bytes.fromhex("{PING_1}"))
                got = s.read(14)
                print(len(got), time.monotonic_ns() - t0, flush=True)
                time.sleep(0.1)
        """))
        r = merbench("attach", "--to", str(attach_file), "--", sys.executable, str(client),
                     "{port}")
        assert r.returncode == 0, r.stderr
        rows = [list(map(int, line.split())) for line in r.stdout.splitlines()]
        assert len(rows) == 5
        for got, rtt in rows:
            # 24 bytes of wire at 1 Mbit/s, plus pyserial's few 5 us unblocked calls
            assert got == 14 and 240_000 <= rtt <= 340_000
    finally:
        serve.send_signal(signal.SIGINT)
        log, _ = serve.communicate(timeout=60)
    assert serve.returncode == 0, log
    assert "merbench attach" in log
    assert not (out / "attach.json").exists()           # removed when the serve ended
    hosts = [json.loads(line) for line in (out / "bus_capture.jsonl").read_text().splitlines()[1:]]
    pings = [e["t"] for e in hosts if e["d"] == "host"]
    assert len(pings) == 5
    # the client's 100 ms sleeps, in the capture's virtual time
    assert all(0.1 <= b - a <= 0.1005 for a, b in zip(pings, pings[1:]))
