"""``merbench run`` killed with SIGKILL at seeded random moments of a run (start-up, the
loop, the firmware's shutdown, the teardown). After each kill:

- the run directory, if it exists yet, is readable, and its summary says the run did
  not finish (or is the final one: the kill came after the run had ended);
- no process of the run is left (found by a tag in their environment);
- no pty link, lock file or shared-memory file of the run is left (those it held open
  or mapped just before the kill, read from ``/proc``).

Moments are uniform over the wall time of one unkilled run measured first. The default
suite kills ``KILLS`` times; ``MERBENCH_SIGKILL_RUNS=20`` gives the full count.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
import uuid

import pytest

from bench.run.recorders.base import read_table
from firmware_bridge.capture import CaptureReader

KILLS = int(os.environ.get("MERBENCH_SIGKILL_RUNS", "5"))
TAG = "MERBENCH_SIGKILL_TAG"


def command(out, link):
    return [sys.executable, "-m", "bench.cli", "run", "--clock", "lockstep", "--terrain",
            "flat", "--duration", "1.5", "--distance", "0", "--quiet", "--no-plots",
            "--link", str(link),
            "--out", str(out)]


def tagged(tag: str) -> list[int]:
    """Live (not zombie) processes whose environment carries ``tag``."""
    found = []
    needle = f"{TAG}={tag}".encode()
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/environ", "rb") as f:
                if needle in f.read().split(b"\0"):
                    found.append(int(d))
        except OSError:
            pass
    return found


def held_files(pids: list[int]) -> set[str]:
    """Files under /dev/shm and /tmp that ``pids`` map or hold open."""
    out = set()
    for p in pids:
        try:
            with open(f"/proc/{p}/maps") as f:
                out.update(line.split(None, 5)[5].strip() for line in f
                           if "/dev/shm/" in line)
            for fd in os.listdir(f"/proc/{p}/fd"):
                try:
                    out.add(os.readlink(f"/proc/{p}/fd/{fd}"))
                except OSError:
                    pass
        except (OSError, IndexError):
            pass
    return {f.removesuffix(" (deleted)") for f in out if f.startswith("/dev/shm/")}


def check_readable(out) -> str:
    """Assert the run directory is readable; return its summary's status."""
    summary = json.loads((out / "summary.json").read_text())
    finished = summary["status"] != "running"
    if finished:               # only a final summary says so: the kill came after the end
        assert summary["interrupted"] is False and "outcome" in summary, summary
    else:
        assert summary["interrupted"] is True
    if (out / "meta.json").exists():
        assert json.loads((out / "meta.json").read_text())["kind"] == "run"
    for line in (out / "events.jsonl").read_text().splitlines():
        assert "kind" in json.loads(line)
    for name, column in (("truth.csv", "sim_time"), ("servos.csv", "sim_time"),
                         ("contacts.csv", "sim_time")):
        if (out / name).exists() and (out / name).stat().st_size:
            read_table(out / name, [column])
    cap = out / "bus_capture.jsonl"
    if cap.exists() and cap.stat().st_size:
        sum(1 for _ in CaptureReader(cap))
    return summary["status"]


def start(out, link, tag):
    return subprocess.Popen(command(out, link), env={**os.environ, TAG: tag},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def wait_for(what, proc, until=None, held=None, tag=""):
    """Wait until ``what()`` or the process ends (or ``until``, monotonic s), noting
    the shared-memory files the run holds meanwhile."""
    while proc.poll() is None and not what() and (until is None or time.monotonic() < until):
        if held is not None:
            held |= held_files(tagged(tag))
        time.sleep(0.02)


@pytest.mark.slow  # an unkilled lockstep run, then runs killed at random moments
def test_sigkill_at_random_moments_leaves_a_readable_run_and_nothing_else(tmp_path):
    # One unkilled run: how long its start-up (until the run directory appears) and the
    # rest take here, now. A kill moment u, uniform over the whole, lands in the
    # start-up (u after the start) or, counted from the directory's appearance, in the
    # run, so a slow start-up on a loaded machine does not push every kill past the end.
    out = tmp_path / "whole"
    t0 = time.monotonic()
    proc = start(out, tmp_path / "ttyWHOLE", uuid.uuid4().hex)
    wait_for(lambda: out.exists(), proc)
    t_dir = time.monotonic() - t0
    assert proc.wait(timeout=300) == 0
    t_end = time.monotonic() - t0
    assert check_readable(out) == "completed"
    rng = random.Random(20)
    moments = [rng.uniform(0.0, t_end) for _ in range(KILLS)]
    statuses = []
    for k, at in enumerate(moments):
        out, link = tmp_path / f"kill{k}", tmp_path / f"tty{k}"
        tag = uuid.uuid4().hex
        held: set[str] = set()
        t0 = time.monotonic()
        proc = start(out, link, tag)
        if at < t_dir:
            wait_for(lambda: False, proc, until=t0 + at, held=held, tag=tag)
        else:
            wait_for(lambda: out.exists(), proc, held=held, tag=tag)
            wait_for(lambda: False, proc, until=time.monotonic() + at - t_dir, held=held, tag=tag)
        held |= held_files(tagged(tag))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        # the run's other processes go within moments: the bus process on its pipe's
        # end, the firmware and the files by the reaper
        deadline = time.monotonic() + 20
        while tagged(tag) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert tagged(tag) == [], f"kill {k} at {at:.2f} s: stray processes"
        assert not link.exists() and not link.is_symlink(), f"kill {k}: stale pty link"
        assert not (tmp_path / f".tty{k}.lock").exists(), f"kill {k}: stale lock file"
        stale = [f for f in held if os.path.exists(f)]
        assert stale == [], f"kill {k} at {at:.2f} s: stale shared memory {stale}"
        if out.exists():
            statuses.append(check_readable(out))
        else:
            statuses.append("none yet")
            assert not any(p.name.startswith(f".{out.name}.") for p in tmp_path.iterdir())
    print(f"SIGKILL at {', '.join(f'{m:.2f}' for m in moments)} s (start-up {t_dir:.1f} s, "
          f"whole {t_end:.1f} s): {statuses}")
    # the moments span the run: some kills land while it runs
    assert "running" in statuses, (moments, statuses)
