"""How a run ended, as the exit code of ``merbench run`` and ``serve`` (and in
``summary.json``: ``outcome``, ``exit_code``), so that a script can trust it.

| code | outcome | when |
|---|---|---|
| 0 | completed | a stop rule was met (duration, distance, the terrain's edge) or the firmware exited 0; for ``serve``, Ctrl-C |
| 1 | bench failure | the bus process died, the bench failed (also any unexpected error, which Python exits 1 with), the disk filled up, or the run stopped at its first check (t = 0: nothing ran) |
| 2 | bad input | a bad argument, spec or port: one line, nothing written |
| 3 | firmware failure | the firmware exited non-zero or was killed by a signal, or exited 0 at the run's first check, or, told to stop after a stop rule, exited non-zero (a signal the bench sent is no failure) |
| 130 | interrupted | SIGINT or SIGTERM stopped ``merbench run`` |
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from .stops import Stop, StopReason


class ExitCode(IntEnum):
    COMPLETED = 0
    BENCH_FAILURE = 1
    BAD_INPUT = 2
    FIRMWARE_FAILURE = 3
    INTERRUPTED = 130


OUTCOME = {ExitCode.COMPLETED: "completed", ExitCode.BENCH_FAILURE: "bench failure",
           ExitCode.BAD_INPUT: "bad input", ExitCode.FIRMWARE_FAILURE: "firmware failure",
           ExitCode.INTERRUPTED: "interrupted"}


@dataclass(frozen=True)
class Outcome:
    code: ExitCode
    why: str

    @property
    def name(self) -> str:
        return OUTCOME[self.code]


def outcome(stop: Stop | None, first_check: bool, interrupt_completes: bool = False,
            shutdown_code: int | None = None) -> Outcome:
    """The outcome of a run that ended with ``stop``.

    Args:
        stop: the stop (None: the loop ended without one, a bench failure).
        first_check: the stop was decided at the run's first check of its rules.
        interrupt_completes: Ctrl-C is how this run is meant to end (``merbench serve``).
        shutdown_code: the firmware's exit code once the bench told it to stop (negative:
            the signal that ended it, which the bench sent; None: no firmware).
    """
    if stop is None:
        return Outcome(ExitCode.BENCH_FAILURE, "the run ended without a stop reason")
    r = stop.reason
    if r is StopReason.INTERRUPTED:
        return Outcome(ExitCode.COMPLETED if interrupt_completes else ExitCode.INTERRUPTED,
                       "interrupted")
    if r in (StopReason.FIRMWARE_CRASHED, StopReason.FIRMWARE_HUNG):
        return Outcome(ExitCode.FIRMWARE_FAILURE, "the firmware failed")
    if r is StopReason.DISK_FULL:
        return Outcome(ExitCode.BENCH_FAILURE,
                       "the disk filled up; the logs end there (events.jsonl: disk_full)")
    if r in (StopReason.ERROR, StopReason.END):
        return Outcome(ExitCode.BENCH_FAILURE, "the bench failed (events.jsonl says how)")
    if first_check:
        if r is StopReason.FIRMWARE_EXITED:
            return Outcome(ExitCode.FIRMWARE_FAILURE,
                           "the firmware exited before the run's first check (t = 0)")
        return Outcome(ExitCode.BENCH_FAILURE,
                       f"the stop rule ({r.value}) was met at the run's first check (t = 0)")
    if r is not StopReason.FIRMWARE_EXITED and shutdown_code is not None and shutdown_code > 0:
        return Outcome(ExitCode.FIRMWARE_FAILURE,
                       f"the firmware exited {shutdown_code} when told to stop")
    return Outcome(ExitCode.COMPLETED, r.value)
