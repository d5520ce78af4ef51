"""The study's tidy tables: ``trials.csv`` (one row a trial) and ``cycles.csv`` (one row
a gait cycle of a trial). Appended one trial at a time, flushed and fsynced, so a crash
loses at most the trial that was running; ``pandas.read_csv(path)`` reads either.

Empty cells are missing values (a T_D=60 never reached, a firmware default).
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any, Iterable

TRIAL_COLUMNS = (
    "study", "condition", "robot", "n_pairs", "foot", "terrain", "mode",
    "a_b", "a_p", "a_leg", "s_n", "period_s", "trial", "seed",
    "start_x_m", "start_y_m", "start_yaw_rad",
    "distance_cm", "cm_per_cycle", "bl_per_cycle", "t_d60_s", "duty_factor",
    "cycles", "gait_period_s", "stop_reason", "exit_code", "sim_time_s", "wall_time_s",
    "run_dir",
    # fault studies (docs/faults.md): empty for the others
    "fault", "fault_start_s", "firmware_exit_code", "torque_on_at_end", "kept_running",
    "survived", "detected",
)
CYCLE_COLUMNS = ("condition", "trial", "cycle", "t_end_s", "stride_cm", "displacement_cm",
                 "displacement_bl")


class AppendTable:
    """A CSV file with a fixed header, opened for appending; each ``append`` is durable.

    An existing file must have the same header (a table of another format is an
    error, never silently extended). A last line cut short by a crash is dropped.
    """

    def __init__(self, path: Path, columns: Iterable[str]):
        self.path = Path(path)
        self.columns = tuple(columns)
        if self.path.exists() and self.path.stat().st_size:
            self._repair()
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "w", newline="") as f:
                csv.writer(f).writerow(self.columns)
                f.flush()
                os.fsync(f.fileno())

    def _repair(self) -> None:
        from firmware_bridge.errors import MerbenchError

        data = self.path.read_bytes()
        header = data.split(b"\n", 1)[0].decode().strip().split(",")
        if tuple(header) != self.columns:
            raise MerbenchError(f"{self.path}: not a table of this format (header {header[:3]}...)")
        if not data.endswith(b"\n"):  # a row cut short: drop it, its trial runs again
            keep = data[: data.rfind(b"\n") + 1]
            with open(self.path, "wb") as f:
                f.write(keep)
                f.flush()
                os.fsync(f.fileno())

    def rows(self) -> list[dict[str, str]]:
        with open(self.path, newline="") as f:
            return list(csv.DictReader(f))

    def append(self, rows: Iterable[dict[str, Any]]) -> None:
        with open(self.path, "a", newline="") as f:
            w = csv.writer(f)
            for r in rows:
                w.writerow(["" if r.get(c) is None else r.get(c) for c in self.columns])
            f.flush()
            os.fsync(f.fileno())


    def keep_only(self, keys: set[tuple[str, int]]) -> None:
        """Drop the rows whose (condition, trial) is not in ``keys`` (rewritten atomically)."""
        rows = self.rows()
        keep = [r for r in rows if (r["condition"], int(r["trial"])) in keys]
        if len(keep) == len(rows):
            return
        tmp = self.path.with_suffix(".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(self.columns)
            for r in keep:
                w.writerow([r.get(c, "") for c in self.columns])
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)


def done_keys(table: AppendTable) -> set[tuple[str, int]]:
    """The (condition, trial) of every trial already in ``trials.csv``."""
    return {(r["condition"], int(r["trial"])) for r in table.rows()}
