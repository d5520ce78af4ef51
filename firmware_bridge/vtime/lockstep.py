"""Lockstep: the firmware and the servo bus in virtual time (docs/clocks.md).

``Lockstep(channel, bus).run_until(t)`` lets a firmware started under ``channel`` (the
preloaded shim) and a ``Bus`` served in this process run until every event before
virtual time ``t`` has happened, then stops at ``t``. The rule, applied at each instant::

    wait until every firmware thread is blocked in an interposed wait
    read every byte the firmware wrote (from the shim's shared ring, whole), feed the
      bus, write the replies due now (into the ring too: the firmware's read returns
      them whole, whatever the pty's delivery delay)
    wake the threads whose wake-up is due, or that wait to read the port, if any: again
    otherwise jump to the next event: a firmware wake-up, a bus reply falling due, or t

Nothing here depends on how long anything takes on the machine, so a run is the same
every time (what can still break that: docs/clocks.md). The host's own events (physics
steps, mocap frames) are the ``t`` it asks for.
"""

from __future__ import annotations

import os
import time
from typing import Callable

from ..errors import MerbenchError
from .channel import EXITED, NEVER, NOT_STARTED, QUIET, Channel

#: Wall time a firmware thread may run without blocking before the run is stopped, s.
DEFAULT_WATCHDOG_S = 10.0
#: Wall time the firmware has to start and make its first interposed call, s.
DEFAULT_STARTUP_S = 60.0


class FirmwareHung(MerbenchError):
    """A firmware thread ran for ``watchdog_s`` of wall time without blocking."""


def _gone(pid: int) -> bool:
    """The process has exited (a zombie not yet reaped, or reaped); ``pid`` need not be
    a child of this process (the bus process hosts a firmware the world started)."""
    try:
        return os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None
    except ChildProcessError:
        try:
            with open(f"/proc/{pid}/stat", "rb") as f:
                return f.read().rpartition(b")")[2][1:2] in (b"Z", b"X")
        except OSError:
            return True


def await_exit(pid: int, timeout_s: float = 2.0) -> None:
    end = time.monotonic() + timeout_s
    while not _gone(pid) and time.monotonic() < end:
        time.sleep(50e-6)


DRAIN_BYTES = 1024          # the pty's copy is dropped this often: well inside its 4 kB line buffer


class PortRing:
    """The bus's transport in lockstep: bytes cross through the channel's shared rings,
    at once and whole, while the pty carries its own copy (its termios, and the baud the
    firmware set, are still the pty's). The copy reaches this end a kernel worker later
    (up to 4 ms measured), so it is read and dropped as it comes, never waited for.

    Args:
        transport: the bus's pty transport.
        channel: the lockstep channel.
    """

    def __init__(self, transport, channel: Channel):
        self.inner, self.ch = transport, channel
        self.written = 0
        self._fd = transport.fileno()      # the master end, non-blocking
        self._undrained = 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def read_available(self) -> bytes:
        data = self.ch.take()
        self._undrained += len(data)
        if self._undrained > DRAIN_BYTES:
            # the pty's copy so far: dropped, now and then (a read of the master costs
            # about 0.1 ms; a copy left to fill the 4 kB line buffer stalled the run)
            self._undrained = 0
            try:
                while len(os.read(self._fd, 65536)) == 65536:
                    pass
            except (BlockingIOError, OSError):
                pass
        return data

    def write(self, data: bytes) -> None:
        self.inner.write(data)
        self.ch.put(data)
        self.written += len(data)


