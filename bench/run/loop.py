"""The run loop: ask the clock for the next step, step, record, and poll.

::

    tick = clock.next_step()        # the clock decides when (bench.run.clock)
    world.step()
    every recorder: record(t, wall)
    at the clock's poll cadence: on_poll(); stop when until() is true
    every FLUSH_S of wall time: on_flush()  (logs to disk, the live summary, progress)

The loop owns no time of its own: pacing, waiting, serving a bus in this process and
jumping virtual time are the clock's. Overruns and resyncs the clock reports become
events (the first 20 overruns, then every 100th).
"""

from __future__ import annotations

import time
from typing import Any, Callable, Sequence

from .clock import Clock
from .recorders import Recorder

FLUSH_S = 0.5               # logs flushed and the live summary rewritten, s of wall time


class RunLoop:
    """Steps ``world`` on ``clock``'s ticks.

    Args:
        clock: a started ``Clock``.
        world: the ``bench.world.World``.
        recorders: called after every step, in order.
        emit: ``emit(kind, **fields)``, the run's event log.
        wall0: monotonic wall time the run started, s (the recorders' wall column).
        on_poll: called at each poll, before ``until`` (device events).
        on_flush: called every ``FLUSH_S`` of wall time.
    """

    def __init__(self, clock: Clock, world: Any, recorders: Sequence[Recorder],
                 emit: Callable[..., None], wall0: float,
                 on_poll: Callable[[], None] = lambda: None,
                 on_flush: Callable[[], None] = lambda: None):
        self.clock, self.world, self.recorders = clock, world, list(recorders)
        self.emit, self.wall0 = emit, wall0
        self.on_poll, self.on_flush = on_poll, on_flush

    def run(self, until: Callable[[], bool]) -> None:
        """Step until ``until()`` is true at a poll (it may also raise to stop)."""
        clock, world, recorders = self.clock, self.world, self.recorders
        wall_in_logs = clock.wall_in_logs
        next_flush = time.monotonic()
        while True:
            tick = clock.next_step()
            if tick.overrun and (tick.overruns <= 20 or tick.overruns % 100 == 0):
                self.emit("overrun", late_ms=round(tick.late * 1e3, 3), count=tick.overruns)
            if tick.resync:  # hopelessly behind: time given up, and said so
                self.emit("resync", behind_s=round(tick.late, 3))
            world.step()
            # a clock whose runs must be identical keeps wall time out of the logs
            t, wall = world.time, tick.wall - self.wall0 if wall_in_logs else None
            for r in recorders:
                r.record(t, wall)
            if tick.poll:
                for ev in clock.take_events():
                    self.emit(ev.pop("kind"), **ev)
                self.on_poll()
                if until():
                    return
            if tick.wall >= next_flush:
                next_flush = tick.wall + FLUSH_S
                self.on_flush()
