"""Why a run stopped: a typed reason, and the rules that decide it.

``StopRules.check`` is called at the clock's poll cadence (``Tick.poll``) and returns a
``Stop`` (the reason, the sim time, and the event that says why) or None. The rules, in
order: the bus process died; the firmware exited (0) or crashed (any other code, or a
signal); the sim time reached ``duration``; the head went ``distance`` forward; the
head left the terrain. An interruption (SIGINT/SIGTERM) and an error inside the bench
are reasons the run itself gives (``StopReason.INTERRUPTED``, ``ERROR``, ``DISK_FULL``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Callable

from ..firmware_process import describe_exit


class StopReason(str, Enum):
    """The ``stop_reason`` of ``summary.json`` (its value is what the file says)."""

    FIRMWARE_EXITED = "firmware exited"
    FIRMWARE_CRASHED = "firmware crashed"
    FIRMWARE_HUNG = "firmware hung"    # virtual time: a thread ran without blocking
    DURATION = "duration"
    DISTANCE = "distance"
    TERRAIN_EDGE = "terrain edge"
    INTERRUPTED = "interrupted"
    ERROR = "error"
    DISK_FULL = "disk full"            # a log could not be written (ENOSPC, EFBIG, EDQUOT)
    END = "end"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class Stop:
    """A decision to stop, at sim time ``at`` s; ``event`` (kind, fields) says why."""

    reason: StopReason
    at: float
    event: tuple[str, dict[str, Any]] | None = None


@dataclass
class StopRules:
    """The stop rules of a run (see the module docstring).

    Args:
        duration: s of sim time, or None (no limit).
        distance: m forward along the start heading, or None.
        extent: the terrain's ((x0, x1), (y0, y1)) m, or None: no edge rule.
    """

    duration: float | None = None
    distance: float | None = None
    extent: tuple[tuple[float, float], tuple[float, float]] | None = None
    checks: int = field(default=0, init=False)

    def check(self, t: float, bus_alive: bool, bus_code: int | None,
              firmware_code: int | None, head: tuple[float, float] | None,
              distance: Callable[[], float]) -> Stop | None:
        """One check at sim time ``t`` s.

        Args:
            bus_alive, bus_code: whether the bus process lives, and its exit code.
            firmware_code: the firmware's exit code once it has exited, else None.
            head: the head's last recorded (x, y) m, or None before the first sample.
            distance: the forward distance so far, m (called only when needed).
        """
        self.checks += 1
        if not bus_alive:
            return Stop(StopReason.ERROR, t, ("error", {"message": "the bus process died",
                                                        "code": bus_code}))
        if firmware_code is not None:
            kind = "firmware_exit" if firmware_code == 0 else "firmware_crash"
            reason = StopReason.FIRMWARE_EXITED if firmware_code == 0 else StopReason.FIRMWARE_CRASHED
            return Stop(reason, t, (kind, {"code": firmware_code,
                                           "how": describe_exit(firmware_code)}))
        if self.duration is not None and t >= self.duration:
            return Stop(StopReason.DURATION, t)
        if head is not None:
            if self.distance is not None and distance() >= self.distance:
                return Stop(StopReason.DISTANCE, t)
            if self.extent is not None:
                (x0, x1), (y0, y1) = self.extent
                x, y = head
                if not (x0 <= x <= x1 and y0 <= y <= y1):
                    return Stop(StopReason.TERRAIN_EDGE, t)
        return None
