"""``truth.csv``: the head's pose and every joint angle, at 120 Hz of sim time.

Columns: ``sim_time, wall_time`` (s; wall time since the run started, empty under a
clock whose runs must be identical: lockstep), ``head_x,
head_y, head_z`` (m), ``head_qx, head_qy, head_qz, head_qw`` (the URDF frame of the base
link, module_0, not its inertial frame), then one column per joint in robot-spec order
(rad). Its summary part is the head's path (``path``), which the gait figures use.
"""

from __future__ import annotations

from array import array
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .base import Recorder, Schedule, read_table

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
        self.schedule = Schedule(RATE_HZ)
        self.on_row = on_row
        # what the summary needs, kept for the whole run: flat arrays of doubles (8 bytes
        # a number; lists of floats and tuples took ~100 bytes a sample, and an hour's
        # run grew by hundreds of MiB)
        self.t = array("d")
        self.xy = Points()

    def record(self, t: float, wall: float) -> None:
        if not self.schedule.due(t):
            return
        pos, quat = self.world.head_pose()
        q = self.world.joint_positions()
        self.log.write([f"{t:.6f}", "" if wall is None else f"{wall:.6f}", *(f"{v:.6f}" for v in pos),
                        *(f"{v:.6f}" for v in quat), *(f"{v:.6f}" for v in q)])
        self.t.append(t)
        self.xy.append((pos[0], pos[1]))
        if self.on_row is not None:
            self.on_row(t, pos, quat, q)

    def path(self) -> tuple[np.ndarray, np.ndarray]:
        """(sample times (n,) s, head positions (n, 2) m) recorded so far."""
        return np.array(self.t, float), self.xy.array()


class Points:
    """A growing list of (x, y) pairs in two arrays of doubles: ``append((x, y))``,
    ``len``, ``points[i] -> (x, y)``, ``array() -> (n, 2)``."""

    def __init__(self) -> None:
        self.x, self.y = array("d"), array("d")

    def append(self, p) -> None:
        self.x.append(p[0])
        self.y.append(p[1])

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i: int) -> tuple[float, float]:
        return (self.x[i], self.y[i])

    def array(self) -> np.ndarray:
        # copies: a view would lock the arrays against growing
        return np.stack([np.array(self.x, float), np.array(self.y, float)],
                        axis=1).reshape(-1, 2)
