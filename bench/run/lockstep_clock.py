"""The lockstep clock: the firmware, the bus and the world in virtual time (docs/clocks.md).

Pipelined (``firmware_bridge.vtime.pipeline``): the firmware runs under the preloaded
shim; its host, the lockstep of virtual time, lives in the bus process beside the bus
and its devices. At the boundary W = k dt of step k the world sends the host the state
at W and receives the commands the firmware had given by W; then the world computes
the step from W to W + dt on its CPU while the host runs the firmware's and the bus's
instants in [W, W + dt) on another, against the state at W. What the firmware reads at
time t is the world at the last step at or before t, and what it commands at t is taken
by the servo update of the step that starts at the next boundary after t. Nothing
depends on the machine, so two runs with the same seed and options are identical, and
nothing is ever late (no overruns, by construction).

The loop's poll cadence is sim time (every ``POLL_S``), so where a run stops does not
depend on the machine either. A firmware thread that runs ``watchdog_s`` of wall time
without blocking raises ``FirmwareHung`` from ``next_step``; the run then ``release``s
the firmware onto real time and stops it.
"""

from __future__ import annotations

import os
import socket
import stat
import time
from pathlib import Path
from typing import Any, Callable

from firmware_bridge.errors import MerbenchError
from firmware_bridge.shared_io import SharedSeam
from firmware_bridge.vtime import pipeline
from firmware_bridge.vtime.attach import (ATTACH_NAME, default_attach_file, remove_attach_file,
                                          write_attach_file)
from firmware_bridge.vtime.channel import DEFAULT_POLL_COST_NS, LOCKSTEP, Channel, check_shim
from firmware_bridge.vtime.lockstep import (DEFAULT_STARTUP_S, DEFAULT_WATCHDOG_S, FirmwareHung,
                                            await_exit)

from .clock import Clock, Tick

POLL_S = 0.05               # stop rules and device events, s of sim time
#: Wall ns the host and the firmware spin before they sleep: none, as they share a CPU
#: (the world has the other); a spin would only delay the side it waits for.
SPIN_NS = 0


