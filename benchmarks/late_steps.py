"""Where the late steps come from: the default job under a paced clock, every step timed.

Runs ``merbench run`` in this process (the default job of ``benchmarks/clocks.py``:
mer_n6_point on rg017, the reference firmware in SISO mode at 100 Hz, wire timing, mocap
on) with the run loop instrumented, and for every physics step records: its deadline and
start (so its lateness), the time of each phase after it (servo update, the rest of
``World.step``, each recorder, the poll, the flush), the world thread's run-queue wait and
its voluntary and involuntary context switches and page faults over the step and the
wait before it (``/proc/self/task/TID/schedstat``, ``getrusage(RUSAGE_THREAD)``), the
garbage collections (``gc.callbacks``) and the live-summary thread's writes.

Late steps come in bursts (a run of consecutive steps over 2 ms: after one late step the
loop steps back to back until it is on time again). Each burst is put down to one cause,
found at its first step, the first that holds:

- **work:...**: the previous step's work ended more than 2 ms after this step's deadline:
  a garbage collection inside it (``gcN``), a major page fault (``fault``), the CPU taken
  from it (``preempted``: over 1 ms of run-queue wait; ``steal``: the host's), the thread
  blocked (``blocked:PHASE``: on the disk, a lock), else its largest phase (``mocap``...);
- **wait:...**: the step woke late: a collection in the wait (``gcN``), a fault, the CPU
  taken (``preempted``, ``steal``), the bus served in this process (``bus``: a service
  call over 1 ms), a ``select()`` that returned over 1 ms late (``oversleep``), a second
  block after the wake-up while the live-summary thread wrote (``gil``), else
  ``late-wake``.

It prints the late steps and bursts by cause, the collections, the phases' cost, and the
waits that blocked twice (the GIL).

    python benchmarks/late_steps.py [--clock wall] [--duration 30] [--csv steps.csv]
"""

from __future__ import annotations

import argparse
import gc
import os
import resource
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np

OVER_S = 0.002


