"""merbench serve's gait figures cover the firmware's gait, not the time the world ran
before the firmware came and after it left (real time: about 10 s)."""

import json
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.slow  # a real-time serve with a firmware: about 10 s


def test_serve_measures_the_gait_of_a_firmware_started_by_hand(tmp_path):
    link, out = tmp_path / "ttyMER0", tmp_path / "serve"
    p = subprocess.Popen([sys.executable, "-m", "bench.cli", "serve", "--terrain", "flat",
                          "--start", "1.0,0,0", "--link", str(link), "--out", str(out),
                          "--quiet", "--no-mocap", "--no-plots"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line, deadline = "", time.monotonic() + 30
        while "bench port" not in line:
            assert time.monotonic() < deadline and p.poll() is None
            line = p.stdout.readline()
        time.sleep(0.5)                             # the world runs with no firmware
        fw = subprocess.run([sys.executable, "-m", "firmware.mer_gait", "--port", str(link),
                             "--mode", "open", "--ap", "0", "--cycles", "2"],
                            capture_output=True, text=True, timeout=60)
        assert fw.returncode == 0, fw.stdout + fw.stderr
        time.sleep(1.5)                             # ... and after it left
    finally:
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=30)
    assert p.returncode == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["stop_reason"] == "interrupted"
    # the reference firmware's default period of 2 s: 2 whole cycles, ending before the
    # world stopped (1.5 s after the firmware left). The firmware keeps wall time and the
    # world sim time, so on a loaded machine (time given up by resyncs) the period in sim
    # time comes out a few per cent short; the window's own error was 4 x.
    assert s["gait_period_s"] == pytest.approx(2.0, rel=0.1)
    assert s["cycles"] == pytest.approx(2.0, abs=0.05)
    w0, w1 = s["gait_window_s"]
    assert w0 > 0.5 and s["sim_time_s"] - w1 > 1.0
    assert s["bl_per_cycle"] > 0.15
