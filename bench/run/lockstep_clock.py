"""The lockstep clock: the firmware, the bus and the world in virtual time (docs/clocks.md).

The firmware runs under the preloaded shim (``firmware_bridge.vtime``); the bus is served
in the world's process. Step k of the world, from t = k dt to (k+1) dt, is taken once
every firmware and bus event before (k+1) dt has happened (``Lockstep.run_until``):
what the firmware reads at time t is the world at the last step at or before t, and
what it commands at t is taken by the servo update of the step that ends after t (the
step from k dt, the same one a wall-clock run would most likely give it). Nothing depends
on the machine, so two runs with the same seed and options are identical, and nothing
is ever late (no overruns, by construction).

The loop's poll cadence is sim time (every ``POLL_S``), so where a run stops does not
depend on the machine either. A firmware thread that runs ``watchdog_s`` of wall time
without blocking raises ``FirmwareHung`` from ``next_step``; the run then ``release``s
the firmware onto real time and stops it.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Callable

from firmware_bridge.errors import MerbenchError
from firmware_bridge.vtime.attach import (ATTACH_NAME, default_attach_file, remove_attach_file,
                                          write_attach_file)
from firmware_bridge.vtime.channel import DEFAULT_POLL_COST_NS, LOCKSTEP, Channel
from firmware_bridge.vtime.lockstep import DEFAULT_STARTUP_S, DEFAULT_WATCHDOG_S, Lockstep

from .clock import Clock, Tick

POLL_S = 0.05               # stop rules and device events, s of sim time


class LockstepClock(Clock):
    """Virtual time; see the module docstring.

    Args:
        poll_cost_ns: virtual ns per unblocked clock read or poll of the firmware.
        cpu_scale: charge each firmware thread's CPU time x this (0: compute is free).
        watchdog_s: wall seconds a firmware thread may run without blocking.
        startup_s: wall seconds for the firmware to start.
        serve: no firmware of the run's own (``merbench serve``): until one attaches
            (``merbench attach``), and after it exits, time follows the wall clock.
    """

    name = "lockstep"
    bus_in_world = True
    preloads = True
    wall_in_logs = False

    def __init__(self, poll_cost_ns: int = DEFAULT_POLL_COST_NS, cpu_scale: float = 0.0,
                 watchdog_s: float = DEFAULT_WATCHDOG_S,
                 startup_s: float = DEFAULT_STARTUP_S, serve: bool = False):
        if not cpu_scale >= 0:
            raise MerbenchError(f"--cpu-scale {cpu_scale:g}: must be 0 or more")
        self.poll_cost_ns, self.cpu_scale = int(poll_cost_ns), float(cpu_scale)
        self.watchdog_s, self.startup_s, self.serve = watchdog_s, startup_s, serve
        self._pids: list[int] = []
        self.channel: Channel | None = None
        self.lockstep: Lockstep | None = None
        self.released = False
        self._datagrams: Callable[[], int] = lambda: 0
        self._sent = 0
        self._attach_files: list[Path] = []
        self.steps = 0

    def bind(self, world: Any, bus: Any) -> None:
        super().bind(world, bus)
        slave = getattr(bus.transport, "slave_path", None)
        if slave is None:
            raise MerbenchError("--clock lockstep needs the bus on a pty (not --tcp): the "
                                "shim knows the firmware's serial port by its terminal")
        self.channel = Channel(LOCKSTEP, poll_cost_ns=self.poll_cost_ns,
                               cpu_scale=self.cpu_scale, port=slave)
        self._dt_ns = int(round(world.dt * 1e9))
        self._poll_every = max(1, int(round(POLL_S / world.dt)))

    def leftovers(self) -> list[Path]:
        return [self.channel.path] if self.channel is not None else []

    def firmware_env(self) -> dict[str, str]:
        return self.channel.env()

    def bus_time(self) -> Callable[[], float]:
        return lambda: self.lockstep.time() if self.lockstep is not None else 0.0

    def count_datagrams(self, sent: Callable[[], int]) -> None:
        self._datagrams = sent

    def firmware_started(self, pid: int) -> None:
        # its exit is awaited at the virtual instant its last thread ends, so every run
        # sees it at the same step
        self._pids.append(pid)

    def announce(self, port: str, run_dir: Path) -> list[str]:
        self._attach_files = [Path(run_dir) / ATTACH_NAME, default_attach_file()]
        write_attach_file(self.channel, port, self.name, self._attach_files)
        return ["the world waits in virtual time for a firmware: start it with",
                f"  merbench attach -- YOUR_FIRMWARE ... {{port}}",
                f"(attach file: {self._attach_files[0]})"]

    def start(self, wall0: float) -> None:
        self.scheduling = self._firmware_priority()
        self.lockstep = Lockstep(self.channel, self.bus.bus, watchdog_s=self.watchdog_s,
                                 startup_s=self.startup_s, pace_idle=self.serve)
        self.lockstep.pids = self._pids

    def _firmware_priority(self) -> str:
        """With the world at SCHED_FIFO (the run placed it), the firmware goes one below:
        the two never run at once, so neither delays the other, and a loaded machine
        (measured: a hand-off of 0.6 ms at normal priority, 0.05 ms at FIFO, at a load
        of 15 on 2 cores) no longer sets the pace. A firmware that spins is bounded by
        the watchdog."""
        try:
            reset = getattr(os, "SCHED_RESET_ON_FORK", 0)
            if os.sched_getscheduler(0) & ~reset != os.SCHED_FIFO:
                return "normal"
            prio = max(1, os.sched_getparam(0).sched_priority - 1)
            for pid in self._pids:
                os.sched_setscheduler(pid, os.SCHED_FIFO | reset, os.sched_param(prio))
            return f"SCHED_FIFO {prio}"
        except OSError:
            return "normal"

    def next_step(self) -> Tick:
        ls = self.lockstep
        target = (self.world.steps + 1) * self._dt_ns
        if self.released:
            # the firmware is back on real time: only the bus, at the world's pace
            ls.now = target
            ls.bus.service(target / 1e9)
            time.sleep(max(0.0, self.world.dt))
        else:
            n = self._datagrams()
            if n != self._sent:
                self.channel.add_datagrams(n - self._sent)
                self._sent = n
            # the step from k dt to (k+1) dt, once everything before (k+1) dt has happened
            ls.run_until(target)
        self.steps += 1
        return Tick(wall=time.monotonic(), poll=self.steps % self._poll_every == 0)

    def terminate_firmware(self, firmware: Any) -> None:
        """SIGTERM at the current virtual instant (all its threads blocked), waiting
        until its handler has run: the shutdown is the same in every run."""
        if self.lockstep is None or self.lockstep.exited or self.released:
            firmware.terminate()
        else:
            self.lockstep.signal(firmware.pid, firmware.terminate)

    def release(self) -> None:
        """Put the firmware back on real time (it hung, or the run is given up)."""
        self.released = True
        if self.channel is not None:
            self.channel.off()

    def summary(self) -> dict[str, Any]:
        if self.lockstep is None:
            return {"physics_steps": 0, "overruns": 0}
        return {"physics_steps": self.steps, "overruns": 0, "resyncs": 0,
                "firmware_scheduler": getattr(self, "scheduling", "normal"),
                "virtual_time_s": round(self.lockstep.time(), 6),
                "firmware_instants": self.lockstep.events,
                "poll_cost_ns": self.poll_cost_ns, "cpu_scale": self.cpu_scale,
                "shim": self.channel.stats()}

    def live(self) -> dict[str, Any]:
        return {"overruns": 0}

    def close(self) -> None:
        for p in self._attach_files:
            remove_attach_file(p, self.channel)
        if self.channel is not None:
            self.channel.close()