class Probe:
    """Per-step records, appended by the instrumented loop."""

    def __init__(self):
        self.rows: list[tuple] = []
        self.gc: list[tuple[float, float, int]] = []    # (start, end, generation)
        self.live: list[tuple[float, float]] = []       # live-summary writes (start, end)
        self._gc_start = 0.0
        self.servo_s = 0.0
        self.tid = threading.get_native_id()
        self._stat = open("/proc/stat", "rb", buffering=0)
        self._cpu = b"cpu%d " % max(os.sched_getaffinity(0))
        self._sched = open(f"/proc/self/task/{self.tid}/schedstat", "rb", buffering=0)

    def on_gc(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._gc_start = time.monotonic()
        else:
            self.gc.append((self._gc_start, time.monotonic(), info["generation"]))

    def steal(self) -> float:
        """Steal time of the world's CPU so far, s (USER_HZ ticks: 10 ms resolution)."""
        self._stat.seek(0)
        for line in self._stat.read().split(b"\n"):
            if line.startswith(self._cpu):
                return int(line.split()[8]) / 100
        return 0.0

    def sched(self) -> tuple[int, int]:
        """(run time, run-queue wait) of the world's thread so far, ns."""
        self._sched.seek(0)
        run, wait, _ = self._sched.read().split()
        return int(run), int(wait)


def instrument(probe: Probe) -> None:
    """Patch the run loop, the world's servo update and the live-summary writer."""
    import bench.run_dir as run_dir
    from bench.run import loop as loop_mod
    from bench.world import World

    servo_update = World._servo_update

    def timed_servo_update(self):
        t = time.perf_counter()
        servo_update(self)
        probe.servo_s += time.perf_counter() - t

    World._servo_update = timed_servo_update

    write_atomic = run_dir.write_atomic

    def timed_write(*a, **k):
        t = time.monotonic()
        try:
            return write_atomic(*a, **k)
        finally:
            probe.live.append((t, time.monotonic()))

    run_dir.write_atomic = timed_write

    import select as select_mod
    import types

    from bench.run import clock as clock_mod, scaled_clock as scaled_mod

    real_select = select_mod.select

    def timed_select(r, w, x, timeout):
        t = time.monotonic()
        out = real_select(r, w, x, timeout)
        now = time.monotonic()
        probe.sel_over = max(probe.sel_over, now - t - timeout)
        return out

    clock_mod.select = scaled_mod.select = types.SimpleNamespace(select=timed_select)
    patched_bus = []

    def time_bus(bus):
        if bus is None or bus in patched_bus or not hasattr(bus, "service"):
            return
        service = bus.service

        def timed_service(now):
            t = time.perf_counter()
            try:
                return service(now)
            finally:
                d = time.perf_counter() - t
                probe.bus_s += d
                probe.bus_max = max(probe.bus_max, d)

        bus.service = timed_service
        patched_bus.append(bus)

    def run(self, until):
        clock, world, recorders = self.clock, self.world, self.recorders
        probe.recorders = [type(r).__name__ for r in recorders]
        wall_in_logs = clock.wall_in_logs
        next_flush = time.monotonic()
        mono, perf, rus = time.monotonic, time.perf_counter, resource.getrusage
        THREAD = resource.RUSAGE_THREAD
        prev_end = mono()
        pacer = getattr(clock, "pacer", None)
        time_bus(getattr(clock, "bus", None) if clock.bus_in_world else None)
        while True:
            probe.sel_over = probe.bus_s = probe.bus_max = 0.0
            r0 = rus(THREAD)
            s0 = probe.sched()
            deadline = pacer.next_deadline() if pacer is not None else float("nan")
            tick = clock.next_step()
            s1 = probe.sched()
            r1 = rus(THREAD)
            if tick.overrun and (tick.overruns <= 20 or tick.overruns % 100 == 0):
                self.emit("overrun", late_ms=round(tick.late * 1e3, 3), count=tick.overruns)
            if tick.resync:
                self.emit("resync", behind_s=round(tick.late, 3))
            probe.servo_s = 0.0
            a = perf()
            world.step()
            b = perf()
            t, wall = world.time, tick.wall - self.wall0 if wall_in_logs else None
            rec = []
            for r in recorders:
                c = perf()
                r.record(t, wall)
                rec.append(perf() - c)
            c = perf()
            stop = False
            if tick.poll:
                for ev in clock.take_events():
                    self.emit(ev.pop("kind"), **ev)
                self.on_poll()
                stop = until()
            d = perf()
            if not stop and tick.wall >= next_flush:
                next_flush = tick.wall + FLUSH_S
                self.on_flush()
            e = perf()
            end = mono()
            s2, r2 = probe.sched(), rus(THREAD)
            probe.rows.append((deadline, tick.wall, prev_end, end, tick.late,
                               probe.servo_s, b - a - probe.servo_s, *rec, d - c, e - d,
                               (s1[1] - s0[1]) * 1e-9, r1.ru_nivcsw - r0.ru_nivcsw,
                               r1.ru_nvcsw - r0.ru_nvcsw, r1.ru_majflt - r0.ru_majflt,
                               r1.ru_minflt - r0.ru_minflt,
                               (s2[1] - s1[1]) * 1e-9, r2.ru_nivcsw - r1.ru_nivcsw,
                               r2.ru_majflt - r1.ru_majflt, probe.steal(),
                               r2.ru_nvcsw - r1.ru_nvcsw, r2.ru_oublock - r1.ru_oublock,
                               probe.sel_over, probe.bus_s, probe.bus_max))
            prev_end = end
            if stop:
                return

    FLUSH_S = loop_mod.FLUSH_S
    loop_mod.RunLoop.run = run


def classify(rows: np.ndarray, names: list[str], probe: Probe) -> tuple[Counter, Counter]:
    """The cause of each burst of late steps (a run of consecutive steps over 2 ms),
    found at its first step (see the module docstring): bursts and late steps by cause."""
    col = {n: i for i, n in enumerate(names)}
    phases = [n for n in names if n.startswith("ph_")]
    gc_iv = np.array([(s, e) for s, e, g in probe.gc], float).reshape(-1, 2)
    gc_gen = np.array([g for _, _, g in probe.gc], int)
    live_iv = np.array(probe.live, float).reshape(-1, 2)
    late = rows[:, col["late"]] > OVER_S
    bursts, steps = Counter(), Counter()
    k = 1
    while k < len(rows):
        if not late[k]:
            k += 1
            continue
        n = 1
        while k + n < len(rows) and late[k + n]:
            n += 1
        r, p = rows[k], rows[k - 1]
        deadline, start, prev_end = r[col["deadline"]], r[col["start"]], r[col["prev_end"]]
        after = max(deadline, prev_end)
        stolen = rows[min(k + n, len(rows) - 1), col["steal_s"]] - rows[k - 2 if k > 1 else 0,
                                                                        col["steal_s"]]
        if prev_end > deadline + OVER_S:
            # the previous step's work ran past this deadline: a collection inside it, the
            # CPU taken from it, or its largest phase
            inside = ((gc_iv[:, 0] < prev_end) & (gc_iv[:, 1] > p[col["start"]])
                      if len(gc_iv) else np.zeros(0, bool))
            if inside.any() and (gc_iv[inside, 1] - gc_iv[inside, 0]).sum() > OVER_S:
                cause = f"work:gc{gc_gen[inside].max()}"
            elif p[col["work_majflt"]] > 0:
                cause = "work:fault"
            elif p[col["work_rq_wait_s"]] > 0.001:
                cause = "work:preempted"
            elif stolen > 0:
                cause = "work:steal"
            elif p[col["work_nvcsw"]] > 0:
                # the step's thread blocked (on the disk, a lock, the GIL) in its largest phase
                cause = "work:blocked:" + max(phases, key=lambda m: p[col[m]])[3:]
            else:
                cause = "work:" + max(phases, key=lambda m: p[col[m]])[3:]
        else:
            hit = ((gc_iv[:, 0] < start) & (gc_iv[:, 1] > prev_end)
                   if len(gc_iv) else np.zeros(0, bool))
            in_live = ((live_iv[:, 0] < start) & (live_iv[:, 1] > after)
                       if len(live_iv) else np.zeros(0, bool))
            if hit.any():
                cause = f"wait:gc{gc_gen[hit].max()}"
            elif r[col["majflt"]] > 0:
                cause = "wait:fault"
            elif r[col["rq_wait_s"]] > 0.001:
                cause = "wait:preempted"
            elif stolen > 0:
                cause = "wait:steal"
            elif r[col["bus_max_s"]] > OVER_S / 2:
                cause = "wait:bus"        # serving the bus in this process took the time
            elif r[col["select_over_s"]] > OVER_S / 2:
                cause = "wait:oversleep"  # a select() returned late, not runnable-and-waiting
            elif r[col["nvcsw"]] > 1 and in_live.any():
                cause = "wait:gil"        # blocked again after the wake-up, the writer busy
            elif r[col["nvcsw"]] > 1:
                cause = "wait:blocked"
            else:
                cause = "wait:late-wake"  # the timer fired late, or the CPU was elsewhere
        bursts[cause] += 1
        steps[cause] += n
        k += n
    return bursts, steps


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clock", default="wall")
    ap.add_argument("--duration", type=float, default=30.0, help="sim s (default 30)")
    ap.add_argument("--csv", type=Path, help="write every step's record here")
    ap.add_argument("--no-mocap", action="store_true")
    ap.add_argument("--switch-interval", type=float,
                    help="sys.setswitchinterval for the run, s (Python's default 0.005)")
    ap.add_argument("--rt-priority", type=int, default=50,
                    help="the world's SCHED_FIFO priority (the bus's is one above)")
    args = ap.parse_args()

    if args.switch_interval:
        sys.setswitchinterval(args.switch_interval)
    probe = Probe()
    gc.callbacks.append(probe.on_gc)
    instrument(probe)
    from bench.cli import main as cli

    with tempfile.TemporaryDirectory() as tmp:
        argv = ["run", "--clock", args.clock, "--robot", "mer_n6_point", "--terrain", "rg017",
                "--seed", "0", "--duration", str(args.duration), "--distance", "0",
                "--no-edge-stop", "--out", str(Path(tmp) / "run"), "--quiet"]
        argv += ["--rt-priority", str(args.rt_priority)]
        if args.no_mocap:
            argv.append("--no-mocap")
        code = cli(argv)
        import json
        summary = json.loads((Path(tmp) / "run" / "summary.json").read_text())

    n_rec = len(probe.rows[0]) - 23 if probe.rows else 0
    rec_names = [f"ph_rec_{n.removesuffix('Recorder').lower()}" for n in probe.recorders][:n_rec]
    names = (["deadline", "start", "prev_end", "end", "late", "ph_servo", "ph_physics"]
             + rec_names + ["ph_poll", "ph_flush", "rq_wait_s", "nivcsw", "nvcsw", "majflt",
                            "minflt", "work_rq_wait_s", "work_nivcsw", "work_majflt",
                            "steal_s", "work_nvcsw", "work_oublock", "select_over_s",
                            "bus_s", "bus_max_s"])
    rows = np.array(probe.rows, float)
    if args.csv:
        import pandas as pd
        pd.DataFrame(rows, columns=names).to_csv(args.csv, index=False)
    t0, t1 = rows[0, names.index("start")], rows[-1, names.index("end")]
    probe.gc = [g for g in probe.gc if g[1] > t0 and g[0] < t1]     # the loop's only
    bursts, steps = classify(rows, names, probe)
    late = rows[:, names.index("late")] * 1e3
    print(f"exit {code}; {len(rows)} steps, {int((late > 2).sum())} over 2 ms, p99 "
          f"{np.percentile(late, 99):.2f} ms, max {late.max():.1f} ms; scheduler "
          f"{summary.get('scheduler')}; load average {os.getloadavg()[0]:.1f}")
    print("late steps by the cause of their burst (bursts): " + ", ".join(
        f"{c} {n} ({bursts[c]})" for c, n in steps.most_common()))
    g = Counter(gen for _, _, gen in probe.gc)
    gdur = {gen: max((e - s for s, e, gg in probe.gc if gg == gen), default=0) for gen in g}
    print("collections in the loop: " + ", ".join(
        f"gen {gen}: {n} (longest {gdur[gen] * 1e3:.2f} ms)" for gen, n in sorted(g.items())))
    late_gc = [g for g in probe.gc if g[2] == 2]
    print(f"gen-2 collections in the loop: {len(late_gc)}, "
          f"{sum(e - s for s, e, _ in late_gc) * 1e3:.1f} ms in all")
    print(f"live-summary writes: {len(probe.live)}, longest "
          f"{max((e - s for s, e in probe.live), default=0) * 1e3:.1f} ms")
    # a wait that blocked twice (the select, then a futex: the GIL) and how late it woke
    c = {n: i for i, n in enumerate(names)}
    twice = rows[:, c["nvcsw"]] >= 2
    woke = (rows[:, c["start"]] - np.maximum(rows[:, c["deadline"]], rows[:, c["prev_end"]])) * 1e3
    print(f"waits that blocked twice: {int(twice.sum())}, woke late by p50 "
          f"{np.median(woke[twice]) if twice.any() else 0:.3f} ms, max "
          f"{woke[twice].max() if twice.any() else 0:.2f} ms, {int((woke[twice] > 2).sum())} "
          f"over 2 ms; the others p50 {np.median(woke[~twice]):.3f} ms "
          f"(switch interval {sys.getswitchinterval() * 1e3:g} ms)")
    ph = [n for n in names if n.startswith("ph_")]
    print("phase means / p99 / max (ms): " + "; ".join(
        f"{n[3:]} {rows[:, names.index(n)].mean() * 1e3:.3f}/"
        f"{np.percentile(rows[:, names.index(n)], 99) * 1e3:.2f}/"
        f"{rows[:, names.index(n)].max() * 1e3:.1f}" for n in ph))
    return 0


if __name__ == "__main__":
    sys.exit(main())
