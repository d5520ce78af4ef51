"""The rig: the world, the bus, the seam and the firmware of one run, assembled in order
and torn down in reverse.

Assembly, in the order that keeps a bad input from leaving anything behind:

1. ``Rig(...)``: the robot, the terrain and the bus spec are loaded; the bus opens its
   port (a busy port or a bad link fails here, before anything is written); the start
   pose is checked against the terrain and the world is built. Nothing is on disk yet.
2. ``serve(capture)``: the bus starts serving the world. With the bus in its own process
   (``firmware_bridge.bus_process``) the two meet in a shared-memory seam, unlinked as
   soon as both sides have mapped it; with the bus in the world's process (the clock's
   choice, ``Clock.bus_in_world``) its devices are bound to the world directly.
3. ``start_firmware(command, log, env)``: the firmware, with the bench's port
   substituted and the clock's environment added.

``close()`` stops the firmware if it still runs, stops the bus (returning its final
counters and CPU, ``bus_final``), closes the seam and the world. It is idempotent and
each step runs even when an earlier one failed.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from firmware_bridge.bus_process import BusProcess
from firmware_bridge.bus_spec import robot_bus_spec
from firmware_bridge.errors import MerbenchError
from firmware_bridge.shared_io import SharedSeam

from ..firmware_process import FirmwareProcess
from ..robot import load_robot
from ..terrain import load_terrain
from ..world import PhysicsSettings, StartPose, World, random_start
from .bus_in_world import InWorldBus
from .clock import Clock


def physics_settings(rate: float | None = None, friction: float | None = None) -> PhysicsSettings:
    """The world's defaults, with one rate for physics, servos and contacts if given."""
    s = PhysicsSettings()
    if rate:
        s = replace(s, rate=rate, servo_rate=rate, contact_rate=rate)
    if friction is not None:
        s = replace(s, terrain_friction=friction)
    return s


def check_start(start: tuple[float, float, float], field) -> None:
    """A start pose whose head is off the terrain is bad input (one line)."""
    x, y, yaw = start
    if field.length > 0 and not bool(field.inside(x, y)):
        (x0, x1), (y0, y1) = field.extent
        raise MerbenchError(f"--start {x:g},{y:g},{yaw:g}: the head is off terrain {field.name!r} "
                            f"(x in [{x0:g}, {x1:g}], y in [{y0:g}, {y1:g}] m)")