class Lockstep:
    """Runs a firmware (under ``channel``) and ``bus`` in virtual time; see the module
    docstring.

    Args:
        channel: a lockstep ``Channel``, its port the bus's.
        bus: a ``firmware_bridge.bus.Bus`` served here; its ``service(now)`` gets
            virtual seconds.
        watchdog_s: wall seconds a firmware thread may run without blocking.
        startup_s: wall seconds until the firmware's first thread takes part.
        pace_idle: while no firmware takes part (none has attached yet, or the last one
            has exited), let virtual time follow the wall clock instead (``merbench
            serve``: a firmware attaches when it will, and the servos hold meanwhile).
    """

    def __init__(self, channel: Channel, bus, *, watchdog_s: float = DEFAULT_WATCHDOG_S,
                 startup_s: float = DEFAULT_STARTUP_S, pace_idle: bool = False):
        self.ch = channel
        self.bus = bus
        self.watchdog_s = watchdog_s
        self.startup_s = startup_s
        self.pace_idle = pace_idle
        self._idle_wall: float | None = None
        self.now = 0                 # virtual ns
        self.events = 0              # instants at which the firmware ran
        self.exited = False          # every firmware thread has exited
        self.pids: list[int] = []    # child processes whose exit to wait for (``watch``)
        self._started = False
        self.ring = PortRing(bus.transport, channel)
        bus.transport = self.ring

    def time(self) -> float:
        """Virtual time, s (the bus's reply timing and capture run on it)."""
        return self.now / 1e9

    def _quiet(self) -> int:
        """Wait until every firmware thread is blocked; raise ``FirmwareHung`` after the
        watchdog (or the start-up allowance before the first thread)."""
        if self.exited and not self.pace_idle:
            return EXITED
        if self.pace_idle and self.ch.threads == 0:
            return NOT_STARTED
        t0 = time.monotonic()
        while True:
            r = self.ch.wait(0.25)
            if self.pace_idle and r in (EXITED, NOT_STARTED):
                return r
            if r == QUIET:
                self._started = True
                return r
            if r == EXITED:
                self._started = True
                self.exited = not self.pace_idle
                for pid in self.pids:             # its exit is seen at this instant
                    await_exit(pid)
                return r
            waited = time.monotonic() - t0
            if r == NOT_STARTED and not self._started:
                if waited > self.startup_s:
                    raise FirmwareHung(f"the firmware did not start within {self.startup_s:g} s")
                continue
            if waited > self.watchdog_s:
                raise FirmwareHung(f"a firmware thread ran {self.watchdog_s:g} s of wall time "
                                   "without blocking (a hang, or a busy loop that never reads "
                                   "the clock); try --clock wall")

    def signal(self, pid: int, send: Callable[[], None], timeout_s: float = 2.0) -> None:
        """Signal the firmware (child ``pid``; ``send()`` sends it) at this virtual
        instant: once every thread is blocked, wait (wall time) until its handler has run
        or the process has gone, then wake the thread that ran it, its wait interrupted
        (EINTR) at this instant. Where the handler lands, in the wait, is then the same
        in every run, whatever the wall time it took to arrive."""
        if self._quiet() != QUIET:
            send()
            return
        before = self.ch.signals_handled
        send()
        end = time.monotonic() + timeout_s
        while self.ch.signals_handled == before and time.monotonic() < end:
            if _gone(pid):
                break
            time.sleep(50e-6)
        if self.ch.interrupt(self.now):
            self.events += 1

    def _service(self, now: int) -> bool:
        """Read all the firmware wrote and write the replies due at ``now``; True when
        the bus wrote bytes."""
        before = self.ring.written
        self.bus.service(now / 1e9)
        return self.ring.written != before

    def _pace(self, t: int) -> None:
        """No firmware: virtual time follows the wall clock to ``t`` (the bus serves)."""
        wall = time.monotonic()
        if self._idle_wall is None:
            self._idle_wall = wall - self.now / 1e9
        self.now = max(self.now, self.ch.now)
        while True:
            self._service(self.now)
            nxt = min(t, self._bus_due())
            wait = self._idle_wall + nxt / 1e9 - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            self.now = max(self.now, nxt)
            if nxt >= t:
                break
        self.ch.advance(self.now, self.now, False)

    def _bus_due(self) -> int:
        due = self.bus.next_deadline()
        return NEVER if due is None else int(due * 1e9) + 1   # ns at or after the due time

    def run_until(self, t: int) -> None:
        """Run the firmware and the bus until every event before virtual ``t`` (ns) has
        happened; on return virtual time is ``t`` and nothing due at ``t`` has run."""
        ch = self.ch
        while True:
            if self._quiet() in (EXITED, NOT_STARTED) and self.pace_idle:
                self._pace(t)
                return
            self._idle_wall = None
            now = max(self.now, ch.now)
            self.now = now
            wrote = self._service(now)
            host_next = min(t, self._bus_due())
            if not self.exited and ch.advance(now, host_next, port=wrote):
                self.events += 1
                continue                          # they run at this same instant
            nxt = min(host_next, ch.earliest())
            if nxt >= t:
                self.now = max(now, t)
                return
            self.now = max(nxt, now + 1)
