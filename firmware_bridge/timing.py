"""When each reply byte becomes readable: wire timing and fast timing.

The bus is half duplex at one baud rate, 10 bits a byte (start, 8 data, stop). In
**wire** timing a request ends when its last byte would have arrived on the wire; each
reply starts after its device's Return Delay Time, counted from the request's end (or,
for the replies of a sync/bulk read that follow one another, from the previous reply's
end), never before the line is free; and its bytes are paced at the baud rate, so the
last byte of a lone reply becomes readable at::

    request_end + return_delay + len(reply) * 10 / baud

Bytes are released in pieces of about ``piece_time`` of wire time, each when its last
byte would have arrived (a byte never appears early). In **fast** timing every reply is
due at once. Times are seconds on the caller's clock (``time.monotonic`` in a bus).
"""

from __future__ import annotations

import math
import os
from collections import deque
from dataclasses import dataclass
from typing import Iterable, Protocol

from .errors import MerbenchError

BITS_PER_BYTE = 10
TIMING_MODES = ("wire", "fast")


def wire_time(n_bytes: int, baud: float) -> float:
    """Seconds that ``n_bytes`` take on the wire at ``baud`` bit/s (8N1)."""
    return n_bytes * BITS_PER_BYTE / baud


class ReplyLike(Protocol):
    """What the scheduler needs of an engine reply (``engine.Reply`` fits)."""

    data: bytes
    return_delay: float
    follows_previous: bool


@dataclass(frozen=True)
class Piece:
    """A run of reply bytes and the time its last byte becomes readable (s)."""

    due: float
    data: bytes


class ReplyScheduler:
    """Turns engine replies into bytes due at times.

    Args:
        mode: ``"wire"`` or ``"fast"``.
        baud: the bus baud rate, bit/s (the devices' Baud Rate), for wire timing.
        piece_time: wire time of one released piece, s (wire timing only).

    Raises:
        MerbenchError: unknown mode or non-positive baud.
    """

    def __init__(self, mode: str = "wire", baud: float = 1_000_000, piece_time: float = 1e-3):
        if mode not in TIMING_MODES:
            raise MerbenchError(f"timing: must be one of {', '.join(TIMING_MODES)}; got {mode!r}")
        self.mode = mode
        self.piece_time = piece_time
        self.baud = baud
        self._rx_end = -math.inf     # when the last request byte seen so far arrives
        self._tx_free = -math.inf    # when the line is free of our replies
        self._pieces: deque[Piece] = deque()

    @property
    def baud(self) -> float:
        return self._baud

    @baud.setter
    def baud(self, value: float) -> None:
        if not value or value <= 0:
            raise MerbenchError(f"timing: baud must be positive, got {value!r}")
        self._baud = float(value)

    def received(self, n_bytes: int, now: float) -> float:
        """Account for ``n_bytes`` of request read at ``now``; returns their wire end.

        The bytes were sent no later than ``now`` and take their wire time to arrive,
        following any earlier request bytes still on the line.
        """
        if self.mode == "fast":
            return now
        self._rx_end = max(self._rx_end, now) + wire_time(n_bytes, self._baud)
        return self._rx_end

    def schedule(self, replies: Iterable[ReplyLike], request_end: float) -> None:
        """Queue the replies to one request that ended (on the wire) at ``request_end``."""
        if self.mode == "fast":
            # all due at once: one piece for the lot (a sync read's 24 replies were 24)
            data = b"".join([bytes(reply.data) for reply in replies])
            if data:
                self._pieces.append(Piece(request_end, data))
            return
        prev_end = None
        for reply in replies:
            data = bytes(reply.data)
            if not data:
                continue
            after = prev_end if (reply.follows_previous and prev_end is not None) else request_end
            start = max(after + reply.return_delay, self._tx_free)
            per = max(1, int(self.piece_time * self._baud / BITS_PER_BYTE))
            for i in range(0, len(data), per):
                chunk = data[i:i + per]
                self._pieces.append(Piece(start + wire_time(i + len(chunk), self._baud), chunk))
            prev_end = self._tx_free = start + wire_time(len(data), self._baud)

    def next_due(self) -> float | None:
        """When the next queued byte becomes due, or None if nothing is queued."""
        return self._pieces[0].due if self._pieces else None

    def last_due(self) -> float | None:
        """When the last queued byte becomes due, or None if nothing is queued."""
        return self._pieces[-1].due if self._pieces else None

    def pop_due(self, now: float) -> bytes:
        """Every queued byte due at or before ``now``, in order."""
        out = []
        while self._pieces and self._pieces[0].due <= now:
            out.append(self._pieces.popleft().data)
        return b"".join(out)

    def pending(self) -> int:
        """Bytes queued and not yet due."""
        return sum(len(p.data) for p in self._pieces)

    def clear(self) -> None:
        """Drop everything queued (e.g. the client went away)."""
        self._pieces.clear()


def set_timer_slack(ns: int = 1000) -> bool:
    """Ask Linux to wake this thread within ``ns`` of its timeouts (default slack 50 us).

    ``select()`` timeouts are rounded up by the timer slack, which makes wire-timed
    replies late by about that much; measured in benchmarks/bus_latency.py. Returns
    False where the call is unavailable (not Linux); harmless either way.
    """
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl(29, int(ns), 0, 0, 0) == 0  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        return False


# sched_setattr(2)'s number where Python's os module lacks it (x86_64; the generic table)
_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274, "riscv64": 274}


def short_slice(seconds: float = 1e-4) -> bool:
    """Give this thread (SCHED_OTHER) a fair-scheduler slice of ``seconds``, so a
    normal task woken on its CPU (a kernel worker finishing a pty write) preempts it
    within that instead of the default slice (1.4 ms on 2 CPUs). Linux 6.12 and later
    (``sched_attr.sched_runtime`` of a fair task, clamped to 0.1-100 ms); children and
    threads started after inherit it. False where unavailable (the default stays)."""
    import ctypes
    import platform
    import struct

    number = _SCHED_SETATTR.get(platform.machine())
    if number is None or not hasattr(os, "sched_getscheduler"):
        return False
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            return False
        # struct sched_attr, version 0: size, policy, flags, nice, priority, runtime,
        # deadline, period
        attr = struct.pack("=IIQiIQQQ", 48, os.SCHED_OTHER, 0, os.getpriority(
            os.PRIO_PROCESS, 0), 0, int(seconds * 1e9), 0, 0)
        return ctypes.CDLL(None, use_errno=True).syscall(number, 0, attr, 0) == 0
    except (OSError, AttributeError):
        return False


def realtime_scheduling(priority: int) -> str:
    """Put this process at SCHED_FIFO ``priority`` if asked and permitted; what it got.
    The policy is reset in children (``SCHED_RESET_ON_FORK``)."""
    if not priority or not hasattr(os, "sched_setscheduler"):
        return "normal"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0),
                              os.sched_param(priority))
    except OSError:
        return "normal (SCHED_FIFO not permitted)"
    return f"SCHED_FIFO {priority}"


def lock_memory() -> bool:
    """Lock this process's pages in RAM (``mlockall(MCL_CURRENT | MCL_FUTURE)``), so no
    page it touches in its loop has to be faulted back in: on these machines a kernel
    reclaimer (DAMON pageout) drops the pages of idle code, and reading them back costs
    milliseconds (docs/realtime.md). For small processes (the bus): it reads every mapped
    file in at once. False when not permitted."""
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).mlockall(3) == 0
    except (OSError, AttributeError):
        return False

