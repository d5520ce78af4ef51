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
        self.schedule = Schedule(RATE_HZ)
        self.first_goal = f"{world.joint_names[0]}_goal" if world.joint_names else None

    def record(self, t: float, wall: float) -> None:
        if not self.schedule.due(t):
            return
        goal, present, vel, cur = self.world.servo_table()
        row = [f"{t:.6f}"]
        for g, p, v, c in zip(goal, present, vel, cur):
            row += [f"{g:.5f}", f"{p:.5f}", f"{v:.4f}", f"{c:.4f}"]
        self.log.write(row)

    def goals(self) -> tuple[np.ndarray, np.ndarray]:
        """(sample times (n,) s, the first joint's goal (n,) rad) written so far (read
        back from the CSV)."""
        if self.first_goal is None:
            return np.arange(self.log.rows) / RATE_HZ, np.zeros(self.log.rows)
        g = read_back(self.log, (self.first_goal,))[:, 0]
        return np.arange(len(g)) / RATE_HZ, g
