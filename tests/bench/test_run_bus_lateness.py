"""The bus's reply lateness in a run's summary, and a late reply as an event: through
the bus process with the official SDK as the firmware, and with a clock that stalls
while a reply is due (the bus served in the world's process)."""

import json
import shlex
import sys
import time

import pytest

from bench.cli import main
from bench.run import CLOCKS, Run, RunConfig, WallClock

pytestmark = pytest.mark.slow  # runs of the bus process and the world, each with its start-up

SDK_FIRMWARE = """
import sys
from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler
port = PortHandler(sys.argv[1]); port.baudrate = 1_000_000; assert port.openPort()
ph = PacketHandler(2.0)
ok = sum(ph.read4ByteTxRx(port, 1, 132)[1] == COMM_SUCCESS for _ in range(20))
sys.exit(0 if ok == 20 else 4)
"""


def test_the_summary_gives_the_bus_reply_lateness(tmp_path, capsys):
    out = tmp_path / "run"
    fw = f"{shlex.quote(sys.executable)} -c {shlex.quote(SDK_FIRMWARE)} {{port}}"
    code = main(["run", "--out", str(out), "--terrain", "flat", "--start", "1,0,0", "--quiet",
                 "--no-mocap", "--no-plots", "--distance", "0", "--firmware", fw])
    s = json.loads((out / "summary.json").read_text())
    assert code == 0 and s["firmware_exit_code"] == 0
    r = s["bus"]["reply_lateness_ms"]
    assert r["count"] == 20 == s["bus"]["replies"]
    assert 0 <= r["p50"] <= r["p99"] <= r["max"] and r["sdk_timeout_ms"] == 34.0
    assert r["over_sdk_timeout"] == sum(
        1 for line in (out / "events.jsonl").read_text().splitlines()
        if json.loads(line)["kind"] == "late_reply")
    assert "past the SDK's 34 ms timeout" in capsys.readouterr().out


class StallingClock(WallClock):
    """The wall clock, serving the bus in the world's process, that stalls 60 ms once
    while a wire-timed reply is due: the reply goes out past the SDK's timeout."""

    name = "stalling"

    def __init__(self):
        super().__init__(bus_in_world=True)
        self.stalled = False

    def next_step(self):
        tick = super().next_step()
        if not self.stalled and self.bus.next_wakeup() is not None:
            self.stalled = True
            time.sleep(0.060)
        return tick


def test_a_reply_later_than_the_sdk_timeout_is_an_event(tmp_path, monkeypatch):
    monkeypatch.setitem(CLOCKS, "stalling", lambda arg, realtime=True: StallingClock())
    fw = f"{shlex.quote(sys.executable)} -c {shlex.quote(SDK_FIRMWARE)} {{port}}"
    cfg = RunConfig(run_dir=tmp_path / "r", terrain="flat", start=(1.0, 0.0, 0.0), progress=False,
                    firmware=fw, duration=20, distance=None, mocap=False, plots=False, clock="stalling",
                    rt_priority=0)
    res = Run(cfg).execute()
    s = res.summary
    # the SDK timed out on the stalled read (the firmware exits 4), which the bus now says
    assert s["firmware_exit_code"] == 4
    r = s["bus"]["reply_lateness_ms"]
    assert r["over_sdk_timeout"] >= 1 and r["max"] >= 55.0    # (a loaded machine adds more)
    late = [json.loads(line) for line in (res.run_dir / "events.jsonl").read_text().splitlines()
            if json.loads(line)["kind"] == "late_reply"]
    assert len(late) == min(r["over_sdk_timeout"], 20)
    assert max(e["late_ms"] for e in late) >= 55.0 and late[0]["count"] == 1
    assert all(0 < e["t_sim"] <= s["sim_time_s"] for e in late)
