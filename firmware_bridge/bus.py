"""The bus I/O loop: a transport, a bus engine, reply timing and a capture, together.

``Bus.service(now)`` is the whole cycle: read what the firmware has sent, feed it to the
engine (which answers with replies), schedule the replies (``timing``), write the ones
that are due, and record both directions in the capture. It never blocks, so it fits in
any ``select()`` loop (the run loop's)::

    timeout = min(physics_deadline, bus.next_wakeup() or inf) - time.monotonic()
    select.select([bus], [], [], max(timeout, 0))
    bus.service(time.monotonic())

``serve_forever()`` is that loop with no physics, for ``merbench bus serve``.

``next_wakeup()`` is ``next_deadline()`` less ``wake_lead``: a ``select()`` timeout
wakes the thread some tens of microseconds late (measured here: p50 ~40 us with a
1 us timer slack, docs/bus.md "Performance"), so a loop that waits for the due time
itself writes every wire-timed reply that late. Waking ``wake_lead`` early and calling
``service()`` until the reply is written (``select()`` with a timeout of 0 meanwhile)
spends at most ``wake_lead`` of CPU a reply and puts it on time; ``service()`` still
never writes a byte before it is due.
"""

from __future__ import annotations

import select
import threading
import time
from dataclasses import replace
from typing import Any, Callable, Protocol

from .capture import BusEvent, CaptureWriter, Direction
from .reply_latency import ReplyLatency
from .timing import ReplyScheduler
from .transports.base import Transport

DEFAULT_BAUD = 1_000_000
# How early a loop wakes for a wire-timed reply (s): above the p95 of select()'s late
# wake-up on the 2-core VM the benchmarks ran on (p50 44 us, p90 63 us, p95 84 us,
# p99 157 us at a 1 us timer slack; docs/bus.md, "Performance").
DEFAULT_WAKE_LEAD = 100e-6


class Engine(Protocol):
    """What the bus needs of ``engine.BusEngine``."""

    def feed(self, data: bytes, line_baud: int | None = None) -> list: ...

    def tick(self) -> None: ...


