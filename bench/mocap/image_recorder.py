"""The image path as a recorder: pose the robot, render every camera, detect, triangulate,
and write the frame to ``mocap_image.csv`` and one camera's overhead video.

Shared by the offline render (``render_run``) and the in-loop, low-rate image path
(``live_image``). Output files go into a run directory beside the fast path's.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from firmware_bridge.errors import MerbenchError

from .image_path import ImagePath, draw_detections, open_video
from .markers import MarkerSet
from .motive_csv import MotiveCsvWriter
from .recorder import ErrorStats
from .replay import ReplayScene
from .rig import Rig

CSV_NAME = "mocap_image.csv"
VIDEO_NAME = "mocap_overhead.mp4"


class ImageRecorder:
    """Renders poses of one robot over one terrain through a rig.

    Args:
        spec: the robot spec (``bench.robot``): URDF, joint order, markers.
        field: the terrain (a Stepfield) or None for a bare floor.
        rig: the camera rig at the render size.
        out_dir: where ``mocap_image.csv`` and ``mocap_overhead.mp4`` go.
        fps: the CSV's frame rate and the video's, Hz.
        camera: index of the camera in the video.
    """

    def __init__(self, spec: Any, field: Any, rig: Rig, out_dir: str | Path, fps: float,
                 camera: int = 0, seed: int = 0):
        from bench.robot import urdf_file

        if not 0 <= camera < len(rig.cameras):
            raise MerbenchError(f"camera index {camera} out of range (rig has {len(rig.cameras)})")
        out_dir = Path(out_dir)
        self.camera = camera
        self.rig = rig
        self.scene = ReplayScene(urdf_file(spec), list(spec.joint_names()), field)
        try:
            self.markers = MarkerSet.from_spec(spec.markers, self.scene.link_names)
            self.path = ImagePath(self.scene.client, rig, self.markers,
                                  np.random.default_rng(seed))
            cam = rig.cameras[camera]
            self.writer, self.video = open_video(out_dir / VIDEO_NAME, fps, (cam.width, cam.height))
            self.stats = ErrorStats(self.markers.names)
            self.csv = MotiveCsvWriter(out_dir / CSV_NAME, self.markers.names, fps,
                                       take_name=out_dir.name,
                                       rigid_body=self.markers.rigid_body_name
                                       if len(self.markers.rigid_body) else None)
        except BaseException:
            self.scene.close()
            raise
        self.frames = 0

    def frame(self, t: float, head_position, head_quaternion, joint_angles) -> None:
        """Render the robot at this pose (base link frame m / xyzw, joint angles rad in
        spec order) at sim time ``t`` s, and record the frame."""
        self.scene.set_pose(head_position, head_quaternion, joint_angles)
        truth = self.markers.world_positions(*self.scene.link_poses())
        frame, images = self.path.capture(truth, float(t), keep_images=True)
        self.csv.write_frame(frame.time, frame.positions, frame.rigid_body)
        self.stats.add(frame.positions, truth)
        im = images[self.camera]
        self.writer.write(draw_detections(im.rgb, im))
        self.frames += 1

    def close(self) -> dict[str, Any]:
        """Finish the files; the summary: frames, visibility, error vs truth (m), files."""
        try:
            self.csv.close()
            self.writer.release()
        finally:
            self.scene.close()
        summary = self.stats.summary()
        summary.update(csv=CSV_NAME, video=Path(self.video).name,
                       camera=self.rig.cameras[self.camera].name, frames=self.frames)
        return summary
