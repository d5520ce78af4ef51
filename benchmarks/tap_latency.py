"""What the tap adds to each direction of the wire, against a direct connection.

The "real port" is a pty whose master end this script holds (the servos' side); the
tap (``merbench tap``, a child process, as a lab runs it) forwards between it and its
own pty, which this script opens as the firmware would. Each sample is one Protocol 2.0
packet (a 14-byte READ one way, a 15-byte status the other) written at one end and
timed until its last byte is read at the other:

- direct: the firmware's end of a pty to its master (one pty hop, the floor);
- through the tap: the firmware's end of the tap's pty to the far master.

The added latency is the tap's figure less the floor measured in the same run (p50 and
p99 each). Prints one table; nothing is asserted (docs/real-robot.md has the figures).

    python benchmarks/tap_latency.py [--samples 2000]
"""

from __future__ import annotations

import argparse
import os
import select
import subprocess
import sys
import tempfile
import time
import tty
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from firmware_bridge.protocol import Instruction, encode_instruction, encode_status  # noqa: E402

REQUEST = encode_instruction(1, Instruction.READ, bytes([132, 0, 4, 0]))
REPLY = encode_status(1, 0, (2048).to_bytes(4, "little"))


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


def measure(host_w: int, dev_r: int, dev_w: int, host_r: int, n: int) -> dict[str, np.ndarray]:
    out = {"host->device": [], "device->host": []}
    for _ in range(n):
        out["host->device"].append(one_way(host_w, dev_r, REQUEST))
        out["device->host"].append(one_way(dev_w, host_r, REPLY))
        time.sleep(0.001)
    return {k: np.asarray(v) for k, v in out.items()}


def raw_pty() -> tuple[int, int]:
    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    os.set_blocking(master, False)
    os.set_blocking(slave, False)
    return master, slave


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2000)
    args = ap.parse_args()
    # the floor: one pty hop
    m, s = raw_pty()
    direct = measure(s, m, m, s, args.samples)
    # through the tap: firmware -> tap's pty -> tap -> far pty (the "real port")
    far_m, far_s = raw_pty()
    far_path = os.ttyname(far_s)
    with tempfile.TemporaryDirectory() as tmp:
        link = Path(tmp) / "ttyTAP"
        tap = subprocess.Popen([sys.executable, "-m", "bench.cli", "tap", "--port", far_path,
                                "--link", str(link), "--no-safe-stop", "--quiet",
                                "--out", str(Path(tmp) / "run")],
                               cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            for line in tap.stdout:
                if line.startswith("waiting for a firmware"):
                    break
            fw = os.open(link, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            tty.setraw(fw)
            import termios
            attrs = termios.tcgetattr(fw)
            attrs[4] = attrs[5] = termios.B1000000
            termios.tcsetattr(fw, termios.TCSANOW, attrs)
            measure(fw, far_m, far_m, fw, 50)               # warm-up
            tapped = measure(fw, far_m, far_m, fw, args.samples)
            os.close(fw)
        finally:
            tap.send_signal(2)
            tap.communicate(timeout=60)
        try:
            import json
            scheduler = json.loads((Path(tmp) / "run" / "summary.json").read_text())["scheduler"]
        except (OSError, ValueError, KeyError):
            scheduler = "unknown"
    print(f"{args.samples} samples per direction; load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} CPUs; the tap ran at {scheduler}")
    print(f"{'direction':<14} {'direct p50':>11} {'direct p99':>11} {'tap p50':>9} {'tap p99':>9}"
          f" {'added p50':>10} {'added p99':>10}   (ms)")
    for k in direct:
        d50, d99 = np.percentile(direct[k], [50, 99]) * 1e3
        t50, t99 = np.percentile(tapped[k], [50, 99]) * 1e3
        print(f"{k:<14} {d50:11.3f} {d99:11.3f} {t50:9.3f} {t99:9.3f} {t50 - d50:10.3f} "
              f"{t99 - d99:10.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
