"""``servos.csv``: every servo's goal, present position, velocity and current, at 100 Hz.

Columns: ``sim_time`` (s), then for each joint ``j`` in robot-spec order ``j_goal,
j_present`` (rad), ``j_velocity`` (rad/s), ``j_current`` (A). Its summary part is the
first joint's goal over time (``goals``), from which the gait's start and period are
found.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ...run_dir import LINE_END
from .base import Recorder, Schedule, read_back, read_table

NAME = "servos.csv"
RATE_HZ = 100.0
FIELDS = ("goal", "present", "velocity", "current")


def columns(joint_names: Sequence[str]) -> list[str]:
    return ["sim_time", *(f"{j}_{f}" for j in joint_names for f in FIELDS)]


def read_servos(path: str | Path) -> tuple[list[str], np.ndarray]:
    """(column names, (rows, columns) float array) of a servos.csv."""
    return read_table(path, ("sim_time",))


class ServoRecorder(Recorder):
    name = NAME
    rate_hz = RATE_HZ

    def __init__(self, rd, world):
        self.world = world
        self.log = rd.csv(NAME, columns(world.joint_names))
        # goal, present %.5f; velocity, current %.4f (rad, rad/s, A)
        self._row = "%.6f" + ",%.5f,%.5f,%.4f,%.4f" * len(world.joint_names) + LINE_END
        self.schedule = Schedule(RATE_HZ)
        self.first_goal = f"{world.joint_names[0]}_goal" if world.joint_names else None

    def record(self, t: float, wall: float) -> None:
        if not self.schedule.due(t):
            return
        table = np.stack(self.world.servo_table(), axis=1)     # rows: joints, as FIELDS
        self.log.write_line(self._row % (t, *table.ravel().tolist()))

    def goals(self) -> tuple[np.ndarray, np.ndarray]:
        """(sample times (n,) s, the first joint's goal (n,) rad) written so far (read
        back from the CSV)."""
        if self.first_goal is None:
            return np.arange(self.log.rows) / RATE_HZ, np.zeros(self.log.rows)
        g = read_back(self.log, (self.first_goal,))[:, 0]
        return np.arange(len(g)) / RATE_HZ, g
