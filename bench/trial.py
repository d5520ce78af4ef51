"""The in-process trial: the reference firmware's own controller driving the World directly.

``run_trial(robot, terrain, gait, mode, seed)`` builds a ``World``, and runs the reference
firmware's ``Controller`` (``firmware.mer_gait.controller``: start-up, ease-in, the gait
of ``firmware.mer_gait.gait``, the SISO law of ``firmware.mer_gait.adaptation``) in this
process, at free-running speed, with no bus and no wire:

- ``DirectBus`` is the firmware's ``ServoBus`` with its transfers replaced by register
  reads and writes on the bus's own virtual devices (``firmware_bridge.devices``), bound
  to the world as in a run. The firmware's unit conversions, its start-up writes (operating
  mode, profiles, lift gains, torque) and every goal and contact read go through the same
  control tables as on the bus; only the bytes and their wire time are gone.
- The controller's clock is the world's sim time, and its ``sleep`` steps the world, so a
  control tick takes no sim time (on the bench, a tick's transfers take about 5 ms).

The stop rule is the paper's protocol: ``cycles`` gait periods, or ``distance`` forward,
or the head leaving the field. The start is ``bench.world.random_start`` from
``numpy.random.default_rng(seed)``, the same start ``merbench run --seed`` takes.

The gait code lives in the firmware (``firmware/mer_gait/gait.py``, pure functions): the
firmware must stay stand-alone, so the bench imports it, never the other way round
(docs/fidelity.md).
"""

from __future__ import annotations

import io
import math
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from firmware.mer_gait import bus_client
from firmware.mer_gait.config import FirmwareConfig, load_config
from firmware.mer_gait.controller import Controller
from firmware_bridge.bus_spec import robot_bus_spec
from firmware_bridge.devices import ContactHubDevice, build_devices
from firmware_bridge.errors import MerbenchError

from . import analysis
from .world import PhysicsSettings, StartPose, World, random_start

MODES = ("open", "siso")
STOP_REASONS = ("cycles", "distance", "terrain edge", "duration")


# -- the firmware's bus, without the bus ----------------------------------------------
class DirectBus(bus_client.ServoBus):
    """The reference firmware's ``ServoBus``, on in-process devices instead of a port.

    ``configure``, ``require`` and ``hardware_error`` are the firmware's own; the
    transfers below do what the instruction packets would: each write lands in the
    device's control table (and so in its ``ServoCommand``), each read returns the
    device's registers.

    Args:
        devices: the bus's devices by ID.
    """

    def __init__(self, devices: dict[int, object]):
        self.port_name = "in-process"
        self.devices = devices
        self.errors = 0
        self._goal = bus_client.ADDR_GOAL_POSITION
        self._present = bus_client.ADDR_PRESENT_POSITION

    def ping(self, dxl_id: int, tries: int = 1, patient: bool = True) -> int | None:
        dev = self.devices.get(dxl_id)
        return None if dev is None else dev.table.get("Model Number")

    def reboot(self, dxl_id: int) -> bool:
        self.devices[dxl_id].reboot()
        return True

    def group_read(self, ids: tuple[int, ...], address: int, size: int,
                   fast: bool = False) -> dict[int, int]:
        return {i: self.read(i, address, size) for i in ids}

    def write(self, dxl_id: int, address: int, size: int, value: int) -> None:
        err = self.devices[dxl_id].write(address, int(value).to_bytes(size, "little", signed=value < 0))
        if err:
            raise bus_client.BusError(f"servo ID {dxl_id}: write of address {address} refused "
                                      f"(error {err})")

    def read(self, dxl_id: int, address: int, size: int) -> int:
        err, data = self.devices[dxl_id].read(address, size)
        if err:
            raise bus_client.BusError(f"ID {dxl_id}: read of address {address} failed (error {err})")
        return int.from_bytes(data, "little")

    def write_goals(self, goals: dict[int, int]) -> None:
        for i, raw in goals.items():
            self.devices[i].write(self._goal, (raw & 0xFFFFFFFF).to_bytes(4, "little"))

    def read_positions(self, ids: tuple[int, ...], fast: bool = False) -> dict[int, int]:
        return {i: int.from_bytes(self.devices[i].read(self._present, 4)[1], "little", signed=True)
                for i in ids}

    def read_contacts(self, hub_id: int, address: int, size: int) -> int:
        return int.from_bytes(self.devices[hub_id].read(address, size)[1], "little")

    def torque_off(self, ids: list[int], tries: int = 1, patient: bool = True) -> list[int]:
        for i in ids:
            self.devices[i].write(bus_client.ADDR_TORQUE_ENABLE, b"\x00")
        return []

    def close(self) -> None:
        pass


