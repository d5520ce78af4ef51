"""How late the bus put each request's replies on the line.

A request's *reply lateness* is the time from when the last byte of its replies was due
(under wire timing, when a real bus would have delivered it: the request's wire time,
the Return Delay Time and the replies' own wire time after the request was read; under
fast timing, the moment the request was read) to when the bus wrote it. The official
SDK gives up on a reply after its packet timeout: the packet's wire time plus twice its
latency timer (16 ms) plus 2 ms. So a reply more than 34 ms late
(``SDK_PACKET_TIMEOUT_S``) found a firmware that had stopped waiting: to the firmware,
its request got no reply.

The bus cannot see time spent before it read a request (a firmware's own write, the
kernel's pty hand-off), so the lateness here is a lower bound on the firmware's wait.
"""

from __future__ import annotations

from collections import deque
from typing import Any

from .quantiles import Quantiles

# dynamixel_sdk.port_handler: LATENCY_TIMER * 2.0 + 2.0 ms beyond the packet's wire time
SDK_PACKET_TIMEOUT_S = 0.034


class ReplyLatency:
    """Pairs each request with the write that completes its replies.

    ``requested(read_at, done_due)`` when a request's replies are scheduled (the due
    time of their last byte); ``written(now, at)`` after the bus wrote what was due by
    ``now``, ``at`` being the time of the write. ``late`` holds the (due time, lateness)
    of replies later than ``timeout_s``, until ``take_late()``.
    """

    def __init__(self, timeout_s: float = SDK_PACKET_TIMEOUT_S):
        self.timeout_s = timeout_s
        self._open: deque[float] = deque()
        # every request's lateness at 0.1 us, in bounded memory (every one kept grew an
        # hour's run by about 6 MiB); beyond 0.1 s kept exactly
        self._late_s = Quantiles(1e-7, 0.1)
        self.over_timeout = 0
        self.late: list[tuple[float, float]] = []

    def requested(self, read_at: float, done_due: float) -> None:
        self._open.append(max(done_due, read_at))

    def forget(self) -> None:
        """Drop the requests whose replies will never be written (their client left)."""
        self._open.clear()

    def written(self, now: float, at: float) -> None:
        op = self._open
        while op and op[0] <= now:
            due = op.popleft()
            late = max(at - due, 0.0)
            self._late_s.add(late)
            if late > self.timeout_s:
                self.over_timeout += 1
                self.late.append((due, late))

    def take_late(self) -> list[tuple[float, float]]:
        out, self.late = self.late, []
        return out

    @property
    def count(self) -> int:
        return self._late_s.count

    def summary(self) -> dict[str, Any]:
        """p50, p99, max (ms) over every request answered, and how many replies were
        later than the SDK's packet timeout."""
        late = self._late_s
        out: dict[str, Any] = {"count": late.count, "over_sdk_timeout": self.over_timeout,
                               "sdk_timeout_ms": round(self.timeout_s * 1e3, 3)}
        if late.count:
            out.update(p50=round(late.percentile(50) * 1e3, 4),
                       p99=round(late.percentile(99) * 1e3, 4),
                       max=round(late.max() * 1e3, 3))
        return out
