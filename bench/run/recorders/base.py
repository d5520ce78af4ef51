"""What every recorder of a run is: a rate, a CSV schema beside its reader, a summary part.

The run loop calls ``record(t, wall)`` after every physics step; a recorder writes when
a sample is due at its own rate (``Schedule``), keeps what its part of the summary
needs, and ``close()`` returns that part (a dict; {} when it has none).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from firmware_bridge.errors import MerbenchError

from ...run_dir import disk_full


class Schedule:
    """Samples due every ``1 / rate_hz`` s of sim time from 0; one sample per call at
    most, so a slow caller is not made to write a burst (the logs' behaviour)."""

    def __init__(self, rate_hz: float):
        self.rate_hz = float(rate_hz)
        self.next = 0.0

    def due(self, t: float) -> bool:
        if t + 1e-9 >= self.next:
            self.next += 1 / self.rate_hz
            return True
        return False


class Recorder:
    """The interface the run loop sees (see the module docstring)."""

    name = ""
    rate_hz = 0.0

    def record(self, t: float, wall: float) -> None:
        """After a physics step at sim time ``t`` s (``wall`` s since the run started, or
        None under a clock that keeps wall time out of the logs)."""

    def close(self) -> dict[str, Any]:
        """Finish the files; return this recorder's part of the summary."""
        return {}


def read_back(log, columns: Sequence[str]) -> np.ndarray:
    """The ``columns`` of what a recorder's ``log`` (a ``CsvLog``) has written so far, as
    a (rows, len(columns)) float array (empty cells NaN). Recorders keep their history
    in the CSV, not in memory, and the end-of-run figures read it back: an hour's run
    would otherwise grow by tens of MiB."""
    import pandas as pd

    try:
        log.flush()
    except OSError as e:        # a full disk: the figures use what reached it
        if not disk_full(e):
            raise
    if log.rows == 0:
        return np.zeros((0, len(columns)))
    try:
        df = pd.read_csv(log.path, usecols=list(columns), dtype=float, on_bad_lines="skip",
                         engine="c")
    except ValueError:          # a row cut short where the disk filled
        header, data = read_table(log.path, columns)
        return data[:, [header.index(c) for c in columns]][:log.rows]
    return df[list(columns)].to_numpy(float)[:log.rows]


def read_table(path: str | Path, required: Sequence[str]) -> tuple[list[str], np.ndarray]:
    """(header, (rows, columns) float array) of a recorder's CSV; empty cells are NaN
    and a cut-off last row (a killed run) is dropped.

    Raises:
        MerbenchError: unreadable, empty, or missing a ``required`` column.
    """
    path = Path(path)
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise MerbenchError(f"{path}: cannot read: {e.strerror}") from None
    if not rows:
        raise MerbenchError(f"{path}: empty file")
    header = rows[0]
    missing = [c for c in required if c not in header]
    if missing:
        raise MerbenchError(f"{path}: missing columns {', '.join(missing)}")
    data = []
    for r in rows[1:]:
        if len(r) != len(header):
            continue
        try:
            data.append([float(v) if v != "" else np.nan for v in r])
        except ValueError:
            continue
    return header, np.array(data, dtype=float).reshape(len(data), len(header))