# -- the firmware config of a robot ----------------------------------------------------
ROBOT_FIELDS = ("yaw_ids", "pitch_ids", "shoulder_ids", "lift_ids", "hub_id", "foot_bits",
                "models", "baud", "zero_raw", "zero_raw_of", "reversed_ids")


def firmware_config_for(robot, base: FirmwareConfig | None = None) -> FirmwareConfig:
    """The reference firmware's config for ``robot``: the file ``merbench run`` hands the
    firmware (``bench.firmware_config``), read by the firmware's own reader, with every
    field that is not the robot's (gait, servo settings, SISO) from ``base`` when given.
    """
    import tempfile

    from .firmware_config import firmware_config_text

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "firmware.toml"
        path.write_text(firmware_config_text(robot))
        own = load_config(path)
    if base is None:
        return own
    return replace(base, **{f: getattr(own, f) for f in ROBOT_FIELDS},
                   gait=replace(base.gait, n_pairs=own.gait.n_pairs))


# -- the trial ---------------------------------------------------------------------------
@dataclass(frozen=True)
class TrialSpec:
    """One trial: what runs, where, and when it stops.

    Attributes:
        robot: robot name (``urdf/``) or spec path, or a ``RobotSpec``.
        terrain: terrain name or path, or a ``Stepfield``.
        mode: "open" (fixed A_p) or "siso" (A_p = p (d - d_hat) once a period).
        seed: seeds the random start (as ``merbench run --seed``).
        firmware: the firmware config (gait, period, servo settings); None for the
            reference firmware's defaults. Its IDs are replaced by the robot's.
        gait: gait fields to override on ``firmware.gait`` (``a_body=...``).
        cycles: gait periods before the trial stops (the paper: 3).
        distance: forward distance (m) that stops it (the paper: 0.6); None: off.
        stop_at_edge: stop when the head leaves the field.
        duration: gait time (s) that stops it; None: off.
        skip_cycles: whole periods at the start of the gait left out of the speed
            (0 for the paper's protocol; 1 to measure the steady stride).
        start: head start pose; None for the seeded random start.
        physics: world settings.
        diagnostics: record the per-step diagnostics (``bench.diagnostics``).
        diagnostics_every: sample them every this many physics steps.
        freeze_s: the stop test: when the gait ends, every servo's goal is set to its
            present position and the world runs this long (s) more; the result's
            ``coast`` is how far the body then moves forward. 0: no stop test.
    """

    robot: object = "mer_n6_point"
    terrain: object = "flat"
    mode: str = "open"
    seed: int = 0
    firmware: FirmwareConfig | None = None
    gait: dict = field(default_factory=dict)
    cycles: int = 3
    distance: float | None = 0.6
    stop_at_edge: bool = True
    duration: float | None = None
    skip_cycles: int = 0
    start: StartPose | None = None
    physics: PhysicsSettings = PhysicsSettings()
    diagnostics: bool = False
    diagnostics_every: int = 1
    freeze_s: float = 0.0


