"""A hardware-in-the-loop run: the world, the servo bus and the firmware, in real time.

``Run(config).execute()`` builds the world (robot on terrain at a seeded start pose),
puts the robot's servos and contact hub on a bus behind a pty (or TCP port) served by a
process of its own (``firmware_bridge.bus_process``, joined to the world through the
shared-memory seam ``firmware_bridge.shared_io``), starts the firmware as a child
process with the port substituted, and then runs the physics loop::

    sleep until the next physics deadline; step the world; log; check stop conditions

A physics step therefore never delays a reply, nor a request a step (docs/realtime.md).

It stops when the firmware exits, after ``duration``, after ``distance``, at the
terrain's edge, or on SIGINT/SIGTERM, and always leaves a complete run directory
(``bench.run_dir``).
"""

from __future__ import annotations

import gc
import os
import select
import signal
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
from threadpoolctl import threadpool_limits

from firmware_bridge.errors import MerbenchError

from firmware_bridge.bus_process import BusProcess
from firmware_bridge.bus_spec import robot_bus_spec
from firmware_bridge.servo_io import HardwareError
from firmware_bridge.shared_io import SharedSeam
from firmware_bridge.timing import realtime_scheduling, set_timer_slack

from . import analysis
from .firmware_process import (FirmwareProcess, default_firmware_command, describe_exit,
                               firmware_argv)
from .pacer import Pacer
from .robot import load_robot
from .run_dir import RunDirectory
from .terrain import load_terrain
from .world import PhysicsSettings, StartPose, World, random_start

TRUTH_RATE_HZ = 120.0
SERVO_LOG_RATE_HZ = 100.0
CONTACT_LOG_RATE_HZ = 100.0


@dataclass
class RunConfig:
    """Everything that defines a run. Times in s, distances in m.

    ``firmware`` None means the reference firmware (``firmware.mer_gait``) in
    ``firmware_mode``; any other command must contain ``{port}``.
    """

    robot: str = "mer_n6_point"
    terrain: str = "rg017"
    seed: int = 0
    start: tuple[float, float, float] | None = None   # (x, y, yaw); None: random, seeded
    firmware: str | None = None
    firmware_mode: str = "siso"
    firmware_args: str = ""
    duration: float | None = 120.0
    distance: float | None = 0.60
    stop_at_edge: bool = True
    timing: str = "wire"
    ignore_baud: bool = False
    transport: str = "pty://"          # pty://[?link=PATH] or tcp://HOST:PORT
    runs_root: Path = Path("runs")
    run_dir: Path | None = None        # an explicit directory instead of runs_root/<stamp>
    label: str | None = None
    realtime: bool = True
    physics_rate: float | None = None  # Hz; None: the world's default
    friction: float | None = None
    mocap: bool = True                 # emulated OptiTrack: mocap.csv (Motive CSV) at mocap_rate
    mocap_rate: float | None = None    # Hz; None: the rig's (120 Hz, Motive's default)
    mocap_noise_px: float | None = None
    mocap_image_rate: float | None = None  # Hz: the image path in the loop too (live_image)
    mavlink: str | None = None         # e.g. "udpout:127.0.0.1:14550": stream the head pose
    progress: bool = True
    wait_for_firmware: bool = True     # False for `merbench serve` (no child process)
    # SCHED_FIFO priority of the world loop when permitted, the bus process one above it
    # (its deadlines are the shorter); 0: normal scheduling. docs/realtime.md.
    rt_priority: int = 50
    pin_cpus: bool = True              # with SCHED_FIFO: the world on its own CPU


@dataclass
class RunResult:
    run_dir: Path
    summary: dict[str, Any]
    exit_code: int


