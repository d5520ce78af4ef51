"""Soak: one long run in lockstep and one on the wall clock, watched for leaks and decay.

Each phase is one ``merbench run`` child process (the reference firmware, SISO, on flat
ground with no distance or edge stop, mocap on) sampled every ``--every`` s of wall time:

- **RSS** and **open file descriptors** of the run's whole process tree (merbench, the
  bus process under the wall clock, the firmware), from ``/proc``;
- **shared-memory segments**: the ``/dev/shm`` files the tree maps or holds open;
- the **real-time factor** of each sample window (sim seconds over wall seconds, from
  the live ``summary.json``), beside the machine's 1-minute load average, and the tree's
  **CPU seconds per sim second**, which the load of other processes does not change (a
  slowing bench shows there even on a busy machine);
- at the end, the **run directory's completeness**: every file there, each CSV's rows
  against its rate x sim time, the summary's status.

Targets: RSS growth under 5 % (from the first sample after ``--warmup`` s of sim time to
the last), no growth in file descriptors or shared-memory segments, a flat real-time
factor and CPU per sim second (last quarter's median within 10 % of the first's).

A phase that has not reached its sim time after ``--budget`` s of wall time is stopped
with SIGINT (a complete, "interrupted" directory) and the figures are given for the sim
time reached, with the RSS trend extrapolated linearly to the full length.

    nice -n 10 python benchmarks/soak.py [--lockstep 3600] [--wall 600] [--budget 5400]
        [--every 10] [--out DIR]

Writes ``soak.csv`` (one row a sample) and ``soak.png`` into ``--out``. What grew and
the figures: docs/soak.md.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROBOT, TERRAIN, SEED = "mer_n6_point", "flat", 0
RATES = {"truth.csv": 120.0, "servos.csv": 100.0, "contacts.csv": 100.0, "mocap.csv": 120.0}
FILES = ("meta.json", "summary.json", "events.jsonl", "firmware.log", "bus_capture.jsonl",
         "truth.csv", "servos.csv", "contacts.csv", "mocap.csv", "rig.toml")


def tree(root: int) -> list[int]:
    """``root`` and every live descendant of it."""
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(d))
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return out


def proc_figures(pids: list[int]) -> tuple[float, int, float]:
    """(RSS MiB, open fds, CPU s) summed over ``pids``."""
    tick = os.sysconf("SC_CLK_TCK")
    rss = cpu = 0.0
    fds = 0
    for p in pids:
        try:
            with open(f"/proc/{p}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        rss += int(line.split()[1]) / 1024
            with open(f"/proc/{p}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            cpu += (int(fields[11]) + int(fields[12])) / tick
            fds += len(os.listdir(f"/proc/{p}/fd"))
        except (OSError, IndexError, ValueError):
            continue
    return rss, fds, cpu


def shm_segments(pids: list[int]) -> int:
    """Distinct shared-memory files that ``pids`` map or hold open (other users' runs on
    the same machine are not counted)."""
    seen = set()
    for p in pids:
        try:
            with open(f"/proc/{p}/maps") as f:
                seen.update(line.split(None, 5)[5].strip() for line in f if "/dev/shm/" in line)
            for fd in os.listdir(f"/proc/{p}/fd"):
                try:
                    target = os.readlink(f"/proc/{p}/fd/{fd}")
                except OSError:
                    continue
                if target.startswith("/dev/shm/"):
                    seen.add(target)
        except (OSError, IndexError):
            continue
    return len(seen)


def live(run_dir: Path) -> tuple[float, float] | None:
    """(sim s, wall s) of the live summary, or None before it has them."""
    try:
        s = json.loads((run_dir / "summary.json").read_text())
        return float(s["sim_time_s"]), float(s["wall_time_s"])
    except (OSError, ValueError, KeyError):
        return None


def soak(clock: str, sim_s: float, budget: float, every: float, out: Path) -> list[dict]:
    """One phase: run, sample, return the samples (dicts)."""
    run_dir = out / f"run-{clock}"
    cmd = [sys.executable, "-m", "bench.cli", "run", "--clock", clock, "--robot", ROBOT,
           "--terrain", TERRAIN, "--seed", str(SEED), "--duration", f"{sim_s:g}",
           "--distance", "0", "--no-edge-stop", "--quiet", "--no-plots", "--out", str(run_dir)]
    print(f"\n== {clock}: {sim_s:g} s of sim time, at most {budget:g} s of wall time", flush=True)
    print("  " + " ".join(cmd[2:]), flush=True)
    log = open(out / f"merbench-{clock}.log", "w")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    t0 = time.monotonic()
    samples: list[dict] = []
    stopped = False
    print(f"  {'wall s':>7} {'sim s':>8} {'rtf':>5} {'load':>5} {'cpu/sim':>7} "
          f"{'RSS MiB':>8} {'fds':>4} {'shm':>3}", flush=True)
    prev = None
    while proc.poll() is None:
        time.sleep(every)
        if proc.poll() is not None:
            break
        pids = tree(proc.pid)
        rss, fds, cpu = proc_figures(pids)
        lv = live(run_dir)
        wall = time.monotonic() - t0
        if lv is None:
            continue
        if prev is not None and cpu < prev["cpu_s"]:
            break   # a process of the tree has exited: the run is ending, not running
        row = {"clock": clock, "wall_s": round(wall, 1), "sim_s": lv[0], "rss_mib": round(rss, 1),
               "fds": fds, "shm": shm_segments(pids), "cpu_s": round(cpu, 2),
               "load1": round(os.getloadavg()[0], 2), "rtf": None, "cpu_per_sim": None}
        if prev is not None and lv[0] > prev["sim_s"]:
            row["rtf"] = round((lv[0] - prev["sim_s"]) / (lv[1] - prev["_live_wall"]), 4) \
                if lv[1] > prev["_live_wall"] else None
            row["cpu_per_sim"] = round((cpu - prev["cpu_s"]) / (lv[0] - prev["sim_s"]), 4)
        row["_live_wall"] = lv[1]
        samples.append(row)
        prev = row
        if len(samples) % 6 == 1:
            print(f"  {wall:7.0f} {lv[0]:8.1f} {row['rtf'] or 0:5.2f} {row['load1']:5.1f} "
                  f"{row['cpu_per_sim'] or 0:7.3f} {rss:8.1f} {fds:4d} {row['shm']:3d}", flush=True)
        if wall > budget and not stopped:
            print(f"  wall budget {budget:g} s spent at sim {lv[0]:.0f} s: SIGINT", flush=True)
            proc.send_signal(signal.SIGINT)
            stopped = True
    proc.wait()
    log.close()
    left = [n for n in os.listdir("/dev/shm") if n.startswith("merbench-")] \
        if os.path.isdir("/dev/shm") else []
    print(f"  merbench exited {proc.returncode}; merbench files in /dev/shm now (any user's "
          f"runs): {len(left)}")
    report(clock, samples, sim_s)
    completeness(run_dir)
    return samples


def _median(xs) -> float:
    xs = [x for x in xs if x is not None]
    return float(np.median(xs)) if xs else float("nan")


def report(clock: str, samples: list[dict], sim_s: float) -> None:
    if sum(bool(s["rtf"]) for s in samples) < 8:
        print("  too few samples for figures")
        return
    # the run itself: from the warm-up to the last sample before the stop (teardown,
    # once sim time stands still, is not the soak)
    steady = [s for s in samples if s["rtf"] and s["sim_s"] < sim_s]
    warm = [s for s in steady if s["sim_s"] >= WARMUP_S] or steady
    first, last = warm[0], warm[-1]
    growth = 100 * (last["rss_mib"] / first["rss_mib"] - 1)
    sim = np.array([s["sim_s"] for s in warm])
    rss = np.array([s["rss_mib"] for s in warm])
    slope = np.polyfit(sim, rss, 1)[0] if np.ptp(sim) > 0 else 0.0   # MiB per sim s
    extrap = 100 * slope * (sim_s - first["sim_s"]) / first["rss_mib"]
    q = max(len(warm) // 4, 2)
    rtf0, rtf1 = _median(s["rtf"] for s in warm[:q]), _median(s["rtf"] for s in warm[-q:])
    c0, c1 = _median(s["cpu_per_sim"] for s in warm[:q]), _median(s["cpu_per_sim"] for s in warm[-q:])
    l0, l1 = _median(s["load1"] for s in warm[:q]), _median(s["load1"] for s in warm[-q:])
    fds = [s["fds"] for s in warm]
    shm = [s["shm"] for s in warm]
    print(f"  -- {clock}: sim {first['sim_s']:.0f} -> {last['sim_s']:.0f} s "
          f"(after {WARMUP_S:g} s warm-up), {len(warm)} samples")
    print(f"  RSS            {first['rss_mib']:.1f} -> {last['rss_mib']:.1f} MiB ({growth:+.2f} %); "
          f"trend {slope * 3600:+.2f} MiB per sim hour ({100 * slope * 3600 / first['rss_mib']:+.2f} "
          f"% an hour), {extrap:+.2f} % over {sim_s:g} s [target < 5 %]")
    print(f"  open fds       {min(fds)}..{max(fds)} (first {fds[0]}, last {fds[-1]}) [target: no growth]")
    print(f"  /dev/shm       {min(shm)}..{max(shm)} (first {shm[0]}, last {shm[-1]}) [target: no growth]")
    print(f"  real-time      first quarter {rtf0:.3f}, last quarter {rtf1:.3f} "
          f"({100 * (rtf1 / rtf0 - 1):+.1f} %) at load {l0:.1f} / {l1:.1f}")
    print(f"  CPU / sim s    first quarter {c0:.3f}, last quarter {c1:.3f} "
          f"({100 * (c1 / c0 - 1):+.1f} %) [target: flat, within 10 %]")


def completeness(run_dir: Path) -> None:
    try:
        s = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError) as e:
        print(f"  run directory: summary.json unreadable: {e}")
        return
    missing = [f for f in FILES if not (run_dir / f).exists()]
    print(f"  run directory  status {s.get('status')!r}, outcome {s.get('outcome')!r}, "
          f"stop {s.get('stop_reason')!r}, sim {s.get('sim_time_s')} s; "
          f"missing: {', '.join(missing) or 'none'}")
    t = float(s.get("sim_time_s") or 0)
    for name, rate in RATES.items():
        p = run_dir / name
        if not p.exists():
            continue
        with open(p, newline="") as f:
            lines = list(csv.reader(f))
        if name == "mocap.csv":     # Motive CSV: 7 lines of header, then frames
            lines = lines[6:]
        header, body = lines[0], lines[1:]
        rows, bad = len(body), sum(len(r) != len(header) for r in body)
        print(f"    {name:<13} {rows:>8} rows, {rows / (rate * t) if t else 0:6.4f} of "
              f"{rate:g} Hz x sim time; {bad} malformed; {p.stat().st_size / 2**20:.0f} MiB")
    with open(run_dir / "events.jsonl") as f:
        kinds: dict[str, int] = {}
        for line in f:
            k = json.loads(line)["kind"]
            kinds[k] = kinds.get(k, 0) + 1
    print(f"    events.jsonl  {kinds}")
    cap = run_dir / "bus_capture.jsonl"
    n = sum(1 for _ in open(cap, "rb"))
    print(f"    bus_capture   {n} lines, {cap.stat().st_size / 2**20:.0f} MiB")


def plot(samples: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=False)
    for clock in dict.fromkeys(s["clock"] for s in samples):
        ss = [s for s in samples if s["clock"] == clock]
        w = [s["wall_s"] / 60 for s in ss]
        ax[0].plot(w, [s["rss_mib"] for s in ss], label=clock)
        ax[1].plot(w, [s["fds"] for s in ss], label=clock)
        ax[2].plot(w, [s["rtf"] for s in ss], label=f"{clock} rtf")
        ax[2].plot(w, [s["load1"] / 10 for s in ss], ":", label=f"{clock} load / 10")
        ax[3].plot(w, [s["cpu_per_sim"] for s in ss], label=clock)
    for a, y in zip(ax, ("RSS, MiB (process tree)", "open fds", "real-time factor",
                         "CPU s per sim s")):
        a.set_ylabel(y)
        a.legend(fontsize=7)
    ax[-1].set_xlabel("wall time, min")
    fig.tight_layout()
    fig.savefig(path, dpi=90)


WARMUP_S = 60.0


def main() -> int:
    global WARMUP_S
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lockstep", type=float, default=3600.0, help="sim s in lockstep (0: skip)")
    ap.add_argument("--wall", type=float, default=600.0, help="sim s on the wall clock (0: skip)")
    ap.add_argument("--budget", type=float, default=5400.0,
                    help="wall s a phase may take before it is stopped (default 5400)")
    ap.add_argument("--every", type=float, default=10.0, help="wall s between samples")
    ap.add_argument("--warmup", type=float, default=60.0, help="sim s before the baseline sample")
    ap.add_argument("--out", default=None, help="where the runs and soak.csv go (default: temp)")
    args = ap.parse_args()
    WARMUP_S = args.warmup
    out = Path(args.out or tempfile.mkdtemp(prefix="soak-"))
    out.mkdir(parents=True, exist_ok=True)
    print(f"soak into {out}; {os.cpu_count()} CPUs, load {os.getloadavg()}", flush=True)
    samples: list[dict] = []
    for clock, sim_s in (("lockstep", args.lockstep), ("wall", args.wall)):
        if sim_s > 0:
            samples += soak(clock, sim_s, args.budget if clock == "lockstep" else
                            max(args.budget, 2 * sim_s), args.every, out)
    with open(out / "soak.csv", "w", newline="") as f:
        cols = ["clock", "wall_s", "sim_s", "rtf", "load1", "cpu_per_sim", "cpu_s", "rss_mib",
                "fds", "shm"]
        w = csv.DictWriter(f, cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(samples)
    if samples:
        plot(samples, out / "soak.png")
    print(f"\nsamples: {out / 'soak.csv'}, figure: {out / 'soak.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
