"""Mocap faults: markers occluded or swapped, the MAVLink or NatNet stream lost.

The ``MocapRecorder`` passes each captured frame through ``MocapFaults.frame`` when it
has one (``recorder.faults``): an occluded marker is missing from that frame (NaN, an
empty cell in the Motive CSV), two swapped markers trade places (a labelling error),
and the head's rigid body is solved again from what is left, as Motive would. While
``stream_lost`` the pose is not sent on the MAVLink stream, while ``natnet_lost`` no
frame goes out on the NatNet stream.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Sequence

import numpy as np


class MocapFaults:
    """The mocap faults in force, by fault number."""

    def __init__(self) -> None:
        self._occluded: dict[int, list[int] | None] = {}   # None: every marker
        self._swapped: dict[int, tuple[int, int]] = {}
        self._lost: set[int] = set()
        self._natnet_lost: set[int] = set()

    def set(self, n: int, kind: str, markers: Sequence[str], on: bool,
            names: Sequence[str]) -> None:
        """Start (``on``) or end fault ``n`` of ``kind`` on the named markers."""
        idx = [list(names).index(m) for m in markers]
        table = {"markers_occluded": self._occluded, "markers_swapped": self._swapped}.get(kind)
        if kind in ("mavlink_lost", "natnet_lost"):
            lost = self._lost if kind == "mavlink_lost" else self._natnet_lost
            (lost.add if on else lost.discard)(n)
        elif table is not None and on:
            table[n] = (idx or None) if kind == "markers_occluded" else (idx[0], idx[1])
        elif table is not None:
            table.pop(n, None)

    @property
    def active(self) -> bool:
        return bool(self._occluded or self._swapped)

    @property
    def stream_lost(self) -> bool:
        return bool(self._lost)

    @property
    def natnet_lost(self) -> bool:
        return bool(self._natnet_lost)

    def frame(self, frame: Any, markers: Any) -> Any:
        """The frame as the faulty rig gives it (the same object when nothing acts)."""
        if not self.active:
            return frame
        pos = np.array(frame.positions, dtype=float, copy=True)
        for a, b in self._swapped.values():
            pos[[a, b]] = pos[[b, a]]
        for idx in self._occluded.values():
            pos[idx if idx is not None else slice(None)] = np.nan
        return replace(frame, positions=pos, rigid_body=markers.rigid_body_pose(pos))