@dataclass(frozen=True)
class TrialResult:
    """What one trial measured. Distances in m, times in s, angles in rad.

    Attributes:
        robot, terrain, mode, seed: the trial.
        start: (x, y, yaw) of the head at the start.
        stop_reason: one of ``STOP_REASONS``.
        gait_time: sim time from the first gait tick to the stop.
        cycles: gait periods in the speed window (fractional when stopped mid-period).
        distance: forward head displacement over the speed window (along the start heading).
        lateral: sideways head displacement over the whole gait (left positive).
        cm_per_cycle, bl_per_cycle: speed over the window (NaN with no window).
        duty_factor: mean d_hat over the completed periods in the window (NaN if none).
        duty_hat, a_pitch: per completed period, d_hat and the A_p chosen for the next.
        body_length: m.
        wall_time: s of wall time the trial took.
        coast: with ``freeze_s``, the forward travel (m) of the modules' mean position
            after every joint froze; NaN otherwise.
        diagnostics: ``bench.diagnostics.Diagnostics`` when asked for, else None.
        firmware_log: what the firmware's controller printed (its ``fault:`` lines too).
    """

    robot: str
    terrain: str
    mode: str
    seed: int
    start: tuple[float, float, float]
    stop_reason: str
    gait_time: float
    cycles: float
    distance: float
    lateral: float
    cm_per_cycle: float
    bl_per_cycle: float
    duty_factor: float
    duty_hat: tuple[float, ...]
    a_pitch: tuple[float, ...]
    body_length: float
    wall_time: float
    coast: float = float("nan")
    diagnostics: object = None
    firmware_log: str = ""

    def row(self) -> dict:
        """A flat dict for a table (per-period lists as ';'-joined text)."""
        d = {k: v for k, v in asdict(self).items() if k not in ("diagnostics", "firmware_log")}
        d["start_x"], d["start_y"], d["start_yaw"] = d.pop("start")
        d["duty_hat"] = ";".join(f"{v:.4f}" for v in self.duty_hat)
        d["a_pitch"] = ";".join(f"{v:.4f}" for v in self.a_pitch)
        return d


class _Stop(Exception):
    pass


def _load(robot, terrain):
    from .robot import load_robot
    from .terrain import load_terrain

    r = load_robot(robot) if isinstance(robot, (str, Path)) else robot
    t = load_terrain(terrain) if isinstance(terrain, (str, Path)) else terrain
    return r, t


def run_trial(spec: TrialSpec, on_step: Callable[[World], None] | None = None) -> TrialResult:
    """Run one trial in-process, as fast as the physics steps.

    Args:
        spec: the trial.
        on_step: called after every physics step of the gait with the world (for
            instruments of one's own).

    Raises:
        MerbenchError: a bad mode, robot, terrain, or a field too small for the start.
    """
    import time

    if spec.mode not in MODES:
        raise MerbenchError(f"mode must be one of {', '.join(MODES)}, got {spec.mode!r}")
    wall0 = time.perf_counter()
    robot, field_ = _load(spec.robot, spec.terrain)
    cfg = firmware_config_for(robot, spec.firmware)
    if spec.gait:
        cfg = cfg.with_overrides(**{f"gait_{k}": v for k, v in spec.gait.items()})
    rng = np.random.default_rng(spec.seed)
    if spec.start is not None:
        start = spec.start
    elif field_.length > 0:
        start = random_start(robot, field_, rng, ahead=spec.distance or 0.0)
    else:
        start = StartPose(x=0.0)
    world = World(robot, field_, spec.physics, seed=spec.seed, start=start)
    try:
        if isinstance(spec.robot, (str, Path)):
            return _drive(spec, robot, field_, cfg, world, start, on_step, wall0, str(spec.robot))
        import tempfile

        with tempfile.TemporaryDirectory() as d:   # a spec object: its own bus spec
            path = Path(d) / f"{robot.name}.toml"
            path.write_text(robot.to_toml())
            return _drive(spec, robot, field_, cfg, world, start, on_step, wall0, str(path))
    finally:
        world.close()


