"""``contacts.csv``: the contact hub's bitmask and every foot, at 100 Hz.

Columns: ``sim_time`` (s), ``mask`` (the hub's Contact Mask: bit ``hub_bit(foot)`` set
while that foot touches), then one 0/1 column per foot in hub-bit order. Its summary
part is the contact matrix (``matrix``), from which the duty factor is measured.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ...run_dir import LINE_END
from .base import Recorder, Schedule, read_back, read_table

NAME = "contacts.csv"
RATE_HZ = 100.0


def columns(foot_names: Sequence[str]) -> list[str]:
    return ["sim_time", "mask", *foot_names]


def read_contacts(path: str | Path) -> tuple[list[str], np.ndarray]:
    """(column names, (rows, columns) float array) of a contacts.csv."""
    return read_table(path, ("sim_time", "mask"))


class ContactRecorder(Recorder):
    name = NAME
    rate_hz = RATE_HZ

    def __init__(self, rd, world, robot):
        self.world = world
        self.bits = [robot.hub_bit(f) for f in world.foot_names]
        self.log = rd.csv(NAME, columns(world.foot_names))
        self._row = "%.6f,%d" + ",%d" * len(world.foot_names) + LINE_END
        self.schedule = Schedule(RATE_HZ)
        self.foot_columns = list(world.foot_names)

    def record(self, t: float, wall: float) -> None:
        if not self.schedule.due(t):
            return
        c = self.world.foot_contacts().tolist()
        mask = sum(1 << b for b, on in zip(self.bits, c) if on)
        self.log.write_line(self._row % (t, mask, *c))

    def matrix(self) -> tuple[np.ndarray, np.ndarray]:
        """(sample times (n,) s, contacts (n, feet) bool) written so far (read back from
        the CSV)."""
        if not self.foot_columns:
            return np.arange(self.log.rows) / RATE_HZ, np.zeros((self.log.rows, 0), bool)
        m = read_back(self.log, self.foot_columns) > 0.5
        return np.arange(len(m)) / RATE_HZ, m
