"""Motive CSV (export format 1.23): a writer that streams frames and a reader.

Layout written (one rigid body, then the labelled markers)::

    Format Version,1.23,Take Name,T,Capture Frame Rate,120.000000,Export Frame Rate,
        120.000000,Capture Start Time,2026-01-02 03.04.05.000 PM,Total Frames in Take,N,
        Total Exported Frames,N,Rotation Type,Quaternion,Length Units,Meters,
        Coordinate Space,Global
    (blank)
    ,Type,Rigid Body,Rigid Body,...(7),Marker,Marker,Marker,...
    ,Name,head,head,...,yaw_0,yaw_0,yaw_0,...
    ,ID,1,1,...,2,2,2,...
    ,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Position,...
    Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,X,Y,Z,...
    0,0.000000,...

Positions are in meters in Motive's frame (Y-up by default, see ``frames``); a missing
marker or rigid body is empty cells. The writer flushes every frame and writes the frame
counts in the header at ``close()``; until then they read 0, and the reader takes the
data rows as the truth, so a killed run's file stays readable.
"""

from __future__ import annotations

import csv
import datetime as _dt
import io
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from firmware_bridge.errors import MerbenchError

from .frames import MOTIVE_Z_UP, convert_points, convert_quat, motive_axes

FORMAT_VERSION = "1.23"
HEADER_KEYS = ("Format Version", "Take Name", "Capture Frame Rate", "Export Frame Rate",
               "Capture Start Time", "Total Frames in Take", "Total Exported Frames",
               "Rotation Type", "Length Units", "Coordinate Space")


def _cells(values: np.ndarray) -> list[str]:
    """Cells of many numbers at once: empty for NaN (a missing marker), else %.6f."""
    return ["" if v != v else f"{v:.6f}" for v in np.asarray(values, float).ravel().tolist()]


class MotiveCsvWriter:
    """Streams mocap frames to a Motive 1.23 CSV file.

    Args:
        path: the file to write.
        marker_names: labelled markers, in column order.
        rate_hz: capture (and export) frame rate, Hz.
        take_name: Motive's take name (default: the file's stem).
        rigid_body: the rigid body's name, or None for markers only.
        up: "y" (Motive's default) or "z".
        start_time: capture start (default: now).
        flush_every: frames between flushes (1: every frame).
    """

    def __init__(self, path: str | Path, marker_names: Sequence[str], rate_hz: float,
                 take_name: str | None = None, rigid_body: str | None = "head",
                 up: str = "y", start_time: _dt.datetime | None = None,
                 flush_every: int = 1):
        self.path = Path(path)
        self.marker_names = list(marker_names)
        self.rate_hz = float(rate_hz)
        self.take_name = take_name or self.path.stem
        self.rigid_body = rigid_body
        self.axes = motive_axes(up)
        self.start_time = start_time or _dt.datetime.now()
        self.flush_every = max(1, int(flush_every))
        self.frames = 0
        self._file = open(self.path, "w", newline="")
        self._csv = csv.writer(self._file, lineterminator="\n")
        for row in self._header_rows(0):
            self._csv.writerow(row)
        self._file.flush()

    # -- header -----------------------------------------------------------------------
    def _info_row(self, frames: int) -> list[str]:
        t = self.start_time
        start = t.strftime("%Y-%m-%d %I.%M.%S.") + f"{t.microsecond // 1000:03d} " + \
            t.strftime("%p")
        values = (FORMAT_VERSION, self.take_name, f"{self.rate_hz:.6f}", f"{self.rate_hz:.6f}",
                  start, str(frames), str(frames), "Quaternion", "Meters", "Global")
        return [x for kv in zip(HEADER_KEYS, values) for x in kv]

    def _header_rows(self, frames: int) -> list[list[str]]:
        types, names, ids, kinds, axes = ["", "Type"], ["", "Name"], ["", "ID"], ["", ""], \
            ["Frame", "Time (Seconds)"]
        next_id = 1
        if self.rigid_body is not None:
            types += ["Rigid Body"] * 7
            names += [self.rigid_body] * 7
            ids += [str(next_id)] * 7
            kinds += ["Rotation"] * 4 + ["Position"] * 3
            axes += ["X", "Y", "Z", "W", "X", "Y", "Z"]
            next_id += 1
        for name in self.marker_names:
            types += ["Marker"] * 3
            names += [name] * 3
            ids += [str(next_id)] * 3
            kinds += ["Position"] * 3
            axes += ["X", "Y", "Z"]
            next_id += 1
        return [self._info_row(frames), [], types, names, ids, kinds, axes]

    # -- frames -----------------------------------------------------------------------
    def write_frame(self, time_s: float, markers: np.ndarray,
                    rigid_body: tuple[np.ndarray, np.ndarray] | None = None,
                    frame: int | None = None) -> None:
        """Append one frame.

        Args:
            time_s: time since the start of the take, s.
            markers: (m, 3) world positions, m, NaN rows for missing markers.
            rigid_body: (position (3,), quaternion xyzw (4,)) in the world, or None when
                not tracked this frame.
            frame: its frame number (default: the rows written so far).
        """
        row = [str(self.frames if frame is None else int(frame)), f"{time_s:.6f}"]
        if self.rigid_body is not None:
            if rigid_body is None:
                row += [""] * 7
            else:
                # Z-up is the world's axes: the quaternion as given (no round trip)
                q = rigid_body[1] if self.axes is MOTIVE_Z_UP else \
                    convert_quat(self.axes, rigid_body[1])
                p = convert_points(self.axes, rigid_body[0])
                row += _cells(q) + _cells(p)
        m = convert_points(self.axes, np.asarray(markers, dtype=float).reshape(-1, 3))
        if len(m) != len(self.marker_names):
            raise ValueError(f"expected {len(self.marker_names)} markers, got {len(m)}")
        row += _cells(m)
        self._csv.writerow(row)
        self.frames += 1
        if self.frames % self.flush_every == 0:
            self._file.flush()

    def close(self) -> None:
        """Write the final frame counts into the header (atomic rewrite) and close."""
        if self._file.closed:
            return
        self._file.close()
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(self.path, newline="") as src, open(tmp, "w", newline="") as dst:
            src.readline()
            csv.writer(dst, lineterminator="\n").writerow(self._info_row(self.frames))
            while chunk := src.read(1 << 20):
                dst.write(chunk)
        os.replace(tmp, self.path)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass
