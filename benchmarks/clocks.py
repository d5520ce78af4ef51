"""The clocks side by side: the default job under lockstep, wall, scaled:0.5 and scaled:2.

The default job (mer_n6_point, N = 6, on rg017; the reference firmware in SISO mode at
100 Hz; wire-timed bus; mocap on) runs ``--duration`` s of sim time (60 by default) under
each clock, with no distance or edge stop, as ``merbench run`` child processes one after
the other. Measured in the same run:

- **bare world stepping**: the same robot on the same terrain and start, ``World.step``
  alone, no bus, no firmware, no recorders: what the physics costs;
- **the machine's floor** for a paced loop: a trivial 2 ms loop doing the wall run's
  mean world CPU per step at the same scheduling (``hil_realtime.platform_floor``).

It prints, per clock: sim seconds per wall second; lockstep's speed against bare
stepping; overruns (and against the floor for the paced clocks); the firmware's achieved
control rate by its own clock (virtual time under lockstep); the distance walked (the
same physics at any clock); and the CPU share of each process (fraction of one core).

Targets on 2 cores: lockstep >= 2.5 x real time and >= 0.5 of bare stepping speed, its
control rate within 0.1 % of 100 Hz, zero overruns; wall at most 2 x the floor's
overruns; scaled:0.5 at or below the floor.

    python benchmarks/clocks.py [--duration 60] [--clocks lockstep,wall,scaled:0.5,scaled:2]
    python benchmarks/clocks.py --clocks lockstep,lockstep@../old --repeat 3   # two versions
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hil_realtime import platform_floor  # noqa: E402

ROBOT, TERRAIN, SEED = "mer_n6_point", "rg017", 0
RATE = re.compile(r"= ([\d.]+) Hz achieved \(requested ([\d.]+) Hz\)")


def bare_stepping(sim_s: float) -> tuple[float, str]:
    """Sim seconds per wall second of ``World.step`` alone on the job's robot and start,
    at the run's scheduling (SCHED_FIFO 50 on the last CPU when permitted), and that
    scheduling."""
    import os

    import numpy as np

    from bench.run.realtime import restore_scheduling
    from firmware_bridge.timing import realtime_scheduling

    from bench.robot import load_robot
    from bench.terrain import load_terrain
    from bench.world import PhysicsSettings, World, random_start

    robot, field = load_robot(ROBOT), load_terrain(TERRAIN)
    start = random_start(robot, field, np.random.default_rng(SEED), ahead=0.0)
    cpus = set(os.sched_getaffinity(0))
    with World(robot, field, PhysicsSettings(), seed=SEED, start=start) as w:
        n = int(round(sim_s / w.dt))
        w.step(50)
        sched = realtime_scheduling(50)
        try:
            if sched.startswith("SCHED_FIFO") and len(cpus) > 1:
                os.sched_setaffinity(0, {max(cpus)})
            t0 = time.perf_counter()
            w.step(n)
            dt = time.perf_counter() - t0
        finally:
            restore_scheduling(cpus)
        return n * w.dt / dt, sched


def handoff_round_trip(n: int = 2000, fifo: bool = True) -> float:
    """Wall seconds per virtual-time instant: a firmware that only sleeps 1 us, n times,
    under ``Lockstep`` with an idle bus (the floor of one firmware <-> bench hand-off),
    at the run's scheduling (``fifo``: this process at SCHED_FIFO 50 and the firmware at
    49 when permitted, both on one CPU, as ``merbench run --clock lockstep`` places the
    bus process and the firmware; no spinning, as there)."""
    import os

    from firmware_bridge.timing import realtime_scheduling

    from firmware_bridge.bus import Bus
    from firmware_bridge.engine import BusEngine
    from firmware_bridge.transports import open_transport
    from firmware_bridge.vtime.channel import LOCKSTEP, Channel
    from firmware_bridge.vtime.lockstep import Lockstep

    tr = open_transport("pty://")
    bus = Bus(tr, BusEngine([], time.monotonic), timing="fast")
    from bench.run.lockstep_clock import SPIN_NS

    ch = Channel(LOCKSTEP, port=tr.slave_path, spin_ns=SPIN_NS)
    ls = Lockstep(ch, bus)
    code = f"import time\nfor _ in range({n}): time.sleep(1e-6)\n"
    rt = fifo and realtime_scheduling(50).startswith("SCHED_FIFO")
    p = subprocess.Popen([sys.executable, "-c", code], env={**os.environ, **ch.env()})
    cpus = os.sched_getaffinity(0)
    if rt:
        os.sched_setscheduler(p.pid, os.SCHED_FIFO, os.sched_param(49))
        one = {max(cpus)}
        os.sched_setaffinity(0, one)
        os.sched_setaffinity(p.pid, one)
    ls.run_until(1)                      # start-up, until the first sleep
    t0, e0 = time.perf_counter(), ls.events
    while p.poll() is None and ls.events - e0 < n - 10:
        ls.run_until(ls.now + 1_000)
    dt, k = time.perf_counter() - t0, ls.events - e0
    ch.close()                           # the rest of its sleeps on real time
    p.wait()
    if rt:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.sched_setaffinity(0, cpus)
    bus.close()
    return dt / max(k, 1)


def run(clock: str, duration: float, out: Path) -> dict:
    """One ``merbench run`` under ``clock``; ``CLOCK@DIR`` runs it from the checkout
    ``DIR`` instead (its shim built in place: ``python setup.py build_ext --inplace``),
    to compare two versions of a clock in one benchmark run."""
    clock, _, tree = clock.partition("@")
    env = None
    if tree:
        import os

        env = {**os.environ, "PYTHONPATH": str(Path(tree).resolve())}
    argv = [sys.executable, "-m", "bench.cli", "run", "--clock", clock, "--robot", ROBOT,
            "--terrain", TERRAIN, "--seed", str(SEED), "--duration", str(duration),
            "--distance", "0", "--no-edge-stop", "--out", str(out), "--quiet"]
    p = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=tree or None)
    if not (out / "summary.json").exists():
        raise SystemExit(f"{clock}: no summary (exit {p.returncode}): {p.stderr[-800:]}")
    s = json.loads((out / "summary.json").read_text())
    m = RATE.search((out / "firmware.log").read_text())
    s["achieved_hz"], s["requested_hz"] = (float(m[1]), float(m[2])) if m else (None, None)
    s["exit"] = p.returncode
    return s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="sim s per clock (default 60)")
    ap.add_argument("--clocks", default="lockstep,wall,scaled:0.5,scaled:2")
    ap.add_argument("--no-floor", action="store_true", help="skip the machine's floor")
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs of each clock; the rows are each clock's median-speed run")
    args = ap.parse_args()
    clocks = args.clocks.split(",")

    print(f"bare world stepping ({ROBOT} on {TERRAIN}, 10 s of sim) ...", flush=True)
    bare, bare_sched = bare_stepping(10.0)
    handoff, handoff_normal = handoff_round_trip(), handoff_round_trip(fifo=False)
    res, speeds = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):
            for c in clocks:
                print(f"{c}: {args.duration:g} s of sim (run {r + 1} of {args.repeat}) ...",
                      flush=True)
                s = run(c, args.duration, Path(tmp) / f"{c.replace(':', '_').replace('/', '_')}-{r}")
                speeds.setdefault(c, []).append((s["sim_time_s"] / s["wall_time_s"], r, s))
    for c, runs in speeds.items():          # the median-speed run of each clock
        runs.sort(key=lambda x: x[0])
        res[c] = runs[(len(runs) - 1) // 2][2]
    floor = None
    paced = [c for c in clocks if not c.startswith("lockstep")]
    if paced and not args.no_floor:
        ref = res.get("wall") or res[paced[0]]
        steps = max(ref["physics_steps"], 1)
        work = ref["cpu"]["bench_s"] / steps
        print(f"machine floor: a 2 ms loop, {work * 1e3:.2f} ms of work a period, "
              f"{args.duration:g} s ...", flush=True)
        floor = platform_floor(args.duration, work, 50)

    print(f"\nbare world stepping: {bare:.2f} sim s per wall s ({bare_sched})")
    if floor:
        print(f"machine floor: {floor['over_2ms']} overruns (> 2 ms) in {floor['periods']} "
              f"periods, p99 {floor['p99']:.2f} ms, max {floor['max']:.1f} ms ({floor['scheduler']})")
    head = (f"{'clock':<11} {'sim s/wall s':>12} {'x bare':>7} {'overruns':>9} {'x floor':>8} "
            f"{'fw rate Hz':>10} {'rate err':>9} {'distance':>9} {'CPU world':>9} "
            f"{'bus':>5} {'firmware':>8} {'exit':>4}")
    print(head)
    print("-" * len(head))
    for c, s in res.items():
        speed = s["sim_time_s"] / s["wall_time_s"]
        over = s["overruns"]
        xf = "" if c.startswith("lockstep") or not floor else f"{over / max(floor['over_2ms'], 1):.1f}"
        hz = s["achieved_hz"]
        err = "" if hz is None else f"{100 * (hz - s['requested_hz']) / s['requested_hz']:+.3f}%"
        cpu = s["cpu"]
        fw = cpu.get("firmware_fraction")
        print(f"{c:<11} {speed:>12.2f} {speed / bare:>7.2f} {over:>9} {xf:>8} "
              f"{'' if hz is None else f'{hz:.2f}':>10} {err:>9} {100 * s['distance_m']:>7.1f}cm "
              f"{cpu['bench_fraction']:>9.2f} {cpu['bus_fraction'] or 0:>5.2f} "
              f"{'' if fw is None else f'{fw:.2f}':>8} {s['exit']:>4}")
    if args.repeat > 1:
        print("speeds of every run (sim s / wall s): " + "; ".join(
            f"{c} {', '.join(f'{v:.2f}' for v, _, _ in runs)}" for c, runs in speeds.items()))
    for c, s in res.items():
        if "kept_pace" in s:
            print(f"{c}: kept pace {s['kept_pace']}, achieved {s['achieved_scale']:g} x wall, "
                  f"firmware's clock {s['firmware_ahead_s']:.2f} s ahead of sim at the end, "
                  f"{s['resyncs']} resyncs, {s['lost_time_s']} s of wall given up")
    for c, s in res.items():
        if not c.startswith("lockstep"):
            continue
        speed = s["sim_time_s"] / s["wall_time_s"]
        print(f"\n{c}: {speed:.2f} x real time (target >= 2.5), {speed / bare:.2f} of bare "
              f"stepping (target >= 0.5); shim: {s.get('shim', {})}")
        # CPU per sim s of each side: taking turns, a sim s costs their sum; pipelined
        # (the world on one CPU, the bus and the firmware on the other), their max
        sim = max(s["sim_time_s"], 1e-9)
        cpu = s["cpu"]
        world, bus, fw = (cpu["bench_s"] / sim, (cpu.get("bus_s") or 0) / sim,
                          (cpu["firmware_s"] or 0) / sim)
        bound = max(world, bus + fw) if s.get("pipelined") else world + bus + fw
        how = "pipelined: max(world, bus + firmware)" if s.get("pipelined") else \
            "taking turns: world + firmware"
        print(f"{c} CPU per sim s: world {world:.2f} s, bus {bus:.2f} s, firmware {fw:.2f} s; "
              f"{how} = {bound:.2f} s, so at most {1 / bound:.2f} x real time on an idle "
              f"machine ({1 / bound / bare:.2f} of bare stepping); bare stepping alone is "
              f"{1 / bare:.2f} s a sim s")
        per_s = s.get("firmware_instants", 0) / sim
        print(f"{c} hand-off floor (firmware blocks, bench wakes it, no bus, no world): "
              f"{handoff * 1e6:.0f} us of wall at SCHED_FIFO when permitted "
              f"({handoff_normal * 1e6:.0f} us at normal priority); {per_s:.0f} instants per "
              f"sim s, so {handoff * per_s:.2f} wall s per sim s")
    print("(figures from one run on this machine; it may be shared: compare rows, not runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