class LockstepClock(Clock):
    """Virtual time, pipelined; see the module docstring.

    Args:
        poll_cost_ns: virtual ns per unblocked clock read or poll of the firmware.
        cpu_scale: charge each firmware thread's CPU time x this (0: compute is free).
        watchdog_s: wall seconds a firmware thread may run without blocking.
        startup_s: wall seconds for the firmware to start.
        serve: no firmware of the run's own (``merbench serve``): until one attaches
            (``merbench attach``), and after it exits, time follows the wall clock.
    """

    name = "lockstep"
    bus_in_world = False
    preloads = True
    wall_in_logs = False

    def __init__(self, poll_cost_ns: int = DEFAULT_POLL_COST_NS, cpu_scale: float = 0.0,
                 watchdog_s: float = DEFAULT_WATCHDOG_S,
                 startup_s: float = DEFAULT_STARTUP_S, serve: bool = False):
        if not cpu_scale >= 0:
            raise MerbenchError(f"--cpu-scale {cpu_scale:g}: must be 0 or more")
        check_shim()                # a missing or stale build: one line, nothing written
        self.poll_cost_ns, self.cpu_scale = int(poll_cost_ns), float(cpu_scale)
        self.watchdog_s, self.startup_s, self.serve = watchdog_s, startup_s, serve
        self._pids: list[int] = []
        self.channel: Channel | None = None
        self.released = False
        self._datagrams: Callable[[], int] = lambda: 0
        self._sent = 0
        self._attach_files: list[Path] = []
        self._controls: list[dict[str, Any]] = []
        self._listener: socket.socket | None = None
        self._sock: socket.socket | None = None
        self._host_seam: SharedSeam | None = None
        self._last: pipeline.Interval | None = None
        self._flags = b""
        self._exited = False
        self._host_gone = False
        self.steps = 0

    def bind(self, world: Any, bus: Any) -> None:
        super().bind(world, bus)
        try:
            is_pty = stat.S_ISCHR(os.stat(bus.port).st_mode)
        except OSError:
            is_pty = False
        if not is_pty:
            raise MerbenchError("--clock lockstep needs the bus on a pty (not --tcp): the "
                                "shim knows the firmware's serial port by its terminal")
        self.channel = Channel(LOCKSTEP, poll_cost_ns=self.poll_cost_ns,
                               cpu_scale=self.cpu_scale, port=bus.port, spin_ns=SPIN_NS)
        self._dt_ns = int(round(world.dt * 1e9))
        self._poll_every = max(1, int(round(POLL_S / world.dt)))
        self._listener, self._name = pipeline.listener()
        self._host_seam = SharedSeam.create(len(world.joint_names))
        bus.route = self._controls.append       # faults: at a step boundary

    def bus_serve_options(self, seam: Any) -> dict[str, Any]:
        self.seam = seam
        return {"seam": str(self._host_seam.path),     # the host's own seam
                "lockstep": {"channel": str(self.channel.path), "socket": self._name,
                             "dt_ns": self._dt_ns, "watchdog_s": self.watchdog_s,
                             "startup_s": self.startup_s, "pace_idle": self.serve}}

    def leftovers(self) -> list[Path]:
        return [p for p in (self.channel.path if self.channel is not None else None,
                            self._host_seam.path if self._host_seam is not None else None)
                if p is not None]

    def firmware_env(self) -> dict[str, str]:
        return self.channel.env()

    def count_datagrams(self, sent: Callable[[], int]) -> None:
        self._datagrams = sent

    def firmware_started(self, pid: int) -> None:
        # the host awaits its exit at the virtual instant its last thread ends, and the
        # world at the next boundary, so every run sees it at the same step
        self._pids.append(pid)

    def announce(self, port: str, run_dir: Path) -> list[str]:
        self._attach_files = [Path(run_dir) / ATTACH_NAME, default_attach_file()]
        write_attach_file(self.channel, port, self.name, self._attach_files)
        return ["the world waits in virtual time for a firmware: start it with",
                f"  merbench attach -- YOUR_FIRMWARE ... {{port}}",
                f"(attach file: {self._attach_files[0]})"]

    def start(self, wall0: float) -> None:
        self._listener.settimeout(30.0)
        try:
            self._sock, _ = self._listener.accept()
        except OSError as e:
            raise MerbenchError(f"lockstep: the bus process did not connect ({e})") from None
        self._sock.settimeout(None)
        self._listener.close()
        self._listener = None
        self._host_seam.close()                 # both mapped it: the file can go
        self._host_seam = None
        self._controls.insert(0, {"pids": list(self._pids)})
        self.scheduling = self._firmware_priority()

    def _firmware_priority(self) -> str:
        """With the world at SCHED_FIFO (the run placed it), the firmware goes below the
        bus process, on the bus's CPUs: the host and the firmware take turns there (so
        neither delays the other) while the world steps on its own CPU, and a loaded
        machine no longer sets the pace (measured: a hand-off of 0.6 ms at normal
        priority, 0.05 ms at FIFO, at a load of 15 on 2 cores). A firmware that spins is
        bounded by the watchdog."""
        try:
            reset = getattr(os, "SCHED_RESET_ON_FORK", 0)
            if os.sched_getscheduler(0) & ~reset != os.SCHED_FIFO:
                return "normal"
            prio = max(1, os.sched_getparam(0).sched_priority - 1)
            mine, theirs = os.sched_getaffinity(0), os.sched_getaffinity(self.bus.pid)
            for pid in self._pids:
                os.sched_setscheduler(pid, os.SCHED_FIFO | reset, os.sched_param(prio))
                if not mine & theirs:
                    os.sched_setaffinity(pid, theirs)
            where = f", on CPU {','.join(map(str, sorted(theirs)))}" if not mine & theirs else ""
            return f"SCHED_FIFO {prio}{where}"
        except OSError:
            return "normal"

    def next_step(self) -> Tick:
        """The boundary W = k dt: the state at W to the host, the commands given by W
        from it; the host then runs [W, W + dt) while the world steps."""
        self.steps += 1
        tick = Tick(wall=time.monotonic(), poll=self.steps % self._poll_every == 0)
        if self._host_gone:
            return Tick(wall=tick.wall, poll=True)  # the stop rules see the bus gone
        n = self._datagrams()
        msg = pipeline.to_host(self.world.steps, self.seam.snapshot(), n - self._sent,
                               self._controls)
        self._sent = n
        self._controls.clear()
        try:
            self._sock.send(msg)
        except OSError:
            self._host_gone = True
            return Tick(wall=tick.wall, poll=True)
        data = pipeline.receive(self._sock)
        if data is None:
            self._host_gone = True
            return Tick(wall=tick.wall, poll=True)
        iv = self._last = pipeline.Interval(data, self.seam.slots)
        seam = self.seam
        for slot, values in iv.commands:
            seam.publish_command_values(slot, values)
        if iv.flags != self._flags:             # rarely: a Bus Watchdog expired or cleared
            self._flags = iv.flags
            for k, f in enumerate(iv.flags):
                seam.set_watchdog_expired(k, bool(f))
        seam.set_bus_counts(*iv.counts)
        if iv.firmware == pipeline.EXITED and not self._exited:
            self._exited = True
            for pid in self._pids:               # its exit is seen at this boundary
                await_exit(pid)
        elif iv.firmware == pipeline.HUNG and not self.released:
            raise FirmwareHung(iv.notes.get("hung", "the firmware hung"))
        if "disk_full" in iv.notes:               # the bus's capture could not grow
            raise OSError(*iv.notes["disk_full"])
        return Tick(wall=time.monotonic(), poll=tick.poll)

    def terminate_firmware(self, firmware: Any) -> None:
        """SIGTERM at the next boundary's virtual instant (all its threads blocked),
        the host waiting until its handler has run: the shutdown is the same in every
        run."""
        if self._sock is None or self._exited or self.released or self._host_gone:
            firmware.terminate()
        else:
            self._controls.append({"terminate": firmware.pid})

    def firmware_code(self, firmware: Any) -> int | None:
        # at the boundary where the host reported the exit (the world steps while the
        # firmware runs, so the kernel may reap it a step or more before that); one that
        # never ran an instant in virtual time (it died starting) is seen at once
        iv = self._last
        if (self._exited or self.released or self._host_gone or iv is None
                or iv.instants == 0):
            return firmware.poll()
        return None

    def shutdown_over(self, since_wall: float, since_sim: float, now_sim: float,
                      grace_s: float) -> bool:
        if self.released or self._host_gone:
            return super().shutdown_over(since_wall, since_sim, now_sim, grace_s)
        # virtual time: a firmware that hangs instead is the hang watchdog's (wall time)
        return now_sim - since_sim > grace_s

    def release(self) -> None:
        """Put the firmware back on real time (it hung, or the run is given up)."""
        self.released = True
        self._controls.append({"release": True})
        if self.channel is not None:
            self.channel.off()

    def summary(self) -> dict[str, Any]:
        iv = self._last
        if iv is None:
            return {"physics_steps": self.steps, "overruns": 0}
        return {"physics_steps": self.steps, "overruns": 0, "resyncs": 0,
                "firmware_scheduler": getattr(self, "scheduling", "normal"),
                "virtual_time_s": round(iv.now / 1e9, 6),
                "firmware_instants": iv.instants,
                "poll_cost_ns": self.poll_cost_ns, "cpu_scale": self.cpu_scale,
                "pipelined": True, "shim": self.channel.stats()}

    def live(self) -> dict[str, Any]:
        return {"overruns": 0}

    def close(self) -> None:
        for p in self._attach_files:
            remove_attach_file(p, self.channel)
        for s in (self._sock, self._listener):
            if s is not None:
                s.close()
        self._sock = self._listener = None
        if self._host_seam is not None:
            self._host_seam.close()
        if self.channel is not None:
            self.channel.close()
