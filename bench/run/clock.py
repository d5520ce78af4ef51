"""The clock of a run: what happens next, and when.

A run's clock owns time. The run loop (``bench.run.loop``) asks it for the next physics
step (``next_step``) and does nothing else between steps; how the wait is spent is the
clock's business. The contract, which every clock keeps (docs/contracts.md, "The
clock"):

1. **Firmware launch** (``firmware_env``): environment added to the firmware's own
   (e.g. ``LD_PRELOAD`` and the path of a control channel). Called once, after
   ``bind`` and before the firmware starts; the wall clock adds nothing.
2. **What happens next** (``next_step``): return when the next physics step may be
   taken, as a ``Tick``. The wall clock waits for the step's wall deadline (the bus
   serves meanwhile, in its own process, or in this one inside the wait when
   ``bus_in_world`` is true). A virtual-time clock instead lets the firmware run until
   every thread is blocked and jumps to the next event (a firmware wake-up, a bus reply
   falling due, a physics step, a mocap or MAVLink frame), returning when that event
   is a physics step. Frames are produced by the recorders at step boundaries, so a
   clock that stops at every step stops at every frame too.
3. **Time sources** (``bus_process_args``, ``bus_time``): the bus's reply timing runs on
   the time the clock gives it: arguments for a bus in its own process, a callable for
   one in the world's process. The devices (Realtime Tick, Bus Watchdog) always keep
   sim time, which the seam (or the world) carries.
4. **Where the bus runs** (``bus_in_world``): False, the bus in a process of its own
   (``firmware_bridge.bus_process``), joined to the world by the shared-memory seam;
   True, in the world's process, served by the clock while it waits.
5. **Cadence** (``Tick.poll``): whether the loop checks its stop rules and device
   events at this step. The wall clock says so every ``POLL_S`` of wall time; a
   virtual-time clock should use sim time, so that where a run stops does not depend on
   the machine.
6. **Its part of the summary** (``summary``): steps, and for a clock paced by the wall,
   lateness and overruns; the keys are the run summary's (``bench.run.summary``).

Life cycle: ``bind(world, bus)`` once the world and the bus exist (before the bus
serves), ``firmware_env()``, ``start(wall0)`` just before the first step, then
``next_step()`` for every step until the run ends, ``close()`` once (idempotent).
"""

from __future__ import annotations

import select
import time
from abc import ABC, abstractmethod
from array import array
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from firmware_bridge.errors import MerbenchError
from firmware_bridge.quantiles import Quantiles

from ..pacer import Pacer

POLL_S = 0.05               # stop rules and device events, s of wall time (20 Hz)
OVERRUN_S = 0.002           # a step started later than this is an overrun, s
MAX_LAG_S = 0.25            # further behind than this, the wall clock gives time up, s
LATE_LIMIT_S = 2 * MAX_LAG_S  # step lateness beyond this is rare (a resync follows): kept exactly


@dataclass(frozen=True)
class Tick:
    """One physics step the clock lets the loop take.

    Attributes:
        wall: monotonic wall time at which the step starts, s.
        late: how late it starts against the clock's schedule, s (0 when not paced).
        overrun: it started more than the clock's overrun threshold late.
        overruns: overruns so far, this one included.
        resync: the clock gave up lost time before this step.
        poll: the loop should check stop rules and device events now (contract 5).
    """

    wall: float
    late: float = 0.0
    overrun: bool = False
    overruns: int = 0
    resync: bool = False
    poll: bool = False