def _drive(spec, robot, field_, cfg, world, start, on_step, wall0,
           bus_source) -> TrialResult:
    import time

    devices = {d.id: d for d in build_devices(robot_bus_spec(bus_source), clock=world.clock)}
    world.bind_servos({j: devices[robot.servo(j).id] for j in world.joint_names})
    hub = devices[robot.hub_id]
    assert isinstance(hub, ContactHubDevice)
    world.bind_contact_hub(hub)
    bus = DirectBus(devices)
    diag = None
    if spec.diagnostics:
        from .diagnostics import DiagnosticsRecorder

        diag = DiagnosticsRecorder(world, every=spec.diagnostics_every)
    (fx0, fx1), (fy0, fy1) = field_.extent
    dt = world.dt
    heading = start.yaw
    c, s_ = math.cos(heading), math.sin(heading)
    state: dict = {"gait": False, "stop": None, "pos0": None}
    track: list[tuple[float, float, float]] = []   # (sim time, head x, head y) each tick
    ctl: Controller

    def sleep(s: float) -> None:
        for _ in range(max(0, math.ceil(s / dt - 1e-6))):
            world.step()
            if state["gait"]:
                if diag is not None and world.steps % spec.diagnostics_every == 0:
                    diag.sample()
                if on_step is not None:
                    on_step(world)
        if state["gait"]:
            # the stop rule, once a control tick (a run checks it at 20 Hz of wall time)
            pos = world.head_pose()[0]
            track.append((world.time, float(pos[0]), float(pos[1])))
            x0, y0 = state["pos0"]
            fwd = (pos[0] - x0) * c + (pos[1] - y0) * s_
            if spec.distance and fwd >= spec.distance:
                state["stop"] = "distance"
            elif spec.duration is not None and world.time - state["t_gait"] >= spec.duration - 1e-9:
                state["stop"] = "duration"
            elif spec.stop_at_edge and field_.length > 0 and not (
                    fx0 <= pos[0] <= fx1 and fy0 <= pos[1] <= fy1):
                state["stop"] = "terrain edge"
            if state["stop"]:
                ctl.request_stop()

    log = io.StringIO()
    ctl = Controller(cfg, bus, mode=spec.mode, cycles=spec.cycles, out=log,
                     clock=world.clock, sleep=sleep)
    ctl.start()
    ctl.ease_in()
    t_gait = state["t_gait"] = world.time
    pos0 = world.head_pose()[0]
    state["pos0"] = (float(pos0[0]), float(pos0[1]))
    state["gait"] = True
    ctl.run()
    stop = state["stop"] or "cycles"
    t_end = world.time
    coast = _coast(world, bus, cfg, heading, spec.freeze_s) if spec.freeze_s else float("nan")
    T = cfg.period_s
    arr = np.asarray(track).reshape(-1, 3)
    t_skip = t_gait + spec.skip_cycles * T
    sel = arr[:, 0] >= t_skip - 1e-9
    xy_all = np.vstack([pos0[:2], arr[:, 1:]])
    if sel.any() and arr[sel][-1, 0] > t_skip + 1e-9:
        w = arr[sel]
        # the window starts at the first tick at or after the skipped periods
        t0 = t_skip if spec.skip_cycles == 0 else w[0, 0]
        xy0 = pos0[:2] if spec.skip_cycles == 0 else w[0, 1:]
        xy = np.vstack([xy0, w[:, 1:]])
        dist = float(analysis.forward_displacement(xy, heading)[-1])
        cycles = (w[-1, 0] - t0) / T
    else:
        dist, cycles = float("nan"), 0.0
    lateral = float(analysis.lateral_displacement(xy_all, heading)[-1])
    periods = ctl.reports
    # d_hat of the periods that lie inside the speed window
    keep = [r for r in periods if r.index >= spec.skip_cycles]
    duty = float(np.mean([r.duty_hat for r in keep])) if keep else float("nan")
    cmc = 100 * dist / cycles if cycles > 0 else float("nan")
    result = TrialResult(
        robot=robot.name, terrain=field_.name, mode=spec.mode, seed=spec.seed,
        start=(start.x, start.y, start.yaw), stop_reason=stop, gait_time=t_end - t_gait,
        cycles=cycles, distance=dist, lateral=lateral, cm_per_cycle=cmc,
        bl_per_cycle=cmc / 100 / robot.body_length if cycles > 0 else float("nan"),
        duty_factor=duty, duty_hat=tuple(r.duty_hat for r in periods),
        a_pitch=tuple(r.a_pitch_next for r in periods), body_length=robot.body_length,
        wall_time=time.perf_counter() - wall0, coast=coast,
        diagnostics=diag.finish(cfg, robot) if diag is not None else None,
        firmware_log=log.getvalue())
    return result


