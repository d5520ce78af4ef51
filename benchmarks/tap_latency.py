"""What the tap adds to each direction of the wire, against the same topology with the
thinnest forwarder, and against a direct connection.

The "real port" is a pty whose master end this script holds (the servos' side). Each
sample is one Protocol 2.0 packet (a 14-byte READ one way, a 15-byte status the other)
written at one end and timed until its last byte is read at the other, on three paths:

- **direct**: the firmware's end of one pty to its master (one pty hop; a real USB
  adapter has no second pty, so this is what a firmware on the adapter would see);
- **relay** (the floor): two ptys joined by the bare relay the tap forwards with
  (``firmware_bridge.relay``: a native thread in ``poll()``, one ``read()`` and one
  ``write()`` a chunk, nothing recorded) in a process of its own at the tap's SCHED_FIFO
  priority: the same two hops as through the tap, so the difference is what the tap
  itself adds;
- **tap**: ``merbench tap`` (a child process, as a lab runs it, recording its run
  directory) from its pty to a second pty standing for the adapter;
- **tap-fifo** (with ``--compare-fifo-bookkeeping``): a second tap whose bookkeeping
  thread this script puts at SCHED_FIFO one below the forwarding, the tap's former
  placement. Its bursts hold a CPU against the kernel's pty workers, so it slows every
  path of the run, the floor too: compare within that run only.

The paths are sampled in turn, one packet each way (in a rotating order), so the
machine's load falls on all of them alike; each round is a request then its reply then
a 1 ms pause, as a firmware's tick. This script measures at SCHED_FIFO above the
forwarders (``--rt-priority``), as otherwise its own wake-ups on a loaded machine are
most of every p99. With ``--watch-bookkeeping`` (implied by the comparison) it also notes
for each tap whether the tap's bookkeeping thread ran during each sample (its run time in
``/proc/PID/task/PID/schedstat`` moved), which says how much of the tail is the
bookkeeping's; the reading, between samples, costs the watched paths a little (measured:
opening the file each time added 1.2 ms to a tap's p99 at a load average of 12, reading
it kept open 0.0-0.3 ms), so a verdict run leaves it off. ``--repeats`` runs of
``--samples`` samples;
printed per run and as the median over runs, with the load average, then one verdict
line per direction. The added latency is the tap's p50 (p99) less the relay's in the
same run. Nothing is asserted (docs/real-robot.md has the figures).

    nice -n 10 python benchmarks/tap_latency.py [--samples 3000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import select
import subprocess
import sys
import tempfile
import termios
import time
import tty
from pathlib import Path

import numpy as np
from tqdm import tqdm

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from firmware_bridge.protocol import Instruction, encode_instruction, encode_status  # noqa: E402
from firmware_bridge.timing import realtime_scheduling  # noqa: E402

REQUEST = encode_instruction(1, Instruction.READ, bytes([132, 0, 4, 0]))
REPLY = encode_status(1, 0, (2048).to_bytes(4, "little"))
DIRECTIONS = ("host->device", "device->host")
PRIORITY = 50           # the tap's default (merbench tap --rt-priority)
TARGET_MS = 0.1         # the tap's added p99 each way, over the floor


def one_way(write_fd: int, read_fd: int, data: bytes) -> float:
    """Seconds from writing ``data`` on one fd to having read all of it on the other."""
    got = 0
    t0 = time.perf_counter()
    os.write(write_fd, data)
    while got < len(data):
        select.select([read_fd], [], [], 1.0)
        try:
            got += len(os.read(read_fd, 4096))
        except BlockingIOError:
            continue
    return time.perf_counter() - t0


def raw_pty() -> tuple[int, int]:
    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    os.set_blocking(master, False)
    os.set_blocking(slave, False)
    return master, slave


def set_baud(fd: int, baud=termios.B1000000) -> None:
    attrs = termios.tcgetattr(fd)
    attrs[4] = attrs[5] = baud
    termios.tcsetattr(fd, termios.TCSANOW, attrs)


def start_tap(far_path: str, tmp: Path, name: str) -> tuple[subprocess.Popen, int]:
    link = tmp / f"tty{name}"
    tap = subprocess.Popen([sys.executable, "-m", "bench.cli", "tap", "--port", far_path,
                            "--link", str(link), "--no-safe-stop", "--quiet",
                            "--rt-priority", str(PRIORITY), "--out", str(tmp / name)],
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in tap.stdout:
        if line.startswith("waiting for a firmware"):
            break
    fw = os.open(link, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fw)
    set_baud(fw)
    return tap, fw


FLOOR = """
import sys
from firmware_bridge.relay import Relay
host, real, slave, prio = map(int, sys.argv[1:])
relay = Relay(host, real, slave, priority=prio, record=False)
print("SCHED_FIFO" if relay.state().fifo else "normal", flush=True)
sys.stdin.read()
relay.close()
"""


def start_relay(host: int, real: int, slave: int) -> tuple[subprocess.Popen, str]:
    """The bare relay in a process of its own, as the tap is (until its stdin closes)."""
    p = subprocess.Popen([sys.executable, "-c", FLOOR, str(host), str(real), str(slave),
                          str(PRIORITY)], cwd=REPO, stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True, pass_fds=(host, real, slave))
    return p, p.stdout.readline().strip()


class RunTime:
    """A thread's run time so far, ns (``/proc/PID/task/TID/schedstat``, kept open)."""

    def __init__(self, pid: int, tid: int):
        self.fd = os.open(f"/proc/{pid}/task/{tid}/schedstat", os.O_RDONLY)

    def __call__(self) -> int:
        return int(os.pread(self.fd, 256, 0).split()[0])

    def close(self) -> None:
        os.close(self.fd)


