"""Emulated OptiTrack in the loop: ``mocap.csv`` (Motive CSV), ``rig.toml`` and, when
streaming, ``mavlink.tlog``; and the in-loop image path (``mocap_image.csv``).

The schemas and readers live with the mocap itself: ``bench.mocap.motive_csv`` (Motive
CSV 1.23, Y-up, metres, empty cells when occluded) and ``bench.mocap.live_image``. Their
summary parts: ``mocap`` (frames, visibility, error RMS/p95 in m) and ``mocap_image``.
"""

from __future__ import annotations

from typing import Any

from .base import Recorder


class MocapRecorder(Recorder):
    """The fast path at the rig's rate (120 Hz unless ``rate_hz``)."""

    name = "mocap.csv"

    def __init__(self, rd, world, robot, field, *, rate_hz=None, noise_px=None,
                 mavlink=None, seed=0, natnet=None):
        from ...mocap.recorder import MocapRecorder as Fast
        from ...mocap.rig import rig_for_terrain

        def view_changed(inside: bool, where: dict) -> None:
            rd.events.emit("mocap_back_in_view" if inside else "mocap_left_view", **where)

        self.fast = Fast(rig_for_terrain(field), robot, world, rd.path, rate_hz=rate_hz,
                         noise_px=noise_px, mavlink=mavlink, seed=seed,
                         on_view_change=view_changed, natnet=natnet, asset_name=robot.name)
        self.rate_hz = self.fast.rig.rate_hz

    def record(self, t: float, wall: float) -> None:
        self.fast.maybe_capture(t)

    def close(self) -> dict[str, Any]:
        try:
            return self.fast.close()
        except Exception as e:  # the mocap failing must not lose the run
            return {"error": str(e)}


class LiveImageRecorder(Recorder):
    """The image path (render, detect, triangulate) at ``rate_hz`` in a process of its
    own, offered the poses ``truth.csv`` records (``offer`` is a ``TruthRecorder``'s
    ``on_row``); frames it cannot keep up with are dropped."""

    name = "mocap_image.csv"

    def __init__(self, rd, robot: str, terrain: str, rate_hz: float, seed: int = 0):
        from ...mocap.live_image import LiveImagePath
        from ...mocap.recorder import RIG_NAME

        self.path = LiveImagePath(robot, terrain, rd.file(RIG_NAME), rd.path, rate_hz, seed=seed)
        self.rate_hz = rate_hz

    def offer(self, t, pos, quat, q) -> None:
        self.path.maybe_offer(t, pos, quat, q)

    def close(self) -> dict[str, Any]:
        try:
            return self.path.close()
        except Exception as e:  # nor the image path
            return {"error": str(e)}