def place_realtime(priority: int, bus: BusProcess, pin: bool = True) -> tuple[str, set[int] | None]:
    """Put this process (the world loop; not the firmware, which keeps normal
    scheduling) at SCHED_FIFO ``priority`` when permitted. With it, ``pin`` and two or
    more CPUs: the world on the last CPU and the bus process on the others, so the bus
    (one priority above) preempts the firmware's busy-polling, never a step; the
    firmware runs anywhere and gets what the two leave. The world's memory is not
    locked: ``mlockall`` in a process that has mapped pybullet, OpenCV and the rest
    reads them all in at once (0.15-1 s of disk), and a firmware's first ping timed out
    behind it (docs/realtime.md).

    Returns:
        what was got (e.g. "SCHED_FIFO 50, world on CPU 1, bus on 0"), and the CPUs to
        give back in ``restore_scheduling`` (None when not pinned).
    """
    got = realtime_scheduling(priority)
    cpus = sorted(os.sched_getaffinity(0))
    if not got.startswith("SCHED_FIFO") or not pin or len(cpus) < 2:
        return got, None
    try:
        os.sched_setaffinity(0, {cpus[-1]})
        bus.pin(set(cpus[:-1]))
    except OSError as e:
        return f"{got}, not pinned ({e})", set(cpus)
    return f"{got}, world on CPU {cpus[-1]}, bus on {','.join(map(str, cpus[:-1]))}", set(cpus)


