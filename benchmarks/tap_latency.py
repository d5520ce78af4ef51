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
  directory) from its pty to a second pty standing for the adapter.

The three are sampled in turn, one packet each (in a rotating order), so the machine's
load falls on all of them alike; this script measures at SCHED_FIFO above the forwarders
(``--rt-priority``), as otherwise its own wake-ups on a loaded machine are most of every
p99. ``--repeats`` runs of ``--samples`` samples; printed per run and as the median over
runs, with the load average. The added latency is the tap's p50 (p99) less
the relay's in the same run. Nothing is asserted (docs/real-robot.md has the figures).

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

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from firmware_bridge.protocol import Instruction, encode_instruction, encode_status  # noqa: E402
from firmware_bridge.timing import realtime_scheduling  # noqa: E402

REQUEST = encode_instruction(1, Instruction.READ, bytes([132, 0, 4, 0]))
REPLY = encode_status(1, 0, (2048).to_bytes(4, "little"))
PATHS = ("direct", "relay", "tap")
DIRECTIONS = ("host->device", "device->host")
PRIORITY = 50           # the tap's default (merbench tap --rt-priority)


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


def start_tap(far_path: str, tmp: Path) -> tuple[subprocess.Popen, int]:
    link = tmp / "ttyTAP"
    tap = subprocess.Popen([sys.executable, "-m", "bench.cli", "tap", "--port", far_path,
                            "--link", str(link), "--no-safe-stop", "--quiet",
                            "--rt-priority", str(PRIORITY), "--out", str(tmp / "run")],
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


def sample(ends: dict[str, tuple[int, int]], n: int, out: dict) -> None:
    """``n`` rounds of one packet each way on every path, in turn (the order rotating,
    so no path always follows the same one)."""
    paths = list(ends)
    for k in range(n):
        for path in paths[k % 3:] + paths[:k % 3]:
            host, dev = ends[path]
            out[path]["host->device"].append(one_way(host, dev, REQUEST))
            out[path]["device->host"].append(one_way(dev, host, REPLY))
        time.sleep(0.001)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3000, help="samples per path, direction and run")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rt-priority", type=int, default=PRIORITY + 10,
                    help="this script's own SCHED_FIFO priority when permitted (0: normal), "
                         "so its wake-ups do not swamp the figures (default %(default)s)")
    args = ap.parse_args()
    if args.samples < 100 or args.repeats < 1:
        print("error: --samples must be at least 100 and --repeats at least 1", file=sys.stderr)
        return 2
    measurer = realtime_scheduling(args.rt_priority)      # children reset to normal
    d_m, d_s = raw_pty()                        # direct: the firmware's end is d_s
    r_m, r_s = raw_pty()                        # relay: firmware on r_s ...
    rf_m, rf_s = raw_pty()                      # ... relayed to rf_s, the servos on rf_m
    set_baud(r_s)
    relay, relay_fifo = start_relay(r_m, rf_s, r_s)
    t_m, t_s = raw_pty()                        # tap: the servos on t_m
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        tap, fw = start_tap(os.ttyname(t_s), Path(tmp))
        try:
            ends = {"direct": (d_s, d_m), "relay": (r_s, rf_m), "tap": (fw, t_m)}
            warm = {p: {d: [] for d in DIRECTIONS} for p in PATHS}
            sample(ends, 50, warm)
            for k in range(args.repeats):
                got = {p: {d: [] for d in DIRECTIONS} for p in PATHS}
                load0 = os.getloadavg()[0]
                sample(ends, args.samples, got)
                runs.append((got, (load0 + os.getloadavg()[0]) / 2))
            os.close(fw)
        finally:
            tap.send_signal(2)
            tap.communicate(timeout=60)
            relay.stdin.close()
            relay.wait(timeout=10)
        try:
            summary = json.loads((Path(tmp) / "run" / "summary.json").read_text())
            scheduler = summary["scheduler"]
        except (OSError, ValueError, KeyError):
            scheduler = "unknown"
    print(f"{args.samples} samples per path and direction, {args.repeats} runs; "
          f"{os.cpu_count()} CPUs; the tap's forwarding ran at {scheduler}, the floor's "
          f"relay at {relay_fifo}, the measuring end at {measurer}")
    figures = []        # [run][direction] -> {path p50/p99}
    for k, (got, load) in enumerate(runs):
        row = {}
        for d in DIRECTIONS:
            row[d] = {p: np.percentile(np.asarray(got[p][d]), [50, 99]) * 1e3 for p in PATHS}
        figures.append((row, load))
    head = (f"{'':<14}" + "".join(f" {p + ' p50':>11} {p + ' p99':>11}" for p in PATHS)
            + f" {'added p50':>10} {'added p99':>10}   (ms; added: tap - relay)")

    def line(label: str, f: dict) -> str:
        added = f["tap"] - f["relay"]
        return (f"{label:<14}" + "".join(f" {f[p][0]:11.3f} {f[p][1]:11.3f}" for p in PATHS)
                + f" {added[0]:10.3f} {added[1]:10.3f}")

    for k, (row, load) in enumerate(figures):
        print(f"\nrun {k + 1}, load average {load:.1f}")
        print(head)
        for d in DIRECTIONS:
            print(line(d, row[d]))
    print(f"\nmedian of {len(figures)} runs, load average "
          f"{np.median([l for _, l in figures]):.1f} (runs {min(l for _, l in figures):.1f}"
          f" to {max(l for _, l in figures):.1f})")
    print(head)
    for d in DIRECTIONS:
        med = {p: np.median([row[d][p] for row, _ in figures], axis=0) for p in PATHS}
        added = np.median([row[d]["tap"] - row[d]["relay"] for row, _ in figures], axis=0)
        print(line(d, med) + f"   median of the runs' added: {added[0]:.3f} / {added[1]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