class Rig:
    """One run's world, bus, seam and firmware (see the module docstring).

    Args:
        robot, terrain: names or paths (``load_robot``, ``load_terrain``).
        clock: the run's clock: where the bus runs and on what time (``Clock``).
        seed: seeds the random start and the world.
        start: (x, y, yaw) of the head, m, m, rad; None: a seeded random start that
            keeps ``ahead`` m free in front of the head (the field's default on flat).
        transport, timing, ignore_baud: the bus's (``firmware_bridge.commands``).
        rt_priority: SCHED_FIFO priority of a bus process when permitted (0: normal).
        physics: the world's settings (``physics_settings``).

    Raises:
        MerbenchError: an unknown robot or terrain, a bus spec lacking a device, a busy
            port, a start off the terrain.
    """

    def __init__(self, robot: str, terrain: str, clock: Clock, *, seed: int = 0,
                 start: tuple[float, float, float] | None = None, ahead: float = 0.0,
                 transport: str = "pty://", timing: str = "wire", ignore_baud: bool = False,
                 rt_priority: int = 0, physics: PhysicsSettings | None = None,
                 reaper: Any = None):
        self.clock = clock
        self.robot_name = robot
        self.robot = load_robot(robot)
        self.field = load_terrain(terrain)
        self.bus_spec = robot_bus_spec(robot)
        self.timing = timing
        by_id = {i for d in self.bus_spec.devices for i in d.ids}
        missing = [s.id for s in self.robot.servos if s.id not in by_id]
        if missing or self.robot.hub_id not in by_id:
            raise MerbenchError(f"bus spec of {self.robot.name} lacks device "
                                f"{(missing or [self.robot.hub_id])[0]}")
        if start is not None:
            check_start(start, self.field)
        self.seam: SharedSeam | None = None
        self.world: World | None = None
        self.firmware: FirmwareProcess | None = None
        self.bus_final: dict[str, Any] | None = None
        self._closed = False
        # the port first: a busy port or a bad link is an error before anything is written
        if clock.bus_in_world:
            self.bus: Any = InWorldBus(self.bus_spec, transport, timing=timing,
                                       ignore_baud=ignore_baud, clock=clock.bus_time())
        else:
            self.bus = BusProcess(robot, transport, timing=timing, ignore_baud=ignore_baud,
                                  rt_priority=rt_priority, extra_args=clock.bus_process_args())
        if reaper is not None:      # before the world's seconds of building: a kill then
            for path, target in self.leftovers():          # must not leave the link
                reaper.remove(path) if target is None else reaper.remove_link(path, target)
        try:
            rng = np.random.default_rng(seed)
            if start is not None:
                pose = StartPose(*start)
            elif self.field.length > 0:
                pose = random_start(self.robot, self.field, rng, ahead=ahead)
            else:
                pose = StartPose(x=0.0)
            self.start = (pose.x, pose.y, pose.yaw)
            self.world = World(self.robot, self.field, physics or PhysicsSettings(),
                               seed=seed, start=pose)
        except BaseException:
            self.bus.stop()
            raise
        self.port: str = self.bus.port

    # -- assembly -------------------------------------------------------------------
    def serve(self, capture: str | Path | None, capture_started: float | None = None,
              repeatable: bool = False, fault_seed: int = 0) -> None:
        """Bind the clock, then let the bus serve the world (``capture``: where the bus
        traffic goes, or None; ``repeatable``: leave out of it what differs between two
        identical runs, the wall-clock start and the pty's device name)."""
        w = self.world
        self.clock.bind(w, self.bus)
        started = time.monotonic() if capture_started is None else capture_started
        if self.clock.bus_in_world:
            self.bus.serve(w, self.robot.hub_id, capture, started, repeatable=repeatable,
                           fault_seed=fault_seed)
            return
        # The bus (its own process) meets the world in the seam: slot k is joint k.
        self.seam = SharedSeam.create(len(w.joint_names))
        w.attach_seam(self.seam)
        self.bus.serve(self.seam.path, list(w.servo_ids), self.robot.hub_id, capture,
                       capture_started=started, fault_seed=fault_seed,
                       options=self.clock.bus_serve_options(self.seam))
        self.seam.unlink()

    def start_firmware(self, command: str, log_path: str | Path,
                       env: dict[str, str] | None = None) -> FirmwareProcess:
        """Start the firmware (``{port}`` in ``command`` is the bench's port)."""
        self.firmware = FirmwareProcess(command, self.port, Path(log_path), env=env)
        self.firmware.start()
        return self.firmware

    def leftovers(self) -> list[tuple[Path, str | None]]:
        """(path, symlink target or None) of what a killed run would leave: a pty link
        and its lock file made in the world's process (a bus process removes its own
        when its stdin closes)."""
        t = getattr(self.bus, "transport", None) if self.clock.bus_in_world else None
        link = getattr(t, "link", None)
        if link is None:
            return []
        return [(link, t.slave_path), (t.lock_path, None)]

    # -- what the run watches -----------------------------------------------------------
    def bus_alive(self) -> bool:
        return self.bus.alive()

    def bus_exit_code(self) -> int | None:
        return self.bus.returncode

    def watchdog_expired(self, k: int) -> bool:
        """Whether servo slot ``k``'s Bus Watchdog has expired."""
        if self.seam is not None:
            return self.seam.watchdog_expired(k)
        return self.bus.watchdog_expired(k)

    def bus_events(self) -> list[dict[str, Any]]:
        """Events the bus reported since the last call (late replies), each with its
        ``kind`` and ``t_sim``; after ``stop_bus``, the last ones it reported."""
        if self.bus_final is not None:
            out, self.bus.pending_events = self.bus.pending_events, []
            return out
        return self.bus.events()

    def bus_counts(self) -> dict[str, int]:
        """Requests, replies and error replies so far (or at the end)."""
        if self.seam is not None:
            return self.seam.bus_counts()
        return self.bus.counts()

    # -- tear-down ----------------------------------------------------------------------
    def stop_bus(self) -> dict[str, Any]:
        """Stop the bus (once) and return its final stats ({"error": ...} if it failed)."""
        if self.bus_final is None:
            try:
                self.bus_final = self.bus.stop()
            except Exception as e:  # closing must not hide the run's own outcome
                self.bus_final = {"error": str(e)}
        return self.bus_final

    def close(self) -> None:
        """Firmware, bus, seam, world: each stopped even if another fails."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.firmware is not None:
                self.firmware.stop(grace=0.5)
        finally:
            try:
                self.stop_bus()
            finally:
                try:
                    if self.seam is not None:
                        self.seam.close()
                finally:
                    if self.world is not None:
                        self.world.close()
