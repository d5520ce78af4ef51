import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from bench.firmware_process import FirmwareProcess, describe_exit
from bench.run_dir import RunDirectory
from firmware_bridge.errors import MerbenchError


def test_summary_says_running_until_closed(tmp_path):
    rd = RunDirectory(tmp_path, label="t")
    s = json.loads((rd.path / "summary.json").read_text())
    assert s["status"] == "running" and s["interrupted"] is True
    log = rd.csv("x.csv", ["a", "b"])
    log.write([1, 2])
    rd.events.emit("firmware_start", pid=1)
    rd.close({"distance_m": 0.1}, interrupted=False)
    s = json.loads((rd.path / "summary.json").read_text())
    assert s == {"status": "completed", "interrupted": False, "distance_m": 0.1}
    assert (rd.path / "x.csv").read_text().splitlines() == ["a,b", "1,2"]
    ev = [json.loads(l) for l in (rd.path / "events.jsonl").read_text().splitlines()]
    assert ev[0]["kind"] == "firmware_start" and ev[0]["pid"] == 1


def test_the_live_summary_is_written_in_the_background_and_the_final_one_wins(tmp_path):
    rd = RunDirectory(tmp_path, label="t")
    for k in range(50):                       # faster than the disk: coalesced
        rd.flush({"sim_time_s": k})
    rd._live.drain()
    s = json.loads((rd.path / "summary.json").read_text())
    assert s["status"] == "running" and s["sim_time_s"] == 49
    rd.flush({"sim_time_s": 50})              # one in flight when the run ends
    rd.close({"distance_m": 0.1}, interrupted=False)
    s = json.loads((rd.path / "summary.json").read_text())
    assert s["status"] == "completed" and s["sim_time_s"] == 50
    assert sorted(p.name for p in rd.path.iterdir()) == ["events.jsonl", "summary.json"]


def test_a_failed_live_summary_write_is_raised_by_the_next_flush(tmp_path, monkeypatch):
    import bench.run_dir as run_dir

    rd = RunDirectory(tmp_path, label="t")

    def full(path, payload, sync=True):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(run_dir, "write_atomic", full)
    rd.flush({"sim_time_s": 1})
    rd._live.drain()                          # the thread has failed
    with pytest.raises(OSError) as e:
        rd.flush({"sim_time_s": 2})
    assert run_dir.disk_full(e.value)


def test_a_sigkill_loses_at_most_the_flush_interval_of_each_log(tmp_path):
    # A child writes timestamped rows with the default flush interval (0.5 s) and tells
    # us on its stdout (a pipe, which outlives it) each row it wrote. Killed -9, its log
    # keeps every row up to at most 0.5 s (of the child's own clock) before the last one
    # it wrote, plus the longest gap between two writes (the child may be preempted
    # between a write and its flush check). No wall-clock timing is assumed.
    code = textwrap.dedent(f"""
        import sys, time
        from bench.run_dir import RunDirectory
        rd = RunDirectory(r"{tmp_path}", label="k")
        assert rd.flush_interval == 0.5
        log = rd.csv("rows.csv", ["i", "t"])
        print(rd.path, flush=True)
        i = 0
        while True:
            t = time.monotonic()
            log.write([i, repr(t)])
            print(i, repr(t), flush=True)
            rd.flush_if_due(live_summary={{"rows": i + 1}})
            i += 1
            time.sleep(0.002)
    """)
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    path = p.stdout.readline().strip()
    summary = os.path.join(path, "summary.json")
    deadline = time.monotonic() + 30
    while json.loads(open(summary).read()).get("rows", 0) < 500:   # a few flushes happened
        assert time.monotonic() < deadline and p.poll() is None
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    told = [line.split() for line in p.stdout.read().splitlines()]
    p.wait()
    written = [(int(i), float(t)) for i, t in told if t]
    text = open(os.path.join(path, "rows.csv")).read()
    rows = text.splitlines()[:None if text.endswith("\n") else -1]   # a torn last row
    s = json.loads(open(summary).read())
    assert rows[0] == "i,t" and s["status"] == "running"
    kept = [(int(i), float(t)) for i, t in (r.split(",") for r in rows[1:])]
    assert [i for i, _ in kept] == list(range(len(kept)))           # in order, no holes
    assert len(kept) >= s["rows"]         # the summary never claims more than the log has
    last_written = written[-1]
    assert last_written[0] >= kept[-1][0]
    gaps = [b[1] - a[1] for a, b in zip(written, written[1:])]
    lost = last_written[1] - kept[-1][1]
    assert lost <= 0.5 + max(gaps) + 1e-3, (lost, max(gaps))


def test_firmware_command_must_exist_and_name_the_port(tmp_path):
    with pytest.raises(MerbenchError, match="not found: no-such-firmware-xyz"):
        FirmwareProcess("no-such-firmware-xyz --port {port}", "/dev/null", tmp_path / "f.log")
    with pytest.raises(MerbenchError, match="placeholder"):
        FirmwareProcess("true", "/dev/null", tmp_path / "f.log")


def test_firmware_stop_escalates_to_sigkill(tmp_path):
    # A firmware that ignores SIGTERM is killed after the grace period.
    fw = FirmwareProcess(
        f"{sys.executable} -c 'import signal,time,sys; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
        f"print(sys.argv[1], flush=True); time.sleep(30)' {{port}}", "/dev/ttyFAKE", tmp_path / "f.log")
    fw.start()
    end = time.monotonic() + 30         # it prints once SIGTERM is ignored (a loaded
    while "/dev/ttyFAKE" not in fw.tail() and time.monotonic() < end:   # machine is slow)
        time.sleep(0.05)
    assert fw.poll() is None
    code = fw.stop(grace=0.3)
    assert code == -signal.SIGKILL and describe_exit(code) == "killed by SIGKILL"
    assert "/dev/ttyFAKE" in fw.tail()


@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test_json_files_get_the_same_mode_as_the_logs(tmp_path, umask):
    old = os.umask(umask)
    try:
        rd = RunDirectory(tmp_path, label="t")
        rd.csv("x.csv", ["a"])
        rd.write_meta({"robot": "r"})
        rd.close({}, interrupted=False)
    finally:
        os.umask(old)
    expected = 0o666 & ~umask          # what open() gives a new file under this umask
    modes = {p.name: p.stat().st_mode & 0o777 for p in rd.path.iterdir()}
    assert modes == {n: expected for n in ("meta.json", "summary.json", "events.jsonl", "x.csv")}
