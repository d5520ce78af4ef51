"""In-the-loop mocap for ``merbench run``: capture when due, write Motive CSV, stream MAVLink.

Typical use by the run loop::

    rec = MocapRecorder(rig, robot_spec, world, run_dir, mavlink=MavlinkConfig())
    while running:
        world.step()
        rec.maybe_capture(world.time)
    summary["mocap"] = rec.close()
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from firmware_bridge.errors import MerbenchError
from firmware_bridge.quantiles import Quantiles

from .fast_path import FastPath, MocapFrame
from .markers import MarkerSet
from .mavlink_stream import DEFAULT_ADDRESS, MavlinkMocapStream
from .motive_csv import MotiveCsvWriter
from .natnet_stream import NatNetConfig, NatNetMocapStream
from .rig import Rig, rig_to_toml
from .tlog import TlogWriter

CSV_NAME = "mocap.csv"
TLOG_NAME = "mavlink.tlog"
RIG_NAME = "rig.toml"


@dataclass(frozen=True)
class MavlinkConfig:
    """Where and how to stream the head pose (see ``MavlinkMocapStream``)."""

    address: str = DEFAULT_ADDRESS
    rate_hz: float = 50.0
    odometry: bool = False
    also_to: tuple[str, ...] = ()      # more receivers, e.g. the firmware's own port


ERROR_RESOLUTION_M = 1e-6      # the p95's resolution (the RMS is exact)
ERROR_LIMIT_M = 0.1            # errors beyond this (a swapped marker) are kept exactly


class ErrorStats:
    """Accumulates per-marker visibility and errors against truth, in bounded memory."""

    def __init__(self, names: tuple[str, ...]):
        self.names = names
        self.frames = 0
        self.seen = np.zeros(len(names), dtype=int)
        # the errors' distribution at 1 um, for the RMS and p95 (every error kept grew an
        # hour's run by about 45 MiB)
        self._errors = Quantiles(ERROR_RESOLUTION_M, ERROR_LIMIT_M)
        self._body_errors = Quantiles(ERROR_RESOLUTION_M, ERROR_LIMIT_M)

    def add(self, measured: np.ndarray, truth: np.ndarray, body=None, body_truth=None):
        self.frames += 1
        ok = ~np.isnan(measured).any(axis=1)
        self.seen += ok
        self._errors.add(np.linalg.norm(measured[ok] - truth[ok], axis=1))
        if body is not None and body_truth is not None:
            self._body_errors.add(float(np.linalg.norm(body[0] - body_truth)))

    def summary(self) -> dict[str, Any]:
        """Visibility fraction per marker; error RMS and 95th percentile in m."""
        err = self._errors
        frac = self.seen / self.frames if self.frames else np.zeros(len(self.names))
        out: dict[str, Any] = {
            "frames": self.frames,
            "visibility": {n: round(float(f), 4) for n, f in zip(self.names, frac)},
            "visibility_mean": float(frac.mean()) if len(frac) else 0.0,
            "error_rms_m": err.rms(),
            "error_p95_m": err.percentile(95),
        }
        if self._body_errors.count:
            b = self._body_errors
            out["rigid_body_tracked"] = b.count / self.frames
            out["rigid_body_error_rms_m"] = b.rms()
        return out


class MocapRecorder:
    """Emulated OptiTrack tracking of a running world.

    Writes ``mocap.csv`` (Motive CSV), ``rig.toml`` (the rig used) and, when streaming,
    ``mavlink.tlog`` into ``out_dir``.

    Args:
        rig: the rig (its rate_hz and noise_px unless overridden here).
        robot_spec: anything with a ``markers`` list (the robot spec), or a MarkerSet.
        world: the World: ``client``, ``link_names`` and ``link_poses()``.
        out_dir: the run directory; writes ``mocap.csv`` (and ``mavlink.tlog``).
        rate_hz: capture rate, Hz (default: the rig's).
        noise_px: centroid noise sigma, px (default: the rig's).
        mavlink: stream the head pose (a MavlinkConfig, or just the address
            ``host:port`` / ``udpout:host:port``), or None.
        seed: noise seed.
        up: Motive CSV up axis, "y" or "z".
        tlog: a shared TlogWriter to record into (default: own ``mavlink.tlog`` when
            streaming).
        natnet: serve the frames over NatNet (a NatNetConfig, or the command address
            ``host[:port]``), or None.
        asset_name: the NatNet marker set of the markers off the rigid body (the robot).
    """

    def __init__(self, rig: Rig, robot_spec: Any, world: Any, out_dir: str | Path,
                 rate_hz: float | None = None, noise_px: float | None = None,
                 mavlink: MavlinkConfig | str | None = None, seed: int = 0, up: str = "y",
                 tlog: TlogWriter | None = None, dropout: float = 0.0,
                 on_view_change=None, natnet: NatNetConfig | str | None = None,
                 asset_name: str = "robot"):
        changes = {k: v for k, v in (("rate_hz", rate_hz), ("noise_px", noise_px))
                   if v is not None}
        self.rig = rig.with_settings(**changes) if changes else rig
        self.world = world
        self.markers = (robot_spec if isinstance(robot_spec, MarkerSet) else
                        MarkerSet.from_spec(robot_spec.markers, list(world.link_names)))
        self.fast = FastPath(self.rig, self.markers, world.client,
                             np.random.default_rng(seed), dropout=dropout)
        # only the links that carry markers are asked for (18 of 47 for N = 6): the same
        # poses, re-indexed
        rows = np.unique(self.markers.link_rows)
        self._rows = rows.tolist()
        self._local = replace(self.markers,
                              link_rows=np.searchsorted(rows, self.markers.link_rows))
        if isinstance(natnet, str):
            natnet = NatNetConfig(natnet)
        # first: a busy port fails before any file is opened
        self.natnet = (NatNetMocapStream(self.markers, natnet, asset_name, up)
                       if natnet is not None else None)
        self.out_dir = Path(out_dir)
        # the rig used, so `merbench mocap render` replays through the same cameras
        (self.out_dir / RIG_NAME).write_text(rig_to_toml(self.rig))
        self.csv = MotiveCsvWriter(self.out_dir / CSV_NAME, self.markers.names,
                                   self.rig.rate_hz, take_name=self.out_dir.name,
                                   rigid_body=(self.markers.rigid_body_name
                                               if len(self.markers.rigid_body) else None),
                                   # half a second of frames a write, as the run's logs
                                   up=up, flush_every=max(1, round(self.rig.rate_hz / 2)))
        self.stats = ErrorStats(self.markers.names)
        self.period = 1.0 / self.rig.rate_hz
        self.next_time: float | None = None
        self._own_tlog = False
        self.stream = None
        if isinstance(mavlink, str):
            mavlink = MavlinkConfig(mavlink)
        if mavlink is not None:
            if tlog is None:
                tlog = TlogWriter(self.out_dir / TLOG_NAME)
                self._own_tlog = True
            self.stream = MavlinkMocapStream(mavlink.address, mavlink.rate_hz,
                                             mavlink.odometry, tlog,
                                             also_to=tuple(mavlink.also_to))
        self.tlog = tlog
        self.last: MocapFrame | None = None
        self.faults = None     # a bench.faults MocapFaults while a fault script runs
        # Whether the head is inside the rig's view (framed by two or more cameras,
        # occlusion aside): a run that walks out of it is told so, not left to guess
        # from a falling visibility.
        self.on_view_change = on_view_change
        self.in_view = True
        self.left_view: list[dict[str, float]] = []
        self.out_of_view_frames = 0

    def capture(self, sim_time: float) -> MocapFrame:
        """Capture a frame now, whatever the schedule."""
        pos, quat = self.world.link_poses(self._rows)
        truth = self._local.world_positions(pos, quat)
        frame = self.fast.capture(truth, sim_time)
        if self.faults is not None:             # scripted faults (bench.faults)
            frame = self.faults.frame(frame, self.markers)
        number = self.csv.frames
        self.csv.write_frame(sim_time, frame.positions, frame.rigid_body)
        if self.natnet is not None and not (self.faults is not None and self.faults.natnet_lost):
            self.natnet.update(number, sim_time, frame, self.fast.residuals(frame))
        body_truth = None
        if len(self.markers.rigid_body):
            body_truth = np.asarray(pos)[self._local.link_rows[self.markers.rigid_body[0]]]
        self.stats.add(frame.positions, truth, frame.rigid_body, body_truth)
        self._watch_view(sim_time, body_truth if body_truth is not None
                         else np.nanmean(truth, axis=0))
        if self.stream is not None and not (self.faults is not None and self.faults.stream_lost):
            rb = frame.rigid_body
            self.stream.update(sim_time, *(rb if rb is not None else (None, None)))
            self.stream.poll()
        self.last = frame
        return frame

    def _views(self, point: np.ndarray) -> int:
        """How many cameras image ``point`` (3,) m, occlusion aside: ``views_count`` for
        one point, all cameras in one product."""
        f = self.fast
        pc = f._rot @ point + f._t
        depth = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = f._f * pc[:, :2] / depth[:, None] + f._cxy
        return int(((depth > 0) & (uv >= 0).all(axis=1) & (uv < f._size).all(axis=1)).sum())

    def _watch_view(self, t: float, head: np.ndarray) -> None:
        inside = self._views(np.asarray(head, float).reshape(3)) >= 2
        if not inside:
            self.out_of_view_frames += 1
        if inside == self.in_view:
            return
        self.in_view = inside
        where = {"t": round(float(t), 4), "x": round(float(head[0]), 4),
                 "y": round(float(head[1]), 4)}
        if not inside:
            self.left_view.append(where)
        if self.on_view_change is not None:
            self.on_view_change(inside, where)

    def maybe_capture(self, sim_time: float) -> MocapFrame | None:
        """Capture if a frame is due at ``sim_time`` (s); frames missed are skipped."""
        if self.next_time is None:
            self.next_time = sim_time
        if sim_time + 1e-9 < self.next_time:
            return None
        while self.next_time <= sim_time + 1e-9:
            self.next_time += self.period
        return self.capture(sim_time)

    def close(self) -> dict[str, Any]:
        """Finish the files; return the summary (visibility, error RMS/p95 in m)."""
        self.csv.close()
        if self.stream is not None:
            self.stream.close()
        if self.natnet is not None:
            self.natnet.close()
        if self._own_tlog and self.tlog is not None:
            self.tlog.close()
        out = self.stats.summary()
        out.update(rate_hz=self.rig.rate_hz, noise_px=self.rig.noise_px,
                   cameras=len(self.rig.cameras), csv=CSV_NAME, rig=RIG_NAME,
                   left_view=self.left_view,
                   out_of_view_s=round(self.out_of_view_frames * self.period, 4))
        if self.stream is not None:
            out["tlog"] = TLOG_NAME if self._own_tlog else str(self.tlog.path)
            out["mavlink_sent"] = self.stream.sent
        if self.natnet is not None:
            out["natnet"] = self.natnet.summary()
        return out


def require_markers(robot_spec: Any) -> None:
    """Raise a clear error when a robot spec has no markers to track."""
    if not getattr(robot_spec, "markers", None):
        raise MerbenchError("the robot spec lists no markers; mocap needs them")
