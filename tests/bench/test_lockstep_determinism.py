"""Lockstep runs of the reference firmware are repeatable: the same seed and options give
byte-identical truth.csv, servos.csv, contacts.csv and bus capture, on flat ground and on
rg032, with and without the MAVLink mocap stream.

Every run is a real ``merbench run --clock lockstep`` (world, in-world bus, the firmware
under the preloaded shim) of 1.2 s of sim time: the firmware's start-up pings and reads,
its 1 s ease-in and the first gait ticks at 100 Hz, then its SIGTERM shutdown (torque off
confirmed over the bus). The eight runs go at once, as separate processes competing for
the CPUs, which is the point: under lockstep the machine's load changes nothing.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # eight 1.2 s runs at once: about 25 s on 2 shared cores

COMPARED = ("truth.csv", "servos.csv", "contacts.csv", "bus_capture.jsonl")
CONDITIONS = [("flat", False), ("flat", True), ("rg032", False), ("rg032", True)]


def _argv(out, terrain, mavlink, port):
    argv = [sys.executable, "-m", "bench.cli", "run", "--clock", "lockstep", "--terrain",
            terrain, "--seed", "3", "--duration", "1.2", "--out", str(out), "--quiet",
            "--no-plots"]   # nothing compared; eight at once took minutes to draw under load
    if mavlink:
        argv += ["--mavlink", f"udpout:127.0.0.1:{port}"]
    return argv


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("lockstep")
    procs = {}
    for i, (terrain, mavlink) in enumerate(CONDITIONS):
        for copy in "ab":
            out = root / f"{terrain}-{'mav' if mavlink else 'nomav'}-{copy}"
            port = 14700 + 2 * i + (copy == "b")
            procs[out] = subprocess.Popen(_argv(out, terrain, mavlink, port),
                                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                          text=True)
    for out, p in procs.items():
        log, _ = p.communicate(timeout=600)
        assert p.returncode == 0, f"{out.name}: exit {p.returncode}\n{log[-2000:]}"
    return root


@pytest.mark.parametrize("terrain,mavlink", CONDITIONS)
def test_two_lockstep_runs_write_identical_logs(runs, terrain, mavlink):
    a = runs / f"{terrain}-{'mav' if mavlink else 'nomav'}-a"
    b = runs / f"{terrain}-{'mav' if mavlink else 'nomav'}-b"
    for name in COMPARED:   # the capture whole: the SIGTERM shutdown lands alike too
        assert (a / name).read_bytes() == (b / name).read_bytes(), f"{name} differs"
    s = json.loads((a / "summary.json").read_text())
    # a real run: the whole firmware life on the bus, the world stepped, no overruns
    assert s["stop_reason"] == "duration" and s["firmware_exit_code"] == 0
    assert s["physics_steps"] >= 600 and s["overruns"] == 0
    assert s["bus"]["requests"] > 200 and s["bus"]["errors"] == 0
    truth = (a / "truth.csv").read_text().splitlines()
    assert len(truth) > 120 and truth[1].split(",")[1] == ""   # no wall time in the log
    header = json.loads((a / "bus_capture.jsonl").read_text().splitlines()[0])
    assert "started_wall" not in header and header["started"] == 0.0
    # the firmware's own report: its control rate, by its virtual clock, is the requested
    # one (the 5 us charged per unblocked clock read or poll changes neither it nor the
    # SDK's timeouts: no bus error)
    m = re.search(r"= ([\d.]+) Hz achieved \(requested ([\d.]+) Hz\), late (\d+), skipped (\d+)",
                  (a / "firmware.log").read_text())
    assert m and float(m[1]) == pytest.approx(float(m[2]), rel=1e-3) and m[3] == m[4] == "0"
    if mavlink:
        assert s["mocap"]["mavlink_sent"] > 0
        assert (a / "mavlink.tlog").stat().st_size > 0