def sample(ends: dict[str, tuple[int, int]], n: int, out: dict, ran: dict, clocks: dict) -> None:
    """``n`` rounds of one packet each way on every path, in turn (the order rotating,
    so no path always follows the same one); ``ran[path][direction]`` gets whether the
    path's bookkeeping thread (``clocks``) ran during each sample."""
    paths = list(ends)
    for k in range(n):
        for path in paths[k % len(paths):] + paths[:k % len(paths)]:
            host, dev = ends[path]
            clock = clocks.get(path)
            for d, (w, r, data) in zip(DIRECTIONS, ((host, dev, REQUEST), (dev, host, REPLY))):
                before = clock() if clock else 0
                out[path][d].append(one_way(w, r, data))
                if clock:
                    ran[path][d].append(clock() != before)
        time.sleep(0.001)


def bookkeeping_fifo(tap: subprocess.Popen, priority: int) -> None:
    """Put the tap's bookkeeping (its main thread) at SCHED_FIFO ``priority``."""
    os.sched_setscheduler(tap.pid, os.SCHED_FIFO, os.sched_param(priority))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3000, help="samples per path, direction and run")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rt-priority", type=int, default=PRIORITY + 10,
                    help="this script's own SCHED_FIFO priority when permitted (0: normal), "
                         "so its wake-ups do not swamp the figures (default %(default)s)")
    ap.add_argument("--compare-fifo-bookkeeping", action="store_true",
                    help="also a tap whose bookkeeping runs at SCHED_FIFO (the former "
                         "placement); it slows every path of the run, the floor too")
    ap.add_argument("--watch-bookkeeping", action="store_true",
                    help="note whether each tap's bookkeeping ran during each sample (costs "
                         "the taps a little; implied by --compare-fifo-bookkeeping)")
    args = ap.parse_args()
    watch = args.watch_bookkeeping or args.compare_fifo_bookkeeping
    if args.samples < 100 or args.repeats < 1:
        print("error: --samples must be at least 100 and --repeats at least 1", file=sys.stderr)
        return 2
    measurer = realtime_scheduling(args.rt_priority)      # children reset to normal
    d_m, d_s = raw_pty()                        # direct: the firmware's end is d_s
    r_m, r_s = raw_pty()                        # relay: firmware on r_s ...
    rf_m, rf_s = raw_pty()                      # ... relayed to rf_s, the servos on rf_m
    set_baud(r_s)
    relay, relay_fifo = start_relay(r_m, rf_s, r_s)
    taps = ["tap"] + (["tap-fifo"] if args.compare_fifo_bookkeeping else [])
    paths = ["direct", "relay", *taps]
    ends = {"direct": (d_s, d_m), "relay": (r_s, rf_m)}
    procs, clocks, schedulers = {}, {}, {}
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        try:
            for name in taps:
                t_m, t_s = raw_pty()            # the tap's servos on t_m
                procs[name], fw = start_tap(os.ttyname(t_s), Path(tmp), name)
                ends[name] = (fw, t_m)
                if watch:
                    clocks[name] = RunTime(procs[name].pid, procs[name].pid)
                if name == "tap-fifo":
                    bookkeeping_fifo(procs[name], PRIORITY - 1)
            warm = {p: {d: [] for d in DIRECTIONS} for p in paths}
            sample(ends, 50, warm, {p: {d: [] for d in DIRECTIONS} for p in paths}, clocks)
            for k in tqdm(range(args.repeats), desc="runs", unit="run", file=sys.stderr):
                got = {p: {d: [] for d in DIRECTIONS} for p in paths}
                ran = {p: {d: [] for d in DIRECTIONS} for p in paths}
                load0 = os.getloadavg()[0]
                sample(ends, args.samples, got, ran, clocks)
                runs.append((got, ran, (load0 + os.getloadavg()[0]) / 2))
            for name in taps:
                os.close(ends[name][0])
            for clock in clocks.values():
                clock.close()
        finally:
            for tap in procs.values():
                tap.send_signal(2)
            for tap in procs.values():
                tap.communicate(timeout=60)
            relay.stdin.close()
            relay.wait(timeout=10)
        for name in taps:
            try:
                summary = json.loads((Path(tmp) / name / "summary.json").read_text())
                schedulers[name] = summary["scheduler"]
            except (OSError, ValueError, KeyError):
                schedulers[name] = "unknown"
    if "tap-fifo" in schedulers:
        schedulers["tap-fifo"] += f" (bookkeeping then put at SCHED_FIFO {PRIORITY - 1})"
    print(f"{args.samples} samples per path and direction, {args.repeats} runs; "
          f"{os.cpu_count()} CPUs; the floor's relay at {relay_fifo}, the measuring end at "
          f"{measurer}; " + "; ".join(f"{n}: {v}" for n, v in schedulers.items()))
    figures = []        # [run] -> ({direction: {path: [p50, p99]}}, load)
    for got, ran, load in runs:
        row = {d: {p: np.percentile(np.asarray(got[p][d]), [50, 99]) * 1e3 for p in paths}
               for d in DIRECTIONS}
        figures.append((row, load))
    head = (f"{'':<14}" + "".join(f" {p + ' p50':>13} {p + ' p99':>13}" for p in paths)
            + "".join(f" {'+' + t + ' p50':>13} {'+' + t + ' p99':>13}" for t in taps)
            + "   (ms; +: less the relay)")

    def line(label: str, f: dict) -> str:
        return (f"{label:<14}" + "".join(f" {f[p][0]:13.3f} {f[p][1]:13.3f}" for p in paths)
                + "".join(f" {f[t][0] - f['relay'][0]:13.3f} {f[t][1] - f['relay'][1]:13.3f}"
                          for t in taps))

    for k, (row, load) in enumerate(figures):
        print(f"\nrun {k + 1}, load average {load:.1f}")
        print(head)
        for d in DIRECTIONS:
            print(line(d, row[d]))
    loads = [load for _, load in figures]
    print(f"\nmedian of {len(figures)} runs, load average {np.median(loads):.1f} "
          f"(runs {min(loads):.1f} to {max(loads):.1f})")
    print(head)
    added = {}
    for d in DIRECTIONS:
        print(line(d, {p: np.median([row[d][p] for row, _ in figures], axis=0) for p in paths}))
        for t in taps:
            added[t, d] = np.median([row[d][t] - row[d]["relay"] for row, _ in figures], axis=0)
    if watch:
        print("\nthe bookkeeping thread ran during (all runs' samples):")
    for t in (taps if watch else []):
        for d in DIRECTIONS:
            lat = np.concatenate([runs[k][0][t][d] for k in range(len(runs))])
            ran = np.concatenate([runs[k][1][t][d] for k in range(len(runs))]).astype(bool)
            slow = lat >= np.percentile(lat, 99)
            print(f"  {t:<9} {d}: {ran.mean() * 100:5.1f} % of the samples, "
                  f"{ran[slow].mean() * 100:5.1f} % of the slowest 1 %")
    print()
    for t in taps:
        for d in DIRECTIONS:
            p50, p99 = added[t, d]
            verdict = "MET" if p99 < TARGET_MS else "NOT MET"
            print(f"VERDICT {t} {d}: adds p50 {p50:+.3f} ms, p99 {p99:+.3f} ms over the relay "
                  f"floor (median of {len(figures)} runs' differences): target p99 under "
                  f"{TARGET_MS} ms {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