class Clock(ABC):
    """The interface every run clock implements; see the module docstring."""

    #: the name ``--clock`` takes
    name: str = ""
    #: contract 4: True, the bus is served in the world's process by ``next_step``
    bus_in_world: bool = False
    #: the firmware runs under the preloaded virtual-time shim (so it must be able to
    #: take one: ``firmware_bridge.vtime.elf``)
    preloads: bool = False
    #: wall-clock fields in the logs (truth.csv's wall_time, the capture's start date);
    #: False for a clock whose runs must be identical
    wall_in_logs: bool = True

    def bind(self, world: Any, bus: Any) -> None:
        """The run's world (``bench.world.World``) and bus (a ``BusProcess``, or an
        in-process ``firmware_bridge.bus.Bus`` when ``bus_in_world``), before serving."""
        self.world, self.bus = world, bus

    def firmware_env(self) -> dict[str, str]:
        """Contract 1: environment variables to add to the firmware's launch."""
        return {}

    def bus_process_args(self) -> list[str]:
        """Contract 3: extra arguments for ``python -m firmware_bridge.bus_process``."""
        return []

    def bus_serve_options(self, seam: Any) -> dict[str, Any]:
        """Contract 3: additions to the serve message of a bus in its own process, given
        the world's seam (``firmware_bridge.bus_process``; lockstep's host lives there)."""
        return {}

    def bus_time(self) -> Callable[[], float]:
        """Contract 3: the time (s) a bus in the world's process schedules replies on."""
        return time.monotonic

    @abstractmethod
    def start(self, wall0: float) -> None:
        """The first step is due now; ``wall0`` is ``time.monotonic()`` at the start."""

    @abstractmethod
    def next_step(self) -> Tick:
        """Contract 2: return when the next physics step may be taken."""

    @abstractmethod
    def summary(self) -> dict[str, Any]:
        """Contract 6: the clock's part of the run summary."""

    def live(self) -> dict[str, Any]:
        """The few figures of the live summary (cheap: called every 0.5 s)."""
        return {}

    def take_events(self) -> list[dict[str, Any]]:
        """Events the clock has to report since the last call, each ``{"kind": ...,
        **fields}`` (the loop writes them to the event log at its poll cadence)."""
        return []

    def firmware_started(self, pid: int) -> None:
        """The run started its firmware as child process ``pid``."""

    def terminate_firmware(self, firmware: Any) -> None:
        """Ask the firmware (a ``FirmwareProcess``) to stop: SIGTERM. A virtual-time
        clock sends it at one virtual instant."""
        firmware.terminate()

    def firmware_code(self, firmware: Any) -> int | None:
        """The firmware's (a ``FirmwareProcess``) exit code once this clock has seen it
        exit, else None. A virtual-time clock sees it at the instant it happened in
        virtual time, the same in every run, not whenever the kernel reaped it."""
        return firmware.poll()

    def shutdown_over(self, since_wall: float, since_sim: float, now_sim: float,
                      grace_s: float) -> bool:
        """Whether a firmware told to stop at ``since_wall`` (monotonic s) and sim time
        ``since_sim`` has had its ``grace_s``: of wall time here, of virtual time under a
        clock whose runs must be identical."""
        return time.monotonic() - since_wall > grace_s

    def count_datagrams(self, sent: Callable[[], int]) -> None:
        """``sent()``: UDP datagrams the bench has sent the firmware so far (MAVLink)."""

    def announce(self, port: str, run_dir: Path) -> list[str]:
        """``merbench serve``: tell a hand-run firmware how to join the clock; lines to
        print (none for the wall clock: any firmware just opens the port)."""
        return []

    def leftovers(self) -> list[Path]:
        """Files the clock made that a killed run would leave (``bench.run.reaper``
        removes them); valid after ``bind``."""
        return []

    def release(self) -> None:
        """The firmware hung: let it run on real time from now on (so it can be stopped)."""

    def close(self) -> None:
        """Release what the clock holds (idempotent)."""


class WallClock(Clock):
    """Sim time kept on wall time: step ``k`` is due ``k * dt`` after the start.

    A step started more than ``overrun_s`` after its deadline is an overrun; the loop
    then steps back to back until it is on time again, and gives the time up (a resync)
    once it is more than ``max_lag_s`` behind (``bench.pacer.Pacer``).

    Args:
        realtime: False runs free (every step due at once, nothing late).
        bus_in_world: serve the bus in this process while waiting (contract 4).
    """

    name = "wall"

    def __init__(self, realtime: bool = True, bus_in_world: bool = False,
                 overrun_s: float = OVERRUN_S, max_lag_s: float = MAX_LAG_S):
        self.realtime = realtime
        self.bus_in_world = bus_in_world
        self.overrun_s = overrun_s
        self.max_lag_s = max_lag_s
        self.pacer: Pacer | None = None
        self._late = StepLateness()

    def bind(self, world: Any, bus: Any) -> None:
        super().bind(world, bus)
        self.pacer = Pacer(world.dt, realtime=self.realtime, tolerance=self.overrun_s,
                           max_lag=self.max_lag_s)

    def start(self, wall0: float) -> None:
        self.pacer.start(wall0)
        self._next_poll = wall0

    def next_step(self) -> Tick:
        pacer = self.pacer
        bus = self.bus if self.bus_in_world else None
        fds = [bus.fileno()] if bus is not None else []
        while True:
            now = time.monotonic()
            if bus is not None:
                bus.service(now)
            if pacer.due(now):
                break
            deadline = pacer.next_deadline()
            if bus is not None:
                wake = bus.next_wakeup()
                if wake is not None:
                    deadline = min(deadline, wake)
            wait = deadline - now
            if wait > 0 or fds:
                select.select(fds, [], [], max(wait, 0.0))   # µs resolution, timer slack set
        resyncs, overruns = pacer.resyncs, pacer.overruns
        late = pacer.mark_step(now)
        self._late.append(late)
        poll = now >= self._next_poll
        if poll:
            self._next_poll = now + POLL_S
        return Tick(wall=now, late=late, overrun=pacer.overruns != overruns,
                    overruns=pacer.overruns, resync=pacer.resyncs != resyncs, poll=poll)

    def summary(self) -> dict[str, Any]:
        p = self.pacer
        if p is None:
            return {}
        return paced_summary(p, self.overrun_s, self._late)

    def live(self) -> dict[str, Any]:
        p = self.pacer
        return {"overruns": p.overruns, "worst_lateness_ms": round(p.worst_lateness * 1e3, 3)}


