"""``truth.csv``: the head's pose and every joint angle, at 120 Hz of sim time.

Columns: ``sim_time, wall_time`` (s; wall time since the run started, empty under a
clock whose runs must be identical: lockstep), ``head_x,
head_y, head_z`` (m), ``head_qx, head_qy, head_qz, head_qw`` (the URDF frame of the base
link, module_0, not its inertial frame), then one column per joint in robot-spec order
(rad). Its summary part is the head's path (``path``), which the gait figures use.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ...run_dir import LINE_END
from .base import Recorder, Schedule, read_back, read_table

NAME = "truth.csv"
RATE_HZ = 120.0
HEAD_COLUMNS = ("head_x", "head_y", "head_z", "head_qx", "head_qy", "head_qz", "head_qw")


def columns(joint_names: Sequence[str]) -> list[str]:
    return ["sim_time", "wall_time", *HEAD_COLUMNS, *joint_names]


def read_truth(path: str | Path) -> tuple[list[str], np.ndarray]:
    """(column names, (rows, columns) float array) of a truth.csv."""
    return read_table(path, ("sim_time",) + HEAD_COLUMNS)


class TruthRecorder(Recorder):
    """Writes ``truth.csv`` from ``world``; ``on_row(t, pos, quat, q)`` hears every row
    written (the live image path renders from them)."""

    name = NAME
    rate_hz = RATE_HZ

    def __init__(self, rd, world, on_row: Callable[..., Any] | None = None):
        self.world = world
        self.log = rd.csv(NAME, columns(world.joint_names))
        cells = ",".join(["%.6f"] * (len(HEAD_COLUMNS) + len(world.joint_names)))
        self._row = f"%.6f,%.6f,{cells}{LINE_END}"
        self._row_no_wall = f"%.6f,,{cells}{LINE_END}"     # wall time kept out of the log
        self.schedule = Schedule(RATE_HZ)
        self.on_row = on_row
        self.first_xy: tuple[float, float] | None = None     # the head's, m
        self.last_xy: tuple[float, float] | None = None

    def record(self, t: float, wall: float) -> None:
        if not self.schedule.due(t):
            return
        pos, quat = self.world.head_pose()
        q = self.world.joint_positions()
        if wall is None:
            self.log.write_line(self._row_no_wall % (t, *pos.tolist(), *quat.tolist(),
                                                     *q.tolist()))
        else:
            self.log.write_line(self._row % (t, wall, *pos.tolist(), *quat.tolist(),
                                             *q.tolist()))
        self.last_xy = (float(pos[0]), float(pos[1]))
        if self.first_xy is None:
            self.first_xy = self.last_xy
        if self.on_row is not None:
            self.on_row(t, pos, quat, q)

    def path(self) -> tuple[np.ndarray, np.ndarray]:
        """(sample times (n,) s, head positions (n, 2) m) written so far (read back from
        the CSV, at its 6 decimals)."""
        a = read_back(self.log, ("sim_time", "head_x", "head_y"))
        return a[:, 0].copy(), a[:, 1:3].copy()
