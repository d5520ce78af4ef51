"""The servo bus in the world's own process, for a clock that serves it itself.

The same parts as the bus process (``firmware_bridge.bus_process``): the transport, the
robot's devices, a counting ``BusEngine``, the capture and a ``firmware_bridge.bus.Bus``,
but the devices are bound to the world directly (no seam) and nothing serves the bus
on its own: the clock calls ``service(now)`` while it waits (``Clock.bus_in_world``).
It offers the parts of ``BusProcess`` the rig uses, so the rig treats both alike.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

from firmware_bridge.bus import Bus
from firmware_bridge.bus_faults import BusFaults
from firmware_bridge.bus_process import IDLE_S, LATE_EVENTS, CountingEngine, late_reply_event
from firmware_bridge.capture import CaptureWriter
from firmware_bridge.commands import device_models
from firmware_bridge.devices import ContactHubDevice, ServoDevice, build_devices
from firmware_bridge.engine import BusEngine
from firmware_bridge.transports import open_transport


def bind_devices(world: Any, spec, hub_id: int | None,
                 clock: Callable[[], float] | None = None) -> list:
    """The devices of bus ``spec`` on ``world``'s sim time (or ``clock``), its servos
    bound to their joints and its contact hub to the feet: a bus whose devices are the
    world's."""
    devices = build_devices(spec, clock=clock or world.clock)
    by_id = {d.id: d for d in devices}
    world.bind_servos({j: by_id[i] for j, i in zip(world.joint_names, world.servo_ids)
                       if isinstance(by_id.get(i), ServoDevice)})
    hub = by_id.get(hub_id)
    if isinstance(hub, ContactHubDevice):
        world.bind_contact_hub(hub)
    return devices


class InWorldBus:
    """A bus served in this process (see the module docstring).

    Args:
        spec: the robot's bus spec.
        transport: a transport URL (``pty://``, ``tcp://HOST:PORT``).
        timing, ignore_baud: as ``firmware_bridge.bus.Bus``.
        clock: the time (s) the bus schedules replies on (the run clock's ``bus_time``).

    Raises:
        MerbenchError: the port cannot be opened.
    """

    pid = None                       # no process of its own
    returncode = None
    scheduler = "in the world's process"

    def __init__(self, spec, transport: str, *, timing: str = "wire", ignore_baud: bool = False,
                 clock: Callable[[], float] = time.monotonic):
        self.spec, self.timing, self.ignore_baud, self._clock = spec, timing, ignore_baud, clock
        self.transport = open_transport(transport)
        t = self.transport
        self.port: str = str(getattr(t, "link", None) or getattr(t, "slave_path", None)
                             or t.description)
        self.description: str = t.description
        self.baud: int = spec.baud
        self.bus: Bus | None = None
        self.pending_events: list[dict[str, Any]] = []
        self.faults: BusFaults | None = None
        self._late = 0
        self._final: dict[str, Any] | None = None

    def serve(self, world: Any, hub_id: int | None, capture: str | Path | None,
              capture_started: float, repeatable: bool = False, fault_seed: int = 0) -> None:
        """Bind the devices to ``world`` (their time is its sim time) and get ready to serve."""
        self._world = world
        devices = bind_devices(world, self.spec, hub_id)
        by_id = {d.id: d for d in devices}
        self._servos = [by_id[i] for i in world.servo_ids]
        self.engine = CountingEngine(BusEngine(devices, world.clock))
        writer = None
        if capture is not None:
            writer = CaptureWriter(capture, started=capture_started, wall_stamp=not repeatable,
                                   baud=self.spec.baud, timing=self.timing,
                                   transport="pty" if repeatable else self.description,
                                   devices=device_models(devices))
        self.bus = Bus(self.transport, self.engine, timing=self.timing, baud=self.spec.baud,
                       ignore_baud=self.ignore_baud, capture=writer, clock=self._clock)
        self.bus.tick_interval = IDLE_S
        self.faults = self.bus.faults = BusFaults(devices, self.engine.engine, self.spec.baud,
                                                  fault_seed)

    # -- what the clock serves --------------------------------------------------------
    def fileno(self) -> int:
        return self.bus.fileno()

    def next_wakeup(self) -> float | None:
        return self.bus.next_wakeup()

    def service(self, now: float) -> None:
        self.bus.service(now)

    # -- scripted faults (firmware_bridge.bus_faults) --------------------------------------
    def apply_fault(self, n: int, fault: dict[str, Any]) -> None:
        self.faults.apply(n, fault)

    def end_fault(self, n: int) -> None:
        self.faults.end(n)

    # -- what the rig watches -----------------------------------------------------------
    def alive(self) -> bool:
        return True

    def pin(self, cpus: set[int]) -> None:
        """Nothing to pin: the bus shares the world's CPU."""

    def watchdog_expired(self, k: int) -> bool:
        return self._servos[k].table.get("Bus Watchdog") == -1

    def events(self) -> list[dict[str, Any]]:
        """Late replies since the last call, as the bus process reports them."""
        if self.bus is None or not self.bus.latency.late:
            return []
        out = []
        for _, lat in self.bus.latency.take_late():
            self._late += 1
            if self._late <= LATE_EVENTS or self._late % 100 == 0:
                out.append(late_reply_event(self._world.clock(), lat, self._late))
        return out

    def counts(self) -> dict[str, int]:
        if self.bus is None:
            return {k: (self._final or {}).get(k, 0) for k in ("requests", "replies", "errors")}
        return {"requests": self.bus.requests, "replies": self.engine.replies,
                "errors": self.engine.errors}

    def stop(self) -> dict[str, Any]:
        """Write the replies still due, close the port; the final counters. Its CPU is
        the world's (``cpu_s`` 0: counted in the bench's own)."""
        if self._final is None:
            if self.bus is not None:
                end = time.monotonic() + 0.05
                while self.bus.next_deadline() is not None and time.monotonic() < end:
                    self.bus.service(self._clock())
                self.pending_events = self.events()
                final = {**self.counts(), "reply_lateness_ms": self.bus.latency.summary(),
                         "faults": dict(self.faults.counts)}
                self.bus.close()
                self.bus = None
            else:                                 # never served
                self.transport.close()
                final = self.counts()
            self._final = final
        return {**self._final, "cpu_s": 0.0}
