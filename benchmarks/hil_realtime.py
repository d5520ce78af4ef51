"""How honest is real time? The default job on rg032 for 60 s at a 100 Hz control rate.

Runs ``merbench run`` (the reference firmware in SISO mode as a child process, the
wire-timed bus on a pty, mocap at 120 Hz unless ``--no-mocap``) and prints, from the
run's summary and the firmware's own report:

- the physics steps' lateness (median, p99, max) and the overrun fraction (steps
  started more than 2 ms late);
- the firmware's achieved control rate against the requested one;
- CPU use of the bench (world) process, the bus process and the firmware (fraction of
  one core).

Target (issue 4): zero overruns over 2 ms, achieved rate within 2 % of requested.

    python benchmarks/hil_realtime.py [--duration 60] [--rate 100] [--no-mocap]
"""

from __future__ import annotations

import argparse
import json
import re
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="sim seconds (default 60)")
    ap.add_argument("--rate", type=float, default=100.0, help="firmware control rate, Hz")
    ap.add_argument("--terrain", default="rg032")
    ap.add_argument("--no-mocap", action="store_true")
    ap.add_argument("--rt-priority", type=int, default=50,
                    help="world SCHED_FIFO priority, the bus one above (default 50; 0: off)")
    ap.add_argument("--out", default=None, help="run directory (default: a temporary one)")
    args = ap.parse_args()

    out = Path(args.out or tempfile.mkdtemp(prefix="hil_realtime-")) / "run"
    merbench = str(Path(sys.executable).with_name("merbench"))
    cmd = [merbench, "run", "--terrain", args.terrain, "--duration", str(args.duration),
           "--distance", "0", "--no-edge-stop", "--quiet", "--out", str(out),
           "--firmware-args", f"--rate {args.rate:g}", "--rt-priority", str(args.rt_priority)]
    if args.no_mocap:
        cmd.append("--no-mocap")
    print("running:", " ".join(shlex.quote(c) for c in cmd), flush=True)
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        print(proc.stdout, proc.stderr, sep="\n")
        return proc.returncode
    s = json.loads((out / "summary.json").read_text())
    fw = (out / "firmware.log").read_text()
    m = re.search(r"= ([0-9.]+) Hz achieved \(requested ([0-9.]+) Hz\), late (\d+), skipped (\d+), "
                  r"worst lateness ([0-9.]+) ms", fw)
    late = s["step_lateness_ms"]
    cpu = s["cpu"]
    rows = [
        ("sim time / wall time", f"{s['sim_time_s']:.1f} s / {s['wall_time_s']:.1f} s "
                                 f"(real-time factor {s['realtime_factor']:.4f})"),
        ("physics steps", f"{late['steps']}"),
        ("step lateness p50 / p99 / max", f"{late['p50']:.3f} / {late['p99']:.3f} / {late['max']:.2f} ms"),
        ("steps late > 1 ms", f"{late['over_1ms']} ({100 * late['over_1ms'] / late['steps']:.3f} %)"),
        ("overruns (late > 2 ms)", f"{s['overruns']} ({100 * s['overruns'] / late['steps']:.3f} %)"),
        ("bench (world) CPU", f"{cpu['bench_s']:.1f} s ({100 * cpu['bench_fraction']:.0f} % of a core)"),
        ("bus process CPU", f"{cpu.get('bus_s', 0):.1f} s ({100 * (cpu.get('bus_fraction') or 0):.0f} % of a core)"),
        ("firmware CPU", f"{cpu['firmware_s']:.1f} s ({100 * cpu['firmware_fraction']:.0f} % of a core)"),
        ("bus errors", f"{s['bus']['errors']}"),
        ("scheduling (world / bus)", f"{s.get('scheduler') or '?'} / {s.get('bus_scheduler') or '?'}"),
        ("mocap", "off" if args.no_mocap else f"{s['mocap']['frames']} frames"),
    ]
    if m:
        achieved, requested = float(m.group(1)), float(m.group(2))
        rows.insert(5, ("firmware control rate", f"{achieved:.2f} Hz of {requested:g} Hz "
                        f"({100 * (achieved / requested - 1):+.2f} %), late ticks {m.group(3)}, "
                        f"skipped {m.group(4)}, worst {m.group(5)} ms"))
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{w}}  {v}")
    print(f"run directory: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