def restore_scheduling(cpus: set[int] | None) -> None:
    """Back to normal scheduling (and the given CPUs) after ``place_realtime``."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        if cpus:
            os.sched_setaffinity(0, cpus)
    except OSError:
        pass


class _Stop(Exception):
    pass


class Run:
    """One run; see the module docstring."""

    def __init__(self, config: RunConfig, on_ready: Callable[[str], None] | None = None):
        self.cfg = config
        self.on_ready = on_ready
        self._stop_reason: str | None = None

    # -- set-up -------------------------------------------------------------------
    def _build(self) -> None:
        cfg = self.cfg
        self.robot = load_robot(cfg.robot)
        self.field = load_terrain(cfg.terrain)
        self.bus_spec = robot_bus_spec(cfg.robot)
        by_id = {i for d in self.bus_spec.devices for i in d.ids}
        missing = [s.id for s in self.robot.servos if s.id not in by_id]
        if missing or self.robot.hub_id not in by_id:
            raise MerbenchError(f"bus spec of {self.robot.name} lacks device "
                                f"{(missing or [self.robot.hub_id])[0]}")
        # the port first: a busy port or a bad link is an error before anything is written
        self.bus = BusProcess(cfg.robot, cfg.transport, timing=cfg.timing,
                              ignore_baud=cfg.ignore_baud,
                              rt_priority=cfg.rt_priority + 1 if cfg.rt_priority else 0)
        self.seam = None
        try:
            self._build_world_and_bus()
        except BaseException:
            self.bus.stop()
            if self.seam is not None:
                self.seam.close()
            raise

    def _build_world_and_bus(self) -> None:
        cfg = self.cfg
        self.rng = np.random.default_rng(cfg.seed)
        settings = PhysicsSettings()
        if cfg.physics_rate:
            settings = replace(settings, rate=cfg.physics_rate, servo_rate=cfg.physics_rate,
                               contact_rate=cfg.physics_rate)
        if cfg.friction is not None:
            settings = replace(settings, terrain_friction=cfg.friction)
        if cfg.start is not None:
            start = StartPose(*cfg.start)
        elif self.field.length > 0:
            start = random_start(self.robot, self.field, self.rng, ahead=cfg.distance or 0.0)
        else:
            start = StartPose(x=0.0)
        self.start = (start.x, start.y, start.yaw)
        self.world = World(self.robot, self.field, settings, seed=cfg.seed, start=start)

        self.rd = RunDirectory(cfg.runs_root, label=cfg.label or f"{self.robot.name}-{self.field.name}",
                               path=cfg.run_dir)
        self.rd.events._clock_sim = lambda: self.world.time
        self.mocap = None
        if cfg.mocap:
            from .mocap.recorder import MocapRecorder
            from .mocap.rig import rig_for_terrain

            self.mocap = MocapRecorder(rig_for_terrain(self.field), self.robot, self.world,
                                       self.rd.path, rate_hz=cfg.mocap_rate,
                                       noise_px=cfg.mocap_noise_px, mavlink=cfg.mavlink,
                                       seed=cfg.seed)
        self.live_image = None
        if cfg.mocap_image_rate:
            from .mocap.live_image import LiveImagePath
            from .mocap.recorder import RIG_NAME

            self.live_image = LiveImagePath(cfg.robot, cfg.terrain, self.rd.file(RIG_NAME),
                                            self.rd.path, cfg.mocap_image_rate, seed=cfg.seed)
        # The bus (its own process) meets the world in the seam: slot k is joint k.
        self.seam = SharedSeam.create(len(self.world.joint_names))
        self.world.attach_seam(self.seam)
        self.bus.serve(self.seam.path, list(self.world.servo_ids), self.robot.hub_id,
                       self.rd.file("bus_capture.jsonl"), capture_started=time.monotonic())
        self.seam.unlink()
        self.port = self.bus.port

    # -- logs ---------------------------------------------------------------------
    def _open_logs(self) -> None:
        joints = self.world.joint_names
        self.truth = self.rd.csv("truth.csv", ["sim_time", "wall_time", "head_x", "head_y", "head_z",
                                               "head_qx", "head_qy", "head_qz", "head_qw", *joints])
        cols = ["sim_time"]
        for j in joints:
            cols += [f"{j}_goal", f"{j}_present", f"{j}_velocity", f"{j}_current"]
        self.servo_log = self.rd.csv("servos.csv", cols)
        self.contact_log = self.rd.csv("contacts.csv",
                                       ["sim_time", "mask", *self.world.foot_names])
        self._head_t: list[float] = []
        self._head_xy: list[tuple[float, float]] = []
        self._yaw0_goal: list[float] = []
        self._contacts: list[np.ndarray] = []

    def _log(self, wall: float) -> None:
        w = self.world
        t = w.time
        if self.mocap is not None:
            self.mocap.maybe_capture(t)
        if t + 1e-9 >= self._next_truth:
            self._next_truth += 1 / TRUTH_RATE_HZ
            pos, quat = w.head_pose()
            q = w.joint_positions()
            self.truth.write([f"{t:.6f}", f"{wall:.6f}", *(f"{v:.6f}" for v in pos),
                              *(f"{v:.6f}" for v in quat), *(f"{v:.6f}" for v in q)])
            self._head_t.append(t)
            self._head_xy.append((pos[0], pos[1]))
            if self.live_image is not None:
                self.live_image.maybe_offer(t, pos, quat, q)
        if t + 1e-9 >= self._next_servo:
            self._next_servo += 1 / SERVO_LOG_RATE_HZ
            goal, present, vel, cur = w.servo_table()
            row = [f"{t:.6f}"]
            for g, p, v, c in zip(goal, present, vel, cur):
                row += [f"{g:.5f}", f"{p:.5f}", f"{v:.4f}", f"{c:.4f}"]
            self.servo_log.write(row)
            self._yaw0_goal.append(float(goal[0]) if len(goal) else 0.0)
        if t + 1e-9 >= self._next_contact:
            self._next_contact += 1 / CONTACT_LOG_RATE_HZ
            c = w.foot_contacts()
            mask = int(sum(1 << self.robot.hub_bit(f) for f, on in zip(w.foot_names, c) if on))
            self.contact_log.write([f"{t:.6f}", mask, *(int(v) for v in c)])
            self._contacts.append(np.asarray(c, bool))

    # -- the loop -------------------------------------------------------------------
    def execute(self) -> RunResult:
        if self.cfg.wait_for_firmware and self.cfg.firmware:
            firmware_argv(self.cfg.firmware, "PORT")  # a bad command fails before any set-up
        if self.cfg.mocap_image_rate:
            from .mocap.live_image import check_rate

            check_rate(self.cfg.mocap_image_rate)
            if not self.cfg.mocap:
                raise MerbenchError("--mocap-image-rate needs mocap (drop --no-mocap)")
        self._build()
        cfg = self.cfg
        self.rd.write_meta({
            "kind": "run", "robot": self.robot.name, "robot_spec": cfg.robot,
            "terrain": self.field.name, "terrain_rg": self.field.rg, "seed": cfg.seed,
            "start": {"x": self.start[0], "y": self.start[1], "yaw": self.start[2]},
            "physics": asdict(self.world.physics), "bus": {"baud": self.bus_spec.baud,
            "timing": cfg.timing, "port": self.port, "transport": self.bus.description,
            "process_pid": self.bus.pid},
            "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in cfg.__dict__.items()},
        })
        self._open_logs()
        self._next_truth = self._next_servo = self._next_contact = 0.0
        self._seen: dict[int, tuple[int, bool]] = {}
        # an overrun is a step started more than 2 ms late (issue 4's target)
        self.pacer = Pacer(self.world.dt, realtime=cfg.realtime, tolerance=0.002, max_lag=0.25)
        self._late: list[float] = []
        self._wall0 = time.monotonic()
        self._t_stop: float | None = None
        self.firmware: FirmwareProcess | None = None
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        interrupted = False
        try:
            if cfg.wait_for_firmware:
                extra = cfg.firmware_args
                if cfg.mavlink and self.mocap is not None and "--mavlink" not in extra:
                    # the reference firmware listens where the mocap stream goes, so it
                    # hears the pose and its telemetry comes back into mavlink.tlog
                    addr = cfg.mavlink.split(":", 1)[1] if cfg.mavlink.startswith(
                        ("udpout:", "udp:")) else cfg.mavlink
                    extra = f"{extra} --mavlink udpin:{addr}".strip()
                cmd = cfg.firmware or default_firmware_command(cfg.firmware_mode, extra)
                self.firmware = FirmwareProcess(cmd, self.port, self.rd.file("firmware.log"))
            if self.on_ready:
                self.on_ready(self.port)
            # Everything built so far lives for the whole run: freeze it out of the
            # garbage collector's reach, so a full collection cannot stall the loop
            # (measured: a 114 ms stall inside a long-lived test process). Done before
            # SCHED_FIFO: a long stretch at real-time priority starves the kernel's
            # per-CPU tty work, and the firmware's first ping timed out behind it.
            gc.collect()
            gc.freeze()
            # One BLAS thread: the mocap's small linear algebra gains nothing from a
            # second, and idle OpenBLAS workers spin-wait after each call, on the core
            # the firmware and the bus need.
            self._blas = threadpool_limits(limits=1, user_api="blas")
            if self.firmware:
                self.firmware.start()
                self.rd.events.emit("firmware_start", pid=self.firmware.pid, argv=self.firmware.argv)
            self.scheduler = self._realtime_scheduling()
            set_timer_slack()                 # steps wake on time (timing.py)
            self._wall0 = time.monotonic()
            self.pacer.start(self._wall0)
            self._loop(self._run_checks)
        except _Stop:
            pass
        except Exception as e:
            self._stop_reason = "error"
            self.rd.events.emit("error", message=f"{type(e).__name__}: {e}")
            raise
        finally:
            interrupted = self._stop_reason in ("interrupted", "error")
            try:
                summary = self._finish()
            finally:
                gc.unfreeze()
                if getattr(self, "_blas", None) is not None:
                    self._blas.restore_original_limits()
                for s, h in old.items():
                    signal.signal(s, h)
        code = 130 if interrupted else 0
        return RunResult(self.rd.path, summary, code)

    def _realtime_scheduling(self) -> str:
        """``place_realtime`` for this run, said in the events when not permitted."""
        got, self._cpus = place_realtime(self.cfg.rt_priority, self.bus, self.cfg.pin_cpus)
        if "not permitted" in got:
            self.rd.events.emit("realtime_priority_unavailable", requested=self.cfg.rt_priority)
        return got

    def _restore_scheduling(self) -> None:
        if getattr(self, "scheduler", "normal").startswith("SCHED_FIFO"):
            restore_scheduling(self._cpus)
            self.scheduler = "normal"

    def _on_signal(self, signum, frame) -> None:
        self._stop_reason = "interrupted"
        self._signal = signal.Signals(signum).name

    def _loop(self, check: Callable[[], bool]) -> None:
        """Step the world in real time until ``check()`` is true (it is called at 20 Hz
        of wall time, and may also raise ``_Stop``). The bus serves in its own process."""
        cfg, w, pacer = self.cfg, self.world, self.pacer
        next_poll = next_progress = time.monotonic()
        while True:
            now = time.monotonic()
            if not pacer.due(now):
                wait = pacer.next_deadline() - now
                if wait > 0:
                    select.select([], [], [], wait)      # µs resolution, timer slack set
                continue
            resyncs = pacer.resyncs
            late = pacer.mark_step(now)
            self._late.append(late)
            if late > pacer.tolerance and (pacer.overruns <= 20 or pacer.overruns % 100 == 0):
                self.rd.events.emit("overrun", late_ms=round(late * 1e3, 3), count=pacer.overruns)
            if pacer.resyncs != resyncs:  # hopelessly behind: time given up, and said so
                self.rd.events.emit("resync", behind_s=round(late, 3))
            w.step()
            self._log(now - self._wall0)
            if now >= next_poll:
                next_poll = now + 0.05
                self._device_events()
                if check():
                    return
            if now >= next_progress:
                next_progress = now + 0.5
                live = self._live()
                self.rd.flush(live)
                if cfg.progress:
                    self._progress(live)

    def _run_checks(self) -> bool:
        (fx0, fx1), (fy0, fy1) = self.field.extent
        try:
            self._check_stops(fx0, fx1, fy0, fy1)
        finally:
            if self._stop_reason is not None:
                self._t_stop = self.world.time
        return self._stop_reason is not None

    def _shutdown_firmware(self, grace: float = 3.0) -> int | None:
        """SIGTERM the firmware and keep the bus and world running while it shuts
        down (a real robot's servos keep answering as it switches torque off); SIGKILL
        after ``grace`` s."""
        fw = self.firmware
        if fw is None:
            return None
        if fw.poll() is not None:
            return fw.stop()
        self.rd.events.emit("firmware_stop", reason=self._stop_reason or "end")
        fw.terminate()
        deadline = time.monotonic() + grace
        try:
            self._loop(lambda: fw.poll() is not None or time.monotonic() > deadline)
        except Exception as e:  # keep going: the firmware must still be stopped
            self.rd.events.emit("error", where="shutdown", message=str(e))
        code = fw.stop(grace=0.5)
        self.rd.events.emit("firmware_exit" if code == 0 else "firmware_crash", code=code,
                            how=describe_exit(code), during="shutdown")
        return code

    def _check_stops(self, fx0, fx1, fy0, fy1) -> None:
        cfg, w = self.cfg, self.world
        if not self.bus.alive():
            self.rd.events.emit("error", message="the bus process died",
                                code=self.bus.proc.returncode)
            self._stop_reason = "error"
            raise _Stop
        if self.firmware is not None:
            code = self.firmware.poll()
            if code is not None:
                kind = "firmware_exit" if code == 0 else "firmware_crash"
                self.rd.events.emit(kind, code=code, how=describe_exit(code))
                self._stop_reason = "firmware exited" if code == 0 else "firmware crashed"
                raise _Stop
        if cfg.duration is not None and w.time >= cfg.duration:
            self._stop_reason = "duration"
            raise _Stop
        if self._head_xy:
            d = self._distance()
            if cfg.distance is not None and d >= cfg.distance:
                self._stop_reason = "distance"
                raise _Stop
            if cfg.stop_at_edge and self.field.length > 0:
                x, y = self._head_xy[-1]
                if not (fx0 <= x <= fx1 and fy0 <= y <= fy1):
                    self._stop_reason = "terrain edge"
                    raise _Stop

    def _device_events(self) -> None:
        """Log hardware errors and Bus Watchdog expiries as they appear (20 Hz poll)."""
        seen, w, seam = self._seen, self.world, self.seam
        for k, (sid, joint) in enumerate(zip(w.servo_ids, w.joint_names)):
            hw = int(w.servo_state(joint).hardware_error)
            wd = seam.watchdog_expired(k)
            old_hw, old_wd = seen.get(sid, (0, False))
            if hw != old_hw and hw:
                self.rd.events.emit("hardware_error", id=sid, joint=joint, status=hw,
                                    bits=str(HardwareError(hw)))
            if wd and not old_wd:
                self.rd.events.emit("watchdog_expired", id=sid, joint=joint)
            seen[sid] = (hw, wd)

    def _distance(self) -> float:
        if not self._head_xy:
            return 0.0
        xy = np.asarray([self._head_xy[0], self._head_xy[-1]])
        return float(analysis.forward_displacement(xy, self.start[2])[-1])

    def _live(self) -> dict[str, Any]:
        wall = time.monotonic() - self._wall0
        return {"sim_time_s": round(self.world.time, 3), "wall_time_s": round(wall, 3),
                "distance_m": round(self._distance(), 4), "overruns": self.pacer.overruns,
                "worst_lateness_ms": round(self.pacer.worst_lateness * 1e3, 3)}

    def _progress(self, live: dict[str, Any]) -> None:
        rtf = live["sim_time_s"] / live["wall_time_s"] if live["wall_time_s"] > 0 else 0.0
        line = (f"t={live['sim_time_s']:7.2f} s  distance={100 * live['distance_m']:6.1f} cm  "
                f"rtf={rtf:4.2f}  overruns={live['overruns']}")
        if sys.stderr.isatty():
            print("\r" + line, end="", file=sys.stderr, flush=True)
        else:
            print(line, file=sys.stderr, flush=True)

    # -- the end --------------------------------------------------------------------
    def _finish(self) -> dict[str, Any]:
        if self._t_stop is None:
            self._t_stop = self.world.time
        fw_code = self._shutdown_firmware() if getattr(self, "firmware", None) else None
        if self.cfg.progress and sys.stderr.isatty():
            print(file=sys.stderr)
        try:
            self._bus_final = self.bus.stop()
        except Exception as e:  # closing must not hide the run's own outcome
            self._bus_final = {"error": str(e)}
        self.seam_counts = self.seam.bus_counts()
        self.seam.close()
        self._scheduler_used = getattr(self, "scheduler", "normal")
        self._restore_scheduling()
        summary = self._summary(fw_code)
        if self.mocap is not None:
            try:
                summary["mocap"] = self.mocap.close()
            except Exception as e:  # the mocap failing must not lose the run
                summary["mocap"] = {"error": str(e)}
        if getattr(self, "live_image", None) is not None:
            try:
                summary["mocap_image"] = self.live_image.close()
            except Exception as e:  # nor the image path
                summary["mocap_image"] = {"error": str(e)}
        interrupted = self._stop_reason in ("interrupted", "error")
        self.rd.close(summary, interrupted=interrupted)
        try:
            self._plots()
        except Exception as e:  # a plot failing must not lose the run
            self.rd.write_summary(plot_error=str(e))
        self.world.close()
        return summary

    def _summary(self, fw_code) -> dict[str, Any]:
        # Locomotion is measured up to the stop; the firmware's shutdown is not gait.
        t = np.asarray(self._head_t)
        keep = t <= self._t_stop + 1e-9
        t = t[keep]
        xy = np.asarray(self._head_xy).reshape(-1, 2)[keep]
        yaw_goal = np.asarray(self._yaw0_goal)
        ts = np.arange(len(yaw_goal)) / SERVO_LOG_RATE_HZ
        yaw_goal = yaw_goal[ts <= self._t_stop + 1e-9]
        ts = ts[: len(yaw_goal)]
        moved = np.flatnonzero(np.abs(yaw_goal - yaw_goal[0]) > 1e-3) if len(yaw_goal) else []
        t_motion = float(ts[moved[0]]) if len(moved) else None
        period = None
        if t_motion is not None:
            period = analysis.estimate_period(ts[moved[0]:], yaw_goal[moved[0]:])
        # Speed and duty over the whole gait cycles at the end of the run, so that the
        # firmware's start-up (ping, ease-in) does not dilute them.
        w0, w1 = analysis.whole_cycles(float(t[-1]) if len(t) else 0.0, t_motion, period)
        sel = (t >= w0 - 1e-9) if len(t) else np.zeros(0, bool)
        loc = analysis.locomotion(t[sel], xy[sel], self.start[2], self.robot.body_length,
                                  period if w1 > w0 else None)
        total = analysis.locomotion(t, xy, self.start[2], self.robot.body_length, None)
        contacts = np.asarray(self._contacts).reshape(-1, len(self.world.foot_names))
        tc = np.arange(len(contacts)) / CONTACT_LOG_RATE_HZ
        sel_c = (tc <= self._t_stop + 1e-9) & ((tc >= w0 - 1e-9) if w1 > w0 else True)
        contacts = contacts[sel_c]
        wall = time.monotonic() - self._wall0 if hasattr(self, "_wall0") else 0.0
        pacer = self.pacer
        s = {
            "stop_reason": self._stop_reason or "end",
            "sim_time_s": round(self.world.time, 4), "wall_time_s": round(wall, 3),
            "realtime_factor": round(self.world.time / wall, 4) if wall > 0 else None,
            "distance_m": round(total.distance, 5), "lateral_m": round(total.lateral, 5),
            "heading_drift_rad": round(total.heading_drift, 5),
            "gait_window_s": [round(w0, 3), round(w1, 3)],
            "gait_period_s": None if period is None else round(period, 4),
            "cycles": None if loc.cycles is None else round(loc.cycles, 3),
            "cm_per_cycle": None if loc.cm_per_cycle is None else round(loc.cm_per_cycle, 3),
            "bl_per_cycle": None if loc.bl_per_cycle is None else round(loc.bl_per_cycle, 4),
            "body_length_m": round(self.robot.body_length, 4),
            "duty_factor": None if not contacts.size else round(analysis.duty_factor(contacts), 4),
            "max_penetration_m": round(self.world.max_penetration, 5),
            "physics_steps": pacer.steps,
            "overruns": pacer.overruns, "resyncs": pacer.resyncs,
            "lost_time_s": round(pacer.lost_time, 3),
            "overrun_threshold_ms": 2.0,
            "step_lateness_ms": self._lateness(),
            "cpu": self._cpu(wall, self._bus_final.get("cpu_s")),
            "worst_lateness_ms": round(pacer.worst_lateness * 1e3, 3),
            "fell_behind_realtime": bool(pacer.overruns),
            "bus": self._bus_stats(),
            "firmware_exit_code": fw_code,
            "firmware_exit": describe_exit(fw_code) if self.firmware else None,
            "events": dict(self.rd.events.counts),
            "scheduler": getattr(self, "_scheduler_used", None),
            "bus_scheduler": self.bus.scheduler,
        }
        return s

    def _lateness(self) -> dict[str, Any]:
        """How late physics steps started (ms): median, p99, max, and counts over 1/2 ms."""
        late = np.asarray(getattr(self, "_late", []), float) * 1e3
        if not late.size:
            return {}
        return {"p50": round(float(np.median(late)), 4), "p99": round(float(np.percentile(late, 99)), 4),
                "max": round(float(late.max()), 3), "over_1ms": int((late > 1).sum()),
                "over_2ms": int((late > 2).sum()), "steps": int(late.size)}

    @staticmethod
    def _cpu(wall: float, bus_s: float | None) -> dict[str, Any]:
        """CPU seconds of the bench (world) process, of the bus process (as it reported
        them) and of the firmware (the other reaped children)."""
        import resource

        me = resource.getrusage(resource.RUSAGE_SELF)
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        bench, children = me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime
        bus = bus_s or 0.0
        fw = max(children - bus, 0.0)
        frac = lambda x: round(x / wall, 3) if wall > 0 else None  # noqa: E731
        return {"bench_s": round(bench, 3), "bus_s": round(bus, 3), "firmware_s": round(fw, 3),
                "bench_fraction": frac(bench), "bus_fraction": frac(bus),
                "firmware_fraction": frac(fw)}

    def _bus_stats(self) -> dict[str, Any]:
        final = self._bus_final
        counts = {k: final[k] for k in ("requests", "replies", "errors") if k in final} \
            or self.seam_counts
        return {**counts, "baud": self.bus_spec.baud, "timing": self.cfg.timing,
                **({"error": final["error"]} if "error" in final else {})}

    def _plots(self) -> None:
        from .run_plots import displacement_plot, trajectory_plot

        t = np.asarray(self._head_t)
        xy = np.asarray(self._head_xy).reshape(-1, 2)
        trajectory_plot(self.field, xy, self.rd.file("trajectory.png"),
                        title=f"{self.robot.name} on {self.field.name}")
        displacement_plot(t, xy, self.start[2], self.robot.body_length,
                          self.rd.file("displacement.png"))