class MotiveTake:
    """A Motive CSV read back.

    Attributes:
        header: the first row's key/value pairs (strings).
        marker_names: labelled markers in column order.
        frames: (f,) frame numbers; times: (f,) s.
        markers: (f, m, 3) positions in the file's frame (or the world, see reader), NaN
            where missing.
        rigid_bodies: name -> (positions (f, 3), quaternions xyzw (f, 4)), NaN where
            missing.
    """

    header: dict[str, str]
    marker_names: list[str]
    frames: np.ndarray
    times: np.ndarray
    markers: np.ndarray
    rigid_bodies: dict[str, tuple[np.ndarray, np.ndarray]]


def _float(s: str) -> float:
    return float(s) if s.strip() else np.nan


def read_motive_csv(path: str | Path, to_world: str | None = None) -> MotiveTake:
    """Read a Motive 1.23 CSV (ours or Motive's: marker and rigid-body columns).

    Args:
        path: the file.
        to_world: None keeps the file's frame; "y" or "z" names the file's up axis and
            converts positions and orientations back to the world frame.

    Frame counts in the header may be missing or stale (a killed run); a truncated last
    row is dropped.
    """
    path = Path(path)
    try:
        with open(path, newline="") as f:
            text = f.read()
    except OSError as e:
        raise MerbenchError(f"{path}: cannot read: {e.strerror}") from None
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or len(rows[0]) < 2 or rows[0][0] != "Format Version":
        raise MerbenchError(f"{path}: not a Motive CSV (no Format Version header)")
    first = rows[0]
    header = {first[i]: first[i + 1] for i in range(0, len(first) - 1, 2)}
    try:
        at = next(i for i, r in enumerate(rows) if r[:1] == ["Frame"])
    except StopIteration:
        raise MerbenchError(f"{path}: no 'Frame' column row") from None
    by_label = {r[1] if len(r) > 1 else "": r for r in rows[1:at] if r}
    types, names = by_label.get("Type"), by_label.get("Name")
    if types is None or names is None:
        raise MerbenchError(f"{path}: missing the Type or Name row")
    kinds, axes = rows[at - 1], rows[at]
    width = len(axes)
    data = [r for r in rows[at + 1:] if len(r) == width]
    table = np.array([[_float(s) for s in r] for r in data]).reshape(len(data), width)
    marker_cols: dict[str, dict[str, int]] = {}
    body_cols: dict[str, dict[str, int]] = {}
    for j in range(2, width):
        kind = "R" if kinds[j] == "Rotation" else "P"
        target = marker_cols if types[j] == "Marker" else body_cols
        if types[j] in ("Marker", "Rigid Body"):
            target.setdefault(names[j], {})[kind + axes[j]] = j
    c = None if to_world is None else motive_axes(to_world)
    marker_names = list(marker_cols)
    markers = np.stack([table[:, [marker_cols[n]["P" + a] for a in "XYZ"]] for n in
                        marker_names], axis=1) if marker_names else np.zeros((len(data), 0, 3))
    if c is not None:
        markers = markers @ c  # p_world = C^T p_motive
    bodies = {}
    for name, cols in body_cols.items():
        pos = table[:, [cols["P" + a] for a in "XYZ"]]
        quat = table[:, [cols["R" + a] for a in "XYZW"]]
        if c is not None:
            pos = pos @ c
            quat = np.array([q if np.isnan(q).any() else convert_quat(c.T, q) for q in quat])
            quat = quat.reshape(len(data), 4)
        bodies[name] = (pos, quat)
    return MotiveTake(header, marker_names, table[:, 0].astype(int) if len(data) else
                      np.zeros(0, int), table[:, 1] if len(data) else np.zeros(0),
                      markers, bodies)