def _module_centre(world) -> np.ndarray:
    pos, _ = world.link_poses()
    rows = [k for k, n in enumerate(world.link_names) if n.startswith("module_")]
    return pos[rows, :2].mean(axis=0)


def _coast(world, bus, cfg, heading: float, seconds: float) -> float:
    """The stop test: freeze every joint where it is, let the world run, and return
    how far the modules' mean position moves forward afterwards (m)."""
    present = bus.read_positions(tuple(cfg.servo_ids))
    bus.write_goals(present)
    c0 = _module_centre(world)
    world.step(max(1, round(seconds / world.dt)))
    d = _module_centre(world) - c0
    return float(d[0] * math.cos(heading) + d[1] * math.sin(heading))


def trial(robot, terrain, gait=None, mode: str = "open", seed: int = 0,
          **spec_fields) -> TrialResult:
    """One trial from its parts: ``run_trial(TrialSpec(...))``.

    Args:
        robot: robot name, spec path or ``RobotSpec``.
        terrain: terrain name, path or ``Stepfield``.
        gait: a ``firmware.mer_gait.gait.GaitParams`` (its N is the robot's, whatever it
            says) or a dict of its fields to change; None for the firmware's defaults.
        mode: "open" or "siso".
        seed: seeds the random start.
        spec_fields: any other ``TrialSpec`` field (cycles, distance, physics, ...).
    """
    if gait is None:
        changes = {}
    elif isinstance(gait, dict):
        changes = dict(gait)
    else:
        changes = {k: v for k, v in asdict(gait).items() if k != "n_pairs"}
    return run_trial(TrialSpec(robot=robot, terrain=terrain, mode=mode, seed=seed,
                               gait=changes, **spec_fields))


# -- many trials --------------------------------------------------------------------------
def run_trials(specs: Sequence[TrialSpec], progress: bool = True,
               desc: str = "trials") -> list[TrialResult]:
    """``run_trial`` for each spec in turn, with a tqdm progress bar (on stderr)."""
    from tqdm import tqdm

    out = []
    with tqdm(total=len(specs), desc=desc, disable=not progress, unit="trial") as bar:
        for s in specs:
            r = run_trial(s)
            out.append(r)
            bar.set_postfix_str(f"seed {r.seed}: {r.bl_per_cycle:.3f} BL/cycle ({r.stop_reason})")
            bar.update()
    return out


def seeded(spec: TrialSpec, seeds: Iterable[int]) -> list[TrialSpec]:
    """Copies of ``spec``, one per seed."""
    return [replace(spec, seed=int(s)) for s in seeds]


@dataclass(frozen=True)
class Aggregate:
    """Mean, sd and coefficient of variation of BL/cycle over the trials of a condition."""

    n: int
    mean_bl: float
    sd_bl: float
    cv_bl: float
    mean_cm: float
    sd_cm: float
    mean_duty: float
    mean_lateral: float
    stops: str


def _nanmean(values) -> float:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def aggregate(results: Sequence[TrialResult]) -> Aggregate:
    """The condition's figures over ``results`` (sd is the sample sd, ddof 1)."""
    bl = np.array([r.bl_per_cycle for r in results], float)
    cm = np.array([r.cm_per_cycle for r in results], float)
    sd = float(np.std(bl, ddof=1)) if len(bl) > 1 else float("nan")
    mean = float(np.mean(bl))
    counts: dict[str, int] = {}
    for r in results:
        counts[r.stop_reason] = counts.get(r.stop_reason, 0) + 1
    return Aggregate(len(results), mean, sd, sd / abs(mean) if mean else float("nan"),
                     float(np.mean(cm)), float(np.std(cm, ddof=1)) if len(cm) > 1 else float("nan"),
                     _nanmean([r.duty_factor for r in results]),
                     float(np.mean([r.lateral for r in results])),
                     ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))


def write_csv(results: Sequence[TrialResult], path: str | os.PathLike) -> None:
    """One row per trial (``TrialResult.row``), header first; readable by pandas."""
    import csv

    rows = [r.row() for r in results]
    if not rows:
        raise MerbenchError("no trials to write")
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
