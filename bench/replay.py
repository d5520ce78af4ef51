"""The simulated robot driven by recorded commands: ``merbench bus replay`` and the twin.

``CommandDriver`` is a world whose bus devices (``bind_devices``) execute host-to-device
bytes handed to it with their times, and never answer: whatever status packets they
would send are dropped. It executes a command stamped in ``[k dt, (k + 1) dt)`` on the
devices' clock ``k dt``, before the physics step from ``(k + ahead) dt``: with
``ahead`` 1, exactly what a ``--clock lockstep`` run did (``bench.run.lockstep_clock``:
pipelined, the world takes the commands given in a step's interval at the next
boundary), so replaying a lockstep run's capture on its terrain and start repeats its
commands at the same steps; with 0 (a capture from the wall clock), as soon as can be.

``replay_capture(capture, ...)`` replays a capture into a run directory (``meta.json``
``"kind": "replay"``, ``truth.csv``, ``servos.csv``, ``contacts.csv``, ``events.jsonl``,
``summary.json`` and the plots) of what the simulated robot does under exactly those
commands. Robot, terrain, start and physics default to those in the ``meta.json``
beside the capture, when there is one.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from firmware_bridge.bus_spec import robot_bus_spec
from firmware_bridge.capture import CaptureReader, Direction
from firmware_bridge.engine import BusEngine
from firmware_bridge.errors import MerbenchError

from .robot import load_robot
from .run.bus_in_world import bind_devices
from .run.gait import gait_figures
from .run.recorders import ContactRecorder, Recorder, ServoRecorder, TruthRecorder
from .run.rig import check_start
from .terrain import load_terrain
from .world import PhysicsSettings, StartPose, World, default_start


class CommandDriver:
    """A world driven by host bytes (see the module docstring).

    Args:
        robot, terrain: names or paths.
        start: (x, y, yaw) of the head, m, m, rad; None: the terrain's default start.
        seed: the world's seed.
        physics: the world's settings (a recorded run's, to repeat it).
        ahead: steps between a command's interval and the step that takes it (1: as a
            lockstep run; see the module docstring).
    """

    def __init__(self, robot: str, terrain: str, start: tuple[float, float, float] | None,
                 seed: int = 0, physics: PhysicsSettings | None = None, ahead: int = 0):
        self.ahead = int(ahead)
        self.robot = load_robot(robot)
        self.field = load_terrain(terrain)
        if start is not None:
            check_start(start, self.field)
        pose = StartPose(*start) if start is not None else default_start(self.robot, self.field)
        self.start = (pose.x, pose.y, pose.yaw)
        self.world = World(self.robot, self.field, physics or PhysicsSettings(), seed=seed,
                           start=pose)
        w = self.world
        try:
            # the devices see the command's own interval, k dt, whatever step takes it
            clock = lambda: (w.steps - self.ahead) * w.dt  # noqa: E731
            self.engine = BusEngine(bind_devices(w, robot_bus_spec(robot), self.robot.hub_id,
                                                 clock=clock), clock)
        except BaseException:
            w.close()
            raise
        self.commands = 0

    def step_to(self, t: float, recorders: Sequence[Recorder] = (), ahead: int | None = None) -> None:
        """Step until a command at sim time ``t`` s is due (``t < (k + 1) dt``: then
        ``k + ahead`` steps taken; ``ahead`` None: the driver's)."""
        w = self.world
        ahead = self.ahead if ahead is None else ahead
        while (w.steps + 1 - ahead) * w.dt <= t + 1e-12:
            self.step(recorders)

    def step(self, recorders: Sequence[Recorder] = ()) -> None:
        w = self.world
        w.step()
        for r in recorders:
            r.record(w.time, None)

    def feed(self, data: bytes) -> None:
        """Execute host bytes now (their replies dropped: the driver never answers)."""
        self.engine.feed(data)
        self.commands += 1

    def close(self) -> None:
        self.world.close()


def host_commands(capture: str | Path) -> tuple[dict[str, Any], list[tuple[float, bytes]]]:
    """(capture header, [(time since the capture started s, host bytes)])."""
    reader = CaptureReader(capture)
    t0 = reader.started
    return reader.header, [(e.time - t0, e.data) for e in reader if e.direction is Direction.HOST]


def recorded_meta(capture: str | Path) -> dict[str, Any]:
    """The ``meta.json`` of the run directory the capture is in ({} if none)."""
    path = Path(capture).with_name("meta.json")
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def recorded_end(capture: str | Path) -> float | None:
    """The sim time the recorded run ended at (its ``summary.json``), or None."""
    try:
        s = json.loads(Path(capture).with_name("summary.json").read_text())
        return float(s["sim_time_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def physics_from(meta: dict[str, Any]) -> PhysicsSettings | None:
    """The physics settings a run's meta recorded (None if it has none)."""
    rec = meta.get("physics")
    if not isinstance(rec, dict):
        return None
    known = {f.name for f in fields(PhysicsSettings)}
    return PhysicsSettings(**{k: v for k, v in rec.items() if k in known})


def replay_capture(capture: str | Path, *, robot: str | None = None, terrain: str | None = None,
                   start: tuple[float, float, float] | None = None, seed: int | None = None,
                   runs_root: str | Path = "runs", out: str | Path | None = None,
                   tail_s: float = 0.5, plots: bool = True, progress: bool = False) -> dict[str, Any]:
    """Replay ``capture``'s host traffic into the simulation; returns the summary.

    Args:
        robot, terrain, start, seed: override the recorded run's (``meta.json``); without
            one, ``mer_n6_point`` on ``flat`` from its default start, seed 0.
        tail_s: sim time run on after the last command, s, when the recorded run's
            ``summary.json`` does not say how long it ran.
        out: write into exactly this directory (else a new one under ``runs_root``).

    Raises:
        MerbenchError: an unreadable capture, an unknown robot or terrain, a bad start.
    """
    from .run_dir import RunDirectory

    header, commands = host_commands(capture)
    meta = recorded_meta(capture)
    robot = robot or meta.get("robot_spec") or meta.get("robot") or "mer_n6_point"
    same_field = terrain is None or terrain == meta.get("terrain")
    terrain = terrain or meta.get("terrain") or "flat"
    if start is None and same_field and isinstance(meta.get("start"), dict):
        s = meta["start"]
        start = (float(s["x"]), float(s["y"]), float(s["yaw"]))
    seed = int(meta.get("seed", 0)) if seed is None else seed
    lockstep = (meta.get("config") or {}).get("clock") == "lockstep"
    driver = CommandDriver(robot, terrain, start, seed=seed, physics=physics_from(meta),
                           ahead=1 if lockstep else 0)
    wall0 = time.monotonic()
    try:
        rd = RunDirectory(runs_root, label=f"replay-{driver.robot.name}-{driver.field.name}",
                          path=out)
        w = driver.world
        rd.events._clock_sim = lambda: w.time
        rd.write_meta({"kind": "replay", "capture": str(Path(capture).resolve()),
                       "capture_kind": meta.get("kind"), "robot": driver.robot.name,
                       "robot_spec": robot, "terrain": driver.field.name,
                       "terrain_rg": driver.field.rg, "seed": seed,
                       "start": dict(zip(("x", "y", "yaw"), driver.start)),
                       "physics": asdict(w.physics), "commands": len(commands),
                       "capture_header": header})
        truth = TruthRecorder(rd, w)
        servos = ServoRecorder(rd, w)
        contacts = ContactRecorder(rd, w, driver.robot)
        recorders = [truth, servos, contacts]
        rd.events.emit("replay_start", commands=len(commands))
        _drive(driver, commands, recorders, rd, progress)
        # as long as the recorded run went, if it said; else a little past the last command
        end = recorded_end(capture)
        if end is None:
            end = (commands[-1][0] if commands else 0.0) + tail_s
        driver.step_to(end, recorders, ahead=0)
        rd.events.emit("replay_end", commands=driver.commands)
        g = gait_figures(truth.path(), servos.goals(), contacts.matrix(), w.time,
                         driver.start[2], driver.robot.body_length)
        summary = {"kind": "replay", "sim_time_s": round(w.time, 4),
                   "wall_time_s": round(time.monotonic() - wall0, 3),
                   "commands": driver.commands, **{k: v for k, v in asdict(g).items()},
                   "body_length_m": round(driver.robot.body_length, 4),
                   "outcome": "completed", "exit_code": 0}
        rd.close(summary, interrupted=False)
        if plots:
            from .run_plots import displacement_plot, trajectory_plot

            t, xy = truth.path()
            trajectory_plot(driver.field, xy, rd.file("trajectory.png"),
                            title=f"replay: {driver.robot.name} on {driver.field.name}")
            displacement_plot(t, xy, driver.start[2], driver.robot.body_length,
                              rd.file("displacement.png"))
        summary["run_dir"] = str(rd.path)
        return summary
    finally:
        driver.close()


def _drive(driver: CommandDriver, commands: Iterable[tuple[float, bytes]],
           recorders: Sequence[Recorder], rd, progress: bool) -> None:
    commands = list(commands)
    bar = None
    if progress and commands:
        from tqdm import tqdm

        bar = tqdm(total=int(commands[-1][0] * 10) / 10, unit="sim s", desc="replay",
                   leave=False, bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]")
    for t, data in commands:
        driver.step_to(t, recorders)
        driver.feed(data)
        rd.flush_if_due()
        if bar is not None and t - bar.n >= 0.1:
            bar.update(int(t * 10) / 10 - bar.n)
    if bar is not None:
        bar.close()


def joint_rms(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """RMS over rows of ``a - b`` per column, ignoring NaN (NaN for an empty column)."""
    d = np.asarray(a, float) - np.asarray(b, float)
    with np.errstate(invalid="ignore"):
        return np.sqrt(np.nanmean(d ** 2, axis=0)) if len(d) else np.full(d.shape[1:], np.nan)
