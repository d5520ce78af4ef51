"""The reference firmware never leaves a servo driving with no control loop: it arms every
servo's Bus Watchdog (e-manual, Bus Watchdog(98): unit 20 ms; on expiry the servo stops,
its Profile Acceleration and Velocity applied as 0, and the register reads -1).

A lockstep run's firmware is killed (SIGKILL) mid-gait; the world runs on after the
crash, and every servo's watchdog expires within ``faults.bus_watchdog_s`` (0.5 s, the
default) of the last packet the firmware sent, after which it holds still.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
import pandas as pd
import pytest

from bench.run import Run, RunConfig
from firmware.mer_gait.config import load_config

pytestmark = pytest.mark.slow      # one lockstep run of about 3.5 s of sim time

WATCHDOG_S = load_config().bus_watchdog_s     # the firmware's default (0.5 s)
POLL_S = 0.05                      # the run's device events come at its polls
TICK_S = 0.005                     # the bus checks idle servos' watchdogs this often
BROADCAST = 0xFE


def _events(rd, kind):
    return [e for e in map(json.loads, (rd / "events.jsonl").read_text().splitlines())
            if e["kind"] == kind]


def r_dt(rd) -> float:
    """The run's physics step, s."""
    return 1 / json.loads((rd / "meta.json").read_text())["physics"]["rate"]


def _last_broadcast(rd) -> float:
    """Sim time of the firmware's last broadcast instruction (Sync Write or Read): a packet
    every servo hears, the last it heard."""
    last = None
    with open(rd / "bus_capture.jsonl") as f:
        next(f)
        for line in f:
            p = json.loads(line)
            if p.get("d") == "host" and p["x"].split()[4] == f"{BROADCAST:02x}":
                last = p["t"]
    return last


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    rd = tmp_path_factory.mktemp("watchdog") / "kill"
    cfg = RunConfig(run_dir=rd, terrain="flat", start=(1.0, 0.0, 0.0), progress=False,
                    firmware_mode="open", distance=None, duration=10, clock="lockstep",
                    plots=False, mocap=False, aftermath_s=WATCHDOG_S + 1.0)
    r = Run(cfg)

    def kill_mid_gait(port):
        def go():
            deadline = time.monotonic() + 120
            while (r.firmware is None or r.rig.world.time < 2.5) and time.monotonic() < deadline:
                time.sleep(0.002)
            os.killpg(r.firmware.pid, signal.SIGKILL)
        threading.Thread(target=go, daemon=True).start()

    r.on_ready = kill_mid_gait
    res = r.execute()
    return rd, res.summary


def test_a_killed_firmwares_servos_stop_within_the_watchdog_time(killed):
    rd, s = killed
    assert s["stop_reason"] == "firmware crashed" and s["firmware_exit"] == "killed by SIGKILL"
    ids = [int(i) for i in json.loads((rd / "bus_capture.jsonl").open().readline())["devices"]
           if int(i) != 200]
    # the world ran on after the crash, and every servo was stopped by its watchdog
    (after,) = _events(rd, "aftermath")
    assert sorted(s["watchdog_stopped_at_end"]) == sorted(ids)
    t_last = _last_broadcast(rd)
    expired = {e["id"]: e["t_sim"] for e in _events(rd, "watchdog_expired")}
    assert sorted(expired) == sorted(ids)
    # expired once the watchdog time had passed with no packet (at the bus's next idle
    # tick), heard by the world one physics step later (the pipelined lockstep), logged at
    # its next poll
    dt = r_dt(rd)
    for i, t in expired.items():
        assert t_last + WATCHDOG_S < t <= t_last + WATCHDOG_S + TICK_S + dt + POLL_S + 1e-6, i
    # ... and then each holds still: the goal is where the shaft was (the e-manual's
    # stop), and the shaft stays there with velocity ~0 to the end of the aftermath
    servos = pd.read_csv(rd / "servos.csv")
    joints = [c[:-5] for c in servos.columns if c.endswith("_goal")]
    late = servos[servos["sim_time"] >= t_last + WATCHDOG_S + POLL_S + 0.3]
    assert len(late) > 20
    for j in joints:
        goal, pres = late[f"{j}_goal"].to_numpy(), late[f"{j}_present"].to_numpy()
        assert np.ptp(goal) < 1e-9, j                      # no goal accepted any more
        assert np.ptp(pres) < 0.01, j                      # rad
        assert np.abs(late[f"{j}_velocity"].to_numpy()[-10:]).max() < 0.05, j


def test_before_the_kill_the_servos_followed_the_gait(killed):
    # the watchdog did not fire while the firmware ran: no expiry before its last packet
    rd, _ = killed
    t_last = _last_broadcast(rd)
    assert t_last > 2.4                      # it was killed mid-gait
    assert all(e["t_sim"] > t_last for e in _events(rd, "watchdog_expired"))
