"""Offline image path over a finished run: replay truth.csv, render, detect, triangulate.

Writes into the run directory ``mocap_image.csv`` (Motive CSV, like the fast path's
``mocap.csv``) and ``mocap_overhead.mp4`` (or ``.avi``): one camera's render with the
detections circled.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


from firmware_bridge.errors import MerbenchError

from .image_recorder import ImageRecorder
from .recorder import RIG_NAME
from .replay import HEAD_COLUMNS, meta_name, read_meta, read_truth
from .rig import Rig, load_rig, rig_for_terrain


def run_rig(run_dir: Path, field, rig_path: str | Path | None) -> Rig:
    """The rig given, else the run's own ``rig.toml``, else the automatic one."""
    if rig_path is not None:
        return load_rig(rig_path)
    if (run_dir / RIG_NAME).exists():
        return load_rig(run_dir / RIG_NAME)
    if field is None:
        raise MerbenchError(f"{run_dir}: no rig.toml and no terrain to place a rig over")
    return rig_for_terrain(field)


def render_run(run_dir: str | Path, rig_path: str | Path | None = None,
               size: tuple[int, int] = (640, 512), camera: int = 0, every: int = 1,
               max_frames: int | None = None, seed: int = 0,
               progress=None) -> dict[str, Any]:
    """Render a run's truth through the image path.

    Args:
        run_dir: the run directory (meta.json, truth.csv).
        rig_path: a rig spec to use instead of the run's.
        size: render resolution (width, height), px; the rig's field of view is kept.
        camera: index of the camera in the video.
        every: render every n-th truth row.
        max_frames: stop after this many frames.
        progress: optional callable(done, total).

    Returns:
        A summary: frames, visibility, error vs truth (RMS, p95, m), output files.
    """
    from bench.robot import load_robot
    from bench.terrain import load_terrain

    run_dir = Path(run_dir)
    meta = read_meta(run_dir)
    robot_name = meta_name(meta, "robot")
    if robot_name is None:
        raise MerbenchError(f"{run_dir}/meta.json: names no robot")
    spec = load_robot(robot_name)
    terrain = meta_name(meta, "terrain")
    field = load_terrain(terrain) if terrain else None
    rig = run_rig(run_dir, field, rig_path).with_size(*size)
    if not 0 <= camera < len(rig.cameras):
        raise MerbenchError(f"camera index {camera} out of range (rig has {len(rig.cameras)})")
    header, rows = read_truth(run_dir / "truth.csv")
    joints = list(spec.joint_names())
    missing = [j for j in joints if j not in header]
    if missing:
        raise MerbenchError(f"truth.csv lacks joint columns {', '.join(missing[:3])}...")
    head_idx = [header.index(c) for c in HEAD_COLUMNS]
    joint_idx = [header.index(j) for j in joints]
    t_idx = header.index("sim_time")
    rows = rows[::max(1, every)]
    if max_frames is not None:
        rows = rows[:max_frames]
    rec = ImageRecorder(spec, field, rig, run_dir, fps=rig.rate_hz / max(1, every),
                        camera=camera, seed=seed)
    try:
        for k, row in enumerate(rows):
            rec.frame(float(row[t_idx]), row[head_idx[:3]], row[head_idx[3:]], row[joint_idx])
            if progress is not None:
                progress(k + 1, len(rows))
    finally:
        summary = rec.close()
    summary.update(size=list(size))
    return summary
