"""A Motive CSV export of a real take, imported into a run directory after the fact.

``import_take(run_dir, take_csv)`` writes the take as the run's ``mocap.csv`` (the layout
``motive_csv`` writes: the rigid body, then every marker; metres; Motive's frame kept),
its rows on the run's clock, and makes the run's summary and plots use it:

- time: run time = take time + offset. The offset is ``offset`` when given, else the
  take's ``Capture Start Time`` (the Motive PC's local time, to the millisecond) minus
  the run's start (``meta.json``: ``started_unix``, which ``merbench tap`` writes, else
  ``created_utc``, to the second), so give it when the two PCs' clocks differ. Rows outside the run
  (before 0 s, after its ``sim_time_s``) are dropped and counted;
- units: the export's ``Length Units`` (Meters, Centimeters or Millimeters) -> metres;
- summary: a ``mocap`` part (source, take, offset, frames, the rigid body's tracked
  fraction, and how far and how fast it went: ``bench.analysis.locomotion`` of its path,
  the period from its yaw wave);
- plots: the rigid body's path over the run's terrain and its displacement:
  ``trajectory.png`` and ``displacement.png`` for a run without ``truth.csv`` (a real
  run), else ``trajectory_mocap.png`` and ``displacement_mocap.png`` beside the
  simulation's own.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from firmware_bridge.errors import MerbenchError

from .frames import convert_quat, motive_axes
from .motive_csv import MotiveCsvWriter, read_motive_csv
from .recorder import CSV_NAME

UNITS = {"Meters": 1.0, "Centimeters": 0.01, "Millimeters": 0.001}
START_FORMAT = "%Y-%m-%d %I.%M.%S.%f %p"     # Motive: 2019-09-18 04.30.02.695 PM


def capture_start(header: dict[str, str]) -> _dt.datetime | None:
    """The take's Capture Start Time (aware, in this machine's local zone), or None."""
    text = header.get("Capture Start Time", "")
    try:
        return _dt.datetime.strptime(text, START_FORMAT).astimezone()
    except ValueError:
        return None


def run_start(meta: dict[str, Any]) -> _dt.datetime | None:
    """When the run's clock read 0 (``started_unix``, else ``created_utc``), or None."""
    if isinstance(meta.get("started_unix"), (int, float)):
        return _dt.datetime.fromtimestamp(meta["started_unix"], _dt.timezone.utc)
    try:
        return _dt.datetime.fromisoformat(meta["created_utc"])
    except (KeyError, TypeError, ValueError):
        return None


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as e:
        raise MerbenchError(f"{path}: unreadable ({e})") from None


