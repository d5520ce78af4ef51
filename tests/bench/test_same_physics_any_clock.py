"""Same physics at any clock (ArduPilot SITL's same-flight-at-any-speed check): the
reference firmware on flat ground, from the same start, walks the same distance within
5 % under ``wall``, ``scaled:0.5``, ``scaled:2`` and ``lockstep``.

Each run is ``merbench run`` of the firmware's 1 s ease-in and one 2 s gait cycle (it
exits by itself: ``--cycles 1``), open loop at A_p = 0. The runs go one after the
other, so that they do not load each other (a lockstep run, pipelined, keeps both CPUs
busy at real-time priority: beside it the paced runs fell behind and walked 5-13 % less).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

# 3 + 6 + 1.5 s of paced runs, plus start-up: about 20 s; a paced run that shares the
# CPUs with another test falls behind real time and walks another walk
pytestmark = [pytest.mark.slow,
              pytest.mark.alone(reason="wall-clock runs compared with a lockstep run")]


def _run(out, clock):
    return subprocess.Popen(
        [sys.executable, "-m", "bench.cli", "run", "--clock", clock, "--terrain", "flat",
         "--start", "1.0,0,0", "--mode", "open", "--firmware-args", "--ap 0 --cycles 1",
         "--distance", "0", "--duration", "30", "--no-mocap", "--no-plots", "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_the_walk_is_the_same_under_every_clock(tmp_path):
    done = {}
    for clock in ("lockstep", "wall", "scaled:0.5", "scaled:2"):
        p = _run(tmp_path / clock, clock)
        log, _ = p.communicate(timeout=120)
        assert p.returncode == 0, f"{clock}: {log[-1500:]}"
        done[clock] = json.loads((tmp_path / clock / "summary.json").read_text())
    for s in done.values():
        assert s["stop_reason"] == "firmware exited"
    ref = done["lockstep"]["distance_m"]
    assert ref > 0.25                                   # a real walk: most of a stride
    for clock, s in done.items():
        assert s["distance_m"] == pytest.approx(ref, rel=0.05), {c: d["distance_m"] for c, d in done.items()}
    # the scaled runs took 1/K of the wall time of the same sim time
    rate = {c: s["sim_time_s"] / s["wall_time_s"] for c, s in done.items()}
    assert rate["scaled:0.5"] < rate["wall"] < rate["scaled:2"]
