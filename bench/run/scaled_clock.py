"""The scaled clock: the firmware's time, and the world's, K times as fast as the wall.

The firmware runs under the preloaded shim in its scaled mode (``firmware_bridge.vtime``):
its clock reads run at K x real time and its sleeps and timeouts last 1/K as long. The
world is paced at K x wall time (step k due ``k dt / K`` of wall after the start, an
overrun being a step started more than ``overrun_s`` of wall late), and the bus, in its
own process as under the wall clock, times its replies on the firmware's time, so the
wire looks the same to the firmware at any K. 0 < K <= 10; K < 1 gives a loaded machine
room to keep up. (Served in the world's process, the bus's service calls, up to 3 ms of
wall each, came between a step's deadline and its start: most of the late steps at
K = 0.5, docs/realtime.md.)

A world that cannot keep K x wall falls behind the firmware, whose clock runs at K x
wall whatever the world does: past ``max_lag_s`` of wall the pacer gives the lost time
up (a resync), so the world's sim time and the firmware's clock part for good. The run
says so: a ``scaled_behind`` event at the first resync (and every ``BEHIND_EVERY_S`` of
wall while it lasts) with the scale achieved so far and how far the firmware's clock is
ahead of sim time, and the summary's ``achieved_scale``, ``firmware_ahead_s`` and
``kept_pace`` (false once any time was given up).
"""

from __future__ import annotations

import select
import time
from pathlib import Path
from typing import Any

from firmware_bridge.errors import MerbenchError
from firmware_bridge.vtime.attach import (ATTACH_NAME, default_attach_file, remove_attach_file,
                                          write_attach_file)
from firmware_bridge.vtime.channel import SCALED, Channel, check_shim

from ..pacer import Pacer
from .clock import MAX_LAG_S, OVERRUN_S, POLL_S, Clock, StepLateness, Tick, paced_summary

MAX_SCALE = 10.0
BEHIND_EVERY_S = 5.0         # wall s between two scaled_behind events while behind


def check_scale(k: float) -> float:
    if not 0 < k <= MAX_SCALE:
        raise MerbenchError(f"--clock scaled:{k:g}: K must be in (0, {MAX_SCALE:g}]")
    return k


class ScaledClock(Clock):
    """K x wall time; see the module docstring."""

    name = "scaled"
    preloads = True

    def __init__(self, k: float, overrun_s: float = OVERRUN_S, max_lag_s: float = MAX_LAG_S):
        self.k = check_scale(float(k))
        check_shim()                # a missing or stale build: one line, nothing written
        self.overrun_s, self.max_lag_s = overrun_s, max_lag_s
        self.channel: Channel | None = None
        self.pacer: Pacer | None = None
        self._late = StepLateness()
        self._attach_files: list[Path] = []
        self._events: list[dict[str, Any]] = []
        self._next_behind = float("-inf")
        self._wall0 = self._last_wall = None

    def bind(self, world: Any, bus: Any) -> None:
        super().bind(world, bus)
        self.channel = Channel(SCALED, scale=self.k)
        self.pacer = Pacer(world.dt / self.k, tolerance=self.overrun_s, max_lag=self.max_lag_s)

    def announce(self, port: str, run_dir: Path) -> list[str]:
        self._attach_files = [Path(run_dir) / ATTACH_NAME, default_attach_file()]
        write_attach_file(self.channel, port, f"scaled:{self.k:g}", self._attach_files)
        return [f"the firmware's clock must run at {self.k:g} x: start it with",
                "  merbench attach -- YOUR_FIRMWARE ... {port}",
                f"(attach file: {self._attach_files[0]})"]

    def leftovers(self) -> list[Path]:
        return [self.channel.path] if self.channel is not None else []

    def firmware_env(self) -> dict[str, str]:
        return self.channel.env()

    def bus_serve_options(self, seam: Any) -> dict[str, Any]:
        """The bus process times replies on the firmware's clock: one reading of it
        against the wall's, and K."""
        wall = time.monotonic()
        return {"scaled": {"scale": self.k, "at": self.channel.scaled_time(), "wall": wall}}

    def start(self, wall0: float) -> None:
        self.pacer.start(wall0)
        self._next_poll = wall0
        self._wall0 = self._last_wall = wall0

    def _pace(self, now: float) -> dict[str, float]:
        """The scale the world has kept so far, and how far (s) the firmware's clock,
        at K x wall, is ahead of sim time."""
        wall = now - self._wall0
        sim = self.pacer.steps * self.world.dt
        return {"achieved_scale": round(sim / wall, 3) if wall > 0 else self.k,
                "firmware_ahead_s": round(max(0.0, self.k * wall - sim), 3)}

    def next_step(self) -> Tick:
        pacer = self.pacer
        while True:
            now = time.monotonic()
            if pacer.due(now):
                break
            select.select([], [], [], pacer.next_deadline() - now)   # µs resolution
        resyncs, overruns = pacer.resyncs, pacer.overruns
        late = pacer.mark_step(now)
        self._late.append(late)
        self._last_wall = now
        if pacer.resyncs != resyncs and now >= self._next_behind:
            self._next_behind = now + BEHIND_EVERY_S
            self._events.append({"kind": "scaled_behind", "scale": self.k,
                                 "sim_time_s": round(pacer.steps * self.world.dt, 3),
                                 **self._pace(now)})
        poll = now >= self._next_poll
        if poll:
            self._next_poll = now + POLL_S / self.k
        return Tick(wall=now, late=late, overrun=pacer.overruns != overruns,
                    overruns=pacer.overruns, resync=pacer.resyncs != resyncs, poll=poll)

    def summary(self) -> dict[str, Any]:
        p = self.pacer
        if p is None:
            return {"scale": self.k}
        return {"scale": self.k, **self._pace(self._last_wall),
                "kept_pace": p.resyncs == 0,
                **paced_summary(p, self.overrun_s, self._late)}

    def take_events(self) -> list[dict[str, Any]]:
        ev, self._events = self._events, []
        return ev

    def live(self) -> dict[str, Any]:
        p = self.pacer
        return {"overruns": p.overruns, "worst_lateness_ms": round(p.worst_lateness * 1e3, 3)}

    def close(self) -> None:
        if self.channel is not None:
            for p in self._attach_files:
                remove_attach_file(p, self.channel)
            self.channel.close()