def import_take(run_dir: str | Path, take_csv: str | Path, offset: float | None = None,
                up: str = "y", rigid_body: str | None = None, replace: bool = False,
                plots: bool = True) -> dict[str, Any]:
    """Import a Motive CSV export into a run directory (see the module's text).

    Args:
        run_dir: the run directory (``meta.json``).
        take_csv: the Motive export.
        offset: run time of the take's time 0, s (default: from the two start times).
        up: the take's up axis, "y" (Motive's default) or "z".
        rigid_body: the rigid body to use (default "head", else the first).
        replace: overwrite an existing ``mocap.csv``.
        plots: draw the trajectory and displacement pictures.

    Returns the summary's ``mocap`` part.
    """
    run_dir = Path(run_dir)
    axes = motive_axes(up)
    if not (run_dir / "meta.json").is_file():
        raise MerbenchError(f"{run_dir}: not a run directory (no meta.json)")
    out = run_dir / CSV_NAME
    if out.exists() and not replace:
        raise MerbenchError(f"{out} exists (the run's own mocap); --replace to overwrite it")
    meta = _read_json(run_dir / "meta.json")
    summary = _read_json(run_dir / "summary.json")
    take = read_motive_csv(take_csv)
    units = take.header.get("Length Units", "Meters")
    if units not in UNITS:
        raise MerbenchError(f"{take_csv}: Length Units {units!r}, expected one of "
                            f"{', '.join(UNITS)}")
    scale = UNITS[units]
    bodies = take.rigid_bodies
    name = rigid_body or ("head" if "head" in bodies else next(iter(bodies), None))
    if rigid_body is not None and rigid_body not in bodies:
        raise MerbenchError(f"{take_csv}: no rigid body {rigid_body!r} (it has "
                            f"{', '.join(bodies) or 'none'})")
    if offset is None:
        a, b = capture_start(take.header), run_start(meta)
        if a is None or b is None:
            raise MerbenchError("cannot tell when the take started on the run's clock "
                                "(no Capture Start Time or run start): give --offset S")
        offset = (a - b).total_seconds()
    t = take.times + offset
    end = summary.get("sim_time_s")
    keep = (t >= 0) & (t <= end if isinstance(end, (int, float)) else True)
    if not keep.any():
        raise MerbenchError(f"no frame of the take falls in the run with offset {offset:.3f} s "
                            f"(take {take.times[0]:.2f} to {take.times[-1]:.2f} s): give --offset S"
                            if len(t) else f"{take_csv}: no frames")
    markers = take.markers * scale
    pos, quat = bodies[name] if name else (None, None)
    tmp = out.with_name(out.name + ".importing")
    writer = MotiveCsvWriter(tmp, take.marker_names, float(take.header.get(
        "Capture Frame Rate", "0") or 0), take_name=take.header.get("Take Name"),
        rigid_body=name, up="z",   # the export is in Motive's frame already: kept as it is
        start_time=capture_start(take.header))
    with writer:
        for k in np.nonzero(keep)[0]:
            body = None
            if name and not (np.isnan(pos[k]).any() or np.isnan(quat[k]).any()):
                body = (pos[k] * scale, quat[k])
            writer.write_frame(float(t[k]), markers[k], body, frame=int(take.frames[k]))
    os.replace(tmp, out)
    part: dict[str, Any] = {"source": "import", "take": Path(take_csv).name, "csv": CSV_NAME,
                            "offset_s": round(float(offset), 6), "frames": int(keep.sum()),
                            "dropped_outside_run": int((~keep).sum()), "rigid_body": name,
                            "units": units}
    if name:
        part.update(_locomotion(run_dir, meta, t[keep], pos[keep] * scale, quat[keep], axes,
                                plots))
    summary["mocap"] = part
    from ..run_dir import write_json_atomic

    write_json_atomic(run_dir / "summary.json", summary)
    return part


def _locomotion(run_dir: Path, meta: dict, t, pos, quat, axes, plots: bool) -> dict[str, Any]:
    """How far and how fast the rigid body went (world frame), and the pictures."""
    from .. import analysis

    ok = ~(np.isnan(pos).any(axis=1) | np.isnan(quat).any(axis=1))
    out: dict[str, Any] = {"rigid_body_tracked": round(float(ok.mean()), 4) if len(ok) else 0.0}
    if ok.sum() < 2:
        return out
    t, world = t[ok], pos[ok] @ axes                    # p_world = C^T p_motive
    q = np.array([convert_quat(axes.T, x) for x in quat[ok]])
    yaw = analysis.yaw_from_quaternion(q)
    start = meta.get("start") or {}
    heading0 = float(start["yaw"]) if isinstance(start.get("yaw"), (int, float)) else \
        float(yaw[0])
    body_length = _body_length(meta)
    period = analysis.estimate_period(t, np.unwrap(yaw))
    loc = analysis.locomotion(t, world[:, :2], heading0, body_length or math.nan, period)
    d = loc.as_dict()
    if not body_length:
        d["bl_per_cycle"] = None
    out["locomotion"] = {k: (None if isinstance(v, float) and math.isnan(v) else v)
                         for k, v in d.items()}
    if plots:
        from ..run_plots import displacement_plot, trajectory_plot
        from ..terrain import load_terrain

        real = not (run_dir / "truth.csv").exists()
        names = ("trajectory.png", "displacement.png") if real else \
            ("trajectory_mocap.png", "displacement_mocap.png")
        try:
            field = load_terrain(meta.get("terrain") or "flat")
        except MerbenchError:
            field = load_terrain("flat")
        trajectory_plot(field, world[:, :2], run_dir / names[0],
                        title=f"{meta.get('robot', 'robot')}: Motive take on "
                              f"{meta.get('terrain') or 'an unknown terrain'}")
        displacement_plot(t, world[:, :2], heading0, body_length or 1.0, run_dir / names[1])
        out["plots"] = list(names)
    return out


def _body_length(meta: dict) -> float | None:
    """The robot's body length (m) from the run's robot spec, when it loads."""
    from ..robot import load_robot

    for key in ("robot_spec", "robot"):
        if meta.get(key):
            try:
                return float(load_robot(meta[key]).body_length)
            except (MerbenchError, OSError, AttributeError):
                continue
    return None