class StepLateness:
    """Every step's lateness, counted in bounded memory (``Quantiles`` at 1 us; beyond
    ``LATE_LIMIT_S`` kept exactly): an hour at 500 Hz kept step by step was 14 MiB.
    ``add`` only appends to a buffer, handed to the counts every ``BATCH`` steps, so the
    loop does not pay a numpy call a step."""

    BATCH = 4096
    THRESHOLDS_S = (0.001, 0.002)       # the summary's over_1ms and over_2ms

    def __init__(self):
        self._q = Quantiles(1e-6, LATE_LIMIT_S, thresholds=self.THRESHOLDS_S)
        self._buf = array("d")

    def _drain(self) -> None:
        if self._buf:
            self._q.add(np.frombuffer(self._buf, float))
            del self._buf[:]

    def append(self, late_s: float) -> None:
        """Count one step's lateness, s."""
        buf = self._buf
        buf.append(late_s)
        if len(buf) >= self.BATCH:
            self._drain()

    def summary_ms(self) -> dict[str, Any]:
        """How late steps started (ms): median, p99, max, and counts over 1 and 2 ms;
        {} before any step."""
        self._drain()
        q = self._q
        if not q.count:
            return {}
        return {"p50": round(q.percentile(50) * 1e3, 4), "p99": round(q.percentile(99) * 1e3, 4),
                "max": round(q.max() * 1e3, 3), "over_1ms": q.count_over(0.001),
                "over_2ms": q.count_over(0.002), "steps": q.count}


def paced_summary(p: Pacer, overrun_s: float, late: StepLateness) -> dict[str, Any]:
    """The summary part of a clock paced by ``p`` on the wall clock (steps, overruns over
    ``overrun_s`` s, and the steps' lateness ``late``)."""
    return {"physics_steps": p.steps, "overruns": p.overruns, "resyncs": p.resyncs,
            "lost_time_s": round(p.lost_time, 3),
            "overrun_threshold_ms": round(overrun_s * 1e3, 3),
            "step_lateness_ms": late.summary_ms(),
            "worst_lateness_ms": round(p.worst_lateness * 1e3, 3),
            "fell_behind_realtime": bool(p.overruns)}


def _no_cpu_scale(name: str, cpu_scale: float) -> None:
    if cpu_scale:
        raise MerbenchError(f"--cpu-scale needs --clock lockstep (not {name}): only virtual "
                            "time can charge the firmware's compute")


def _wall(arg: str, realtime: bool = True, cpu_scale: float = 0.0, serve: bool = False) -> Clock:
    if arg:
        raise MerbenchError(f"--clock wall:{arg}: the wall clock takes no argument")
    _no_cpu_scale("wall", cpu_scale)
    return WallClock(realtime=realtime)


def _scaled(arg: str, realtime: bool = True, cpu_scale: float = 0.0, serve: bool = False) -> Clock:
    from .scaled_clock import ScaledClock, check_scale

    try:
        k = float(arg)
    except ValueError:
        raise MerbenchError(f"--clock scaled:{arg}: K must be a number, e.g. scaled:0.5") from None
    _no_cpu_scale("scaled", cpu_scale)
    return ScaledClock(check_scale(k))


def _lockstep(arg: str, realtime: bool = True, cpu_scale: float = 0.0,
              serve: bool = False, watchdog_s: float | None = None) -> Clock:
    from .lockstep_clock import LockstepClock

    if arg:
        raise MerbenchError(f"--clock lockstep:{arg}: lockstep takes no argument "
                            "(its compute cost is --cpu-scale)")
    if watchdog_s is not None:
        return LockstepClock(cpu_scale=cpu_scale, serve=serve, watchdog_s=watchdog_s)
    return LockstepClock(cpu_scale=cpu_scale, serve=serve)


#: ``--clock`` name -> factory ``(argument after the colon, realtime, cpu_scale, serve)
#: -> Clock``; other clocks register here
CLOCKS: dict[str, Callable[..., Clock]] = {"wall": _wall, "scaled": _scaled,
                                           "lockstep": _lockstep}


def parse_clock(text: str, realtime: bool = True, cpu_scale: float = 0.0,
                serve: bool = False, watchdog_s: float | None = None) -> Clock:
    """The clock a ``--clock`` value names (``NAME`` or ``NAME:ARG``): ``wall``,
    ``scaled:K`` or ``lockstep`` (docs/clocks.md). ``cpu_scale``: lockstep's charge for
    the firmware's compute; ``serve``: for ``merbench serve`` (no firmware of its own);
    ``watchdog_s``: lockstep's wall-clock watchdog (None: its default).

    Raises:
        MerbenchError: an unknown clock or a bad argument, in one line.
    """
    name, _, arg = text.partition(":")
    factory = CLOCKS.get(name)
    if factory is None:
        raise MerbenchError(f"--clock {text}: unknown clock (known: wall, scaled:K, lockstep)")
    opts = {k: v for k, v in (("cpu_scale", cpu_scale), ("serve", serve),
                              ("watchdog_s", watchdog_s)) if v}
    if watchdog_s is not None and name != "lockstep":
        raise MerbenchError(f"--watchdog needs --clock lockstep (not {name})")
    return factory(arg, realtime=realtime, **opts)
