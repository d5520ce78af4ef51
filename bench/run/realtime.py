"""Real-time placement of a run's processes: SCHED_FIFO and CPU pinning when permitted.

The world loop runs at SCHED_FIFO ``priority`` and the bus process one above it (its
deadlines are the shorter); with two or more CPUs the world is pinned to the last CPU
and the bus to the others. The firmware keeps normal scheduling (docs/realtime.md),
except under lockstep, whose clock puts it just below the world, on the bus's CPUs
(``bench.run.lockstep_clock``).
"""

from __future__ import annotations

import os
from typing import Any

from firmware_bridge.timing import realtime_scheduling


def place_realtime(priority: int, bus: Any, pin: bool = True) -> tuple[str, set[int] | None]:
    """Put this process (the world loop; not the firmware, which keeps normal
    scheduling) at SCHED_FIFO ``priority`` when permitted. With it, ``pin`` and two or
    more CPUs: the world on the last CPU and the bus process (``bus.pin(cpus)``) on the
    others, so the bus (one priority above) preempts the firmware's busy-polling, never
    a step; the firmware runs anywhere and gets what the two leave. The world's memory
    is not locked: ``mlockall`` in a process that has mapped pybullet, OpenCV and the
    rest reads them all in at once (0.15-1 s of disk), and a firmware's first ping
    timed out behind it (docs/realtime.md).

    Returns:
        what was got (e.g. "SCHED_FIFO 50, world on CPU 1, bus on 0"), and the CPUs to
        give back in ``restore_scheduling`` (None when not pinned).
    """
    got = realtime_scheduling(priority)
    cpus = sorted(os.sched_getaffinity(0))
    if not got.startswith("SCHED_FIFO") or not pin or len(cpus) < 2:
        return got, None
    try:
        os.sched_setaffinity(0, {cpus[-1]})
        bus.pin(set(cpus[:-1]))
    except OSError as e:
        return f"{got}, not pinned ({e})", set(cpus)
    return f"{got}, world on CPU {cpus[-1]}, bus on {','.join(map(str, cpus[:-1]))}", set(cpus)


def restore_scheduling(cpus: set[int] | None) -> None:
    """Back to normal scheduling (and the given CPUs) after ``place_realtime``."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        if cpus:
            os.sched_setaffinity(0, cpus)
    except OSError:
        pass