class Bus:
    """Serves one engine's devices on one transport.

    Args:
        transport: where the firmware is.
        engine: the devices' bus engine (``feed(data, line_baud) -> [Reply]``, ``tick()``).
        timing: ``"wire"`` (replies paced as on a real bus) or ``"fast"`` (at once).
        baud: the devices' baud rate, bit/s, for wire timing when the transport does
            not know the client's (TCP); on a pty or serial port the line's baud is used
            (devices at another baud stay silent anyway).
        ignore_baud: do not tell the engine the client's baud, so devices answer
            whatever baud the client set.
        capture: where to record the traffic, or None.
        clock: monotonic seconds; stamps the device-side capture events.
        wake_lead: how long before a reply is due ``next_wakeup()`` asks the loop to
            wake, s (0: at the due time).
    """

    def __init__(self, transport: Transport, engine: Engine, *, timing: str = "wire",
                 baud: int = DEFAULT_BAUD, ignore_baud: bool = False,
                 capture: CaptureWriter | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 wake_lead: float = DEFAULT_WAKE_LEAD):
        self.transport = transport
        self.engine = engine
        self._device_baud = baud
        self.scheduler = ReplyScheduler(timing, baud)
        self.ignore_baud = ignore_baud
        self.capture = capture
        self._clock = clock
        self.requests = 0          # chunks read from the firmware
        self.replies = 0           # replies the engine produced
        self.bytes_in = 0          # bytes read from the firmware
        self.bytes_out = 0         # bytes written to it
        self.tick_interval = 0.005  # s between idle engine ticks (Bus Watchdog)
        self._last_tick = -float("inf")
        self.wake_lead = wake_lead
        self.latency = ReplyLatency()   # how late each request's replies went out
        self._session = getattr(transport, "session", 0)   # a stand-in may have none
        self.faults = None              # a ``bus_faults.BusFaults`` when faults are scripted

    @property
    def timing(self) -> str:
        return self.scheduler.mode

    @property
    def baud(self) -> int:
        """The wire's baud rate, bit/s: the client's if the transport knows it."""
        return self.transport.baud or self._device_baud

    def fileno(self) -> int:
        """Polls readable when the firmware has sent bytes."""
        return self.transport.fileno()

    def next_deadline(self) -> float | None:
        """Monotonic time when the next pending reply byte is due, or None."""
        return self.scheduler.next_due()

    def next_wakeup(self) -> float | None:
        """Monotonic time to wake and call ``service()`` for the next reply, or None:
        ``wake_lead`` before it is due (see the module docstring)."""
        due = self.scheduler.next_due()
        return None if due is None else due - self.wake_lead

    def service(self, now: float) -> None:
        """One non-blocking cycle at monotonic time ``now`` (see the module docstring)."""
        data = self.transport.read_available()
        session = getattr(self.transport, "session", 0)
        if session != self._session:
            # a new client replaced the old one (TCP): the replies still queued for the
            # old one are not the new one's
            self._session = session
            self.scheduler.clear()
            self.latency.forget()
        if data:
            self.requests += 1
            self.bytes_in += len(data)
            if self.capture is not None:
                self.capture.write(BusEvent(now, Direction.HOST, data))
            line_baud = self.transport.baud
            self.scheduler.baud = line_baud or self._device_baud
            request_end = self.scheduler.received(len(data), now)
            faults = self.faults
            if faults is not None and faults.active:
                data = faults.to_servos(data)
            replies = (self.engine.feed(data, line_baud=None if self.ignore_baud else line_baud)
                       if data else [])
            if replies and faults is not None and faults.active:
                replies = [replace(r, data=d) for r in replies if (d := faults.to_host(r.data))]
                request_end += faults.reply_delay()
            if replies:
                self.replies += len(replies)
                self.scheduler.schedule(replies, request_end)
                last = self.scheduler.last_due()
                if last is not None:
                    self.latency.requested(now, last)
            self._last_tick = now                 # feed() ticks the devices itself
        elif now - self._last_tick >= self.tick_interval:
            self.engine.tick()
            self._last_tick = now
        self._write_due(now)
        if self.capture is not None:
            self.capture.flush()

    def _write_due(self, now: float) -> None:
        out = self.scheduler.pop_due(now)
        if out and self.faults is not None and self.faults.active:
            out += self.faults.noise()      # a noisy line: garbage after what was sent
        if out:
            self.transport.write(out)
            self.bytes_out += len(out)
            if self.capture is not None:
                self.capture.write(BusEvent(self._clock(), Direction.DEVICE, out))
            self.latency.written(now, self._clock())

    def serve_forever(self, stop: threading.Event | None = None, idle: float = 0.01,
                      watch: tuple[int, ...] = (),
                      after: Callable[[list[int]], bool | None] | None = None,
                      rate: float = 1.0) -> None:
        """Serve until ``stop`` is set (or KeyboardInterrupt, which propagates).

        Args:
            stop: set from another thread (or a signal handler) to end the loop.
            idle: longest wait without traffic, s (the engine's ``tick`` runs at least
                this often, for the Bus Watchdog; ``stop`` is checked as often).
            watch: more file descriptors to wake on.
            after: called after each service with the descriptors that were readable;
                the loop ends when it returns False.
            rate: the bus's clock (``clock`` of the constructor) runs ``rate`` x as fast
                as the wall clock (a firmware on scaled time); its deadlines are turned
                into wall-clock waits by it.
        """
        fds = [self.fileno(), *watch]
        clock = self._clock
        while stop is None or not stop.is_set():
            now = clock()
            due = self.next_wakeup()
            wait = idle if due is None else min(idle, max((due - now) / rate, 0.0))
            ready, _, _ = select.select(fds, [], [], wait)   # µs resolution (poll/epoll: ms)
            self.service(clock())
            if after is not None and after(ready) is False:
                return

    def close(self) -> None:
        """Close the capture and the transport."""
        if self.capture is not None:
            self.capture.close()
        self.transport.close()

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
