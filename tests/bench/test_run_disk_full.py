"""A disk that fills up mid-run: the run ends with a ``disk_full`` event and a final
summary that says so (bench failure, exit 1), and what was written before is readable.
Two ways to fill it: a small tmpfs (when this process may mount one, as root) and a
file-size limit (RLIMIT_FSIZE: writes past it fail with EFBIG), which needs nothing."""

from __future__ import annotations

import json
import resource
import subprocess
import sys

import pytest

from bench.run.recorders.base import read_table
from firmware_bridge.capture import CaptureReader

LIMIT = 1 << 20                     # bytes: a few seconds of a run's logs


def run(out, **kw):
    return subprocess.run([sys.executable, "-m", "bench.cli", "run", "--clock", "lockstep",
                           "--terrain", "flat", "--duration", "60", "--distance", "0",
                           "--quiet", "--out", str(out)],
                          capture_output=True, text=True, timeout=600, **kw)


def check(out, r):
    assert r.returncode == 1, r.stderr                 # a bench failure
    assert "Traceback" not in r.stderr, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["stop_reason"] == "disk full", s
    assert s["outcome"] == "bench failure" and "disk" in s["outcome_why"]
    assert 0 < s["sim_time_s"] < 60
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    full = [e for e in events if e["kind"] == "disk_full"]
    assert len(full) == 1 and full[0]["message"], events
    # what was written before the disk filled is readable, up to about when it did
    for name in ("truth.csv", "servos.csv", "contacts.csv"):
        _, rows = read_table(out / name, ["sim_time"])
        assert len(rows) > 0 and rows[-1, 0] <= s["sim_time_s"] + 1e-6, name
    assert sum(1 for _ in CaptureReader(out / "bus_capture.jsonl")) > 0
    assert json.loads((out / "meta.json").read_text())["kind"] == "run"
    assert not (out / ".reserve").exists()


@pytest.mark.slow  # a lockstep run with mocap until 1 MiB of logs: a few s of sim time
def test_a_file_size_limit_ends_the_run_with_a_clear_event(tmp_path):
    out = tmp_path / "run"
    r = run(out, preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT)))
    check(out, r)


@pytest.fixture
def small_disk(tmp_path):
    mnt = tmp_path / "disk"
    mnt.mkdir()
    m = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={2 * LIMIT}", "tmpfs", str(mnt)],
                       capture_output=True, text=True)
    if m.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {m.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


@pytest.mark.slow  # the same run, until a 2 MiB tmpfs fills
def test_a_full_disk_ends_the_run_with_a_clear_event(small_disk):
    out = small_disk / "run"
    check(out, run(out))
