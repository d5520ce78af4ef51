"""One run, start to end: the rig, the recorders, the loop, the stop, the summary.

``Run(config).execute()``:

1. checks the config (bad input fails in one line, nothing written);
2. assembles the rig (bus port, world), makes the run directory, the recorders, and
   lets the bus serve (``bench.run.rig``);
3. starts the firmware (with the clock's environment) and runs the loop
   (``bench.run.loop``) until a stop rule (``bench.run.stops``) or a signal;
4. shuts the firmware down while the bus and the world keep running (a real robot's
   servos keep answering as it switches torque off), then stops the bus, writes the
   summary (``bench.run.summary``) and the plots, and tears the rig down.

Whatever happens, the run directory is complete (``bench.run_dir``).
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
from threadpoolctl import threadpool_limits

from firmware_bridge.timing import set_timer_slack

from .. import analysis
from ..firmware_config import FILE_NAME as FIRMWARE_CONFIG, reference_firmware_command
from ..firmware_process import FirmwareProcess, describe_exit
from ..mocap.recorder import MavlinkConfig
from ..mocap.natnet_stream import NatNetConfig
from ..run_dir import RESERVE_BYTES, RunDirectory, disk_full
from firmware_bridge.vtime.lockstep import FirmwareHung

from .clock import Clock, parse_clock
from .config import RunConfig
from .cpu import cpu_figures
from .device_events import DeviceEvents
from .gait import gait_figures
from .loop import RunLoop
from .machine import StealWatch
from .outcome import Outcome, outcome
from .realtime import place_realtime, restore_scheduling
from .reaper import Reaper
from .recorders import (ContactRecorder, LiveImageRecorder, MocapRecorder, Recorder,
                        ServoRecorder, TruthRecorder)
from .rig import Rig, physics_settings
from .stops import Stop, StopReason, StopRules
from .summary import RunSummary

SHUTDOWN_GRACE_S = 3.0      # SIGTERM to SIGKILL of the firmware at the end, s (virtual s in lockstep)


@dataclass
class RunResult:
    run_dir: Path
    summary: dict[str, Any]
    exit_code: int


class _Stopped(Exception):
    pass


class Run:
    """One run; see the module docstring.

    Attributes (once ``execute`` has built them): ``rig``, ``clock``, ``rd`` (the run
    directory), ``firmware`` (the ``FirmwareProcess``, or None), ``stop`` (a ``Stop``).
    """

    def __init__(self, config: RunConfig, on_ready: Callable[[str], None] | None = None):
        self.cfg = config
        self.on_ready = on_ready
        self.stop: Stop | None = None
        self.firmware: FirmwareProcess | None = None
        self.rig: Rig | None = None
        self.loop: RunLoop | None = None
        self.steal: StealWatch | None = None
        self.scheduler = "normal"
        self._cpus: set[int] | None = None
        self._first_check = False
        self.outcome: Outcome | None = None
        self.reaper: Reaper | None = None

    # -- set-up -------------------------------------------------------------------------
    def _build(self) -> None:
        cfg = self.cfg
        self.clock: Clock = parse_clock(cfg.clock, realtime=cfg.realtime, cpu_scale=cfg.cpu_scale,
                                        serve=not cfg.wait_for_firmware,
                                        watchdog_s=cfg.watchdog_s)
        self.reaper = Reaper()      # first: whatever the rig makes, a kill must not leave
        try:
            rig = self.rig = Rig(
                cfg.robot, cfg.terrain, self.clock, seed=cfg.seed, start=cfg.start,
                ahead=cfg.distance or 0.0, transport=cfg.transport, timing=cfg.timing,
                ignore_baud=cfg.ignore_baud,
                rt_priority=cfg.rt_priority + 1 if cfg.rt_priority else 0,
                physics=physics_settings(cfg.physics_rate, cfg.friction), reaper=self.reaper)
        except BaseException:
            self.reaper.done()
            raise
        try:
            self.fault_script = None
            if cfg.faults is not None:   # its targets checked on this robot, nothing written yet
                from ..faults import check_against, load_faults

                self.fault_script = check_against(load_faults(cfg.faults), rig.robot,
                                                  tuple(m.name for m in rig.robot.markers))
            w = rig.world
            self.rd = RunDirectory(cfg.runs_root, label=cfg.label or f"{rig.robot.name}-{rig.field.name}",
                                   path=cfg.run_dir)
            self.rd.events._clock_sim = lambda: w.time
            self.mocap = self.live_image = None
            self.firmware_mavlink = None
            if cfg.mocap:
                mavlink = None
                if cfg.mavlink:
                    also = ()
                    if cfg.firmware is None and cfg.wait_for_firmware:
                        # the reference firmware hears the stream on a port of its own;
                        # the user's address stays the user's
                        self.firmware_mavlink = f"127.0.0.1:{free_udp_port()}"
                        also = (self.firmware_mavlink,)
                    mavlink = MavlinkConfig(cfg.mavlink, odometry=cfg.mavlink_odometry,
                                            also_to=also)
                natnet = (NatNetConfig(cfg.natnet, cfg.natnet_multicast)
                          if cfg.natnet is not None else None)
                self.mocap = MocapRecorder(self.rd, w, rig.robot, rig.field, rate_hz=cfg.mocap_rate,
                                           noise_px=cfg.mocap_noise_px, mavlink=mavlink,
                                           seed=cfg.seed, natnet=natnet)
            if cfg.mocap_image_rate:
                self.live_image = LiveImageRecorder(self.rd, cfg.robot, cfg.terrain,
                                                    cfg.mocap_image_rate, seed=cfg.seed)
            stream = self.mocap.fast.stream if self.mocap is not None else None
            if stream is not None:
                self.clock.count_datagrams(lambda: stream.sent)
            wall = self.clock.wall_in_logs   # no wall fields in a lockstep run's capture
            rig.serve(self.rd.file("bus_capture.jsonl"),
                      capture_started=time.monotonic() if wall else 0.0, repeatable=not wall,
                      fault_seed=self._fault_seed())
        except BaseException:
            rig.close()
            self.reaper.done()
            raise

    def _fault_seed(self) -> int:
        s = self.fault_script
        return self.cfg.seed if s is None or s.seed is None else s.seed

    def _start_faults(self) -> None:
        """The fault script's timeline, polled with the device events."""
        self.faults = None
        if self.fault_script is None:
            return
        from ..faults import FaultTimeline

        rig = self.rig
        models = {s.id: s.model for s in rig.robot.servos}
        self.faults = FaultTimeline(
            self.fault_script, self._fault_seed(), rig.world, rig.bus, self._emit_fault,
            self._distance, mocap=self.mocap.fast if self.mocap is not None else None,
            models=tuple(models[i] for i in rig.world.servo_ids))
        self.devices.also(self.faults.poll)

    def _emit_fault(self, kind: str, **fields: Any) -> None:
        """A fault event, with the firmware log's size when it began
        (``firmware_log_bytes``): what the firmware printed after it can be told apart
        from what it printed before (a study's ``detected`` column)."""
        if kind == "fault":
            try:
                fields["firmware_log_bytes"] = os.path.getsize(self.rd.file("firmware.log"))
            except OSError:      # no firmware of ours (serve, attach): no log
                pass
        self.rd.events.emit(kind, **fields)

    def _write_meta(self) -> None:
        cfg, rig = self.cfg, self.rig
        self.rd.write_meta({
            "kind": "run", "robot": rig.robot.name, "robot_spec": cfg.robot,
            "terrain": rig.field.name, "terrain_rg": rig.field.rg, "seed": cfg.seed,
            "start": {"x": rig.start[0], "y": rig.start[1], "yaw": rig.start[2]},
            "physics": asdict(rig.world.physics), "bus": {"baud": rig.bus_spec.baud,
            "timing": cfg.timing, "port": rig.port, "transport": rig.bus.description,
            "process_pid": rig.bus.pid},
            "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in cfg.__dict__.items()},
        })

    def _open_recorders(self) -> None:
        rd, w, rig = self.rd, self.rig.world, self.rig
        self.truth = TruthRecorder(rd, w, on_row=self.live_image.offer if self.live_image else None)
        self.servos = ServoRecorder(rd, w)
        self.contacts = ContactRecorder(rd, w, rig.robot)
        # the order the rows were always written in: mocap, truth, servos, contacts
        self.recorders: list[Recorder] = [r for r in (self.mocap, self.truth, self.servos,
                                                      self.contacts) if r is not None]

    def _firmware_command(self) -> str:
        cfg = self.cfg
        extra = cfg.firmware_args
        if self.firmware_mavlink and "--mavlink" not in extra:
            # the reference firmware listens on its copy of the mocap stream, so it hears
            # the pose and its telemetry comes back (to the sender) into mavlink.tlog
            extra = f"{extra} --mavlink udpin:{self.firmware_mavlink}".strip()
        # the reference firmware gets this robot's IDs, hub and servos in its config file
        return cfg.firmware or reference_firmware_command(
            self.rig.robot, cfg.firmware_mode, extra, self.rd.file(FIRMWARE_CONFIG))

    # -- the run ------------------------------------------------------------------------
    def execute(self) -> RunResult:
        self.cfg.check()
        self._build()
        cfg, rig = self.cfg, self.rig
        try:
            self._watch_leftovers()
            self._write_meta()
            self._open_recorders()
        except BaseException:   # e.g. a full disk: nothing of the rig may be left running
            try:
                self.clock.close()
                rig.close()
            finally:
                if self.reaper is not None:
                    self.reaper.done()
            raise
        self.rules = StopRules(duration=cfg.duration, distance=cfg.distance,
                               extent=rig.field.extent if cfg.stop_at_edge and rig.field.length > 0
                               else None)
        self.devices = DeviceEvents(rig.world, rig.watchdog_expired, self.rd.events.emit)
        self.devices.also(self._bus_events)
        self._start_faults()
        self._wall0 = time.monotonic()
        self._blas = None
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            if not cfg.wait_for_firmware:
                for line in self.clock.announce(rig.port, self.rd.path):
                    print(line, flush=True)
            if self.on_ready:
                self.on_ready(rig.port)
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
            if cfg.wait_for_firmware:
                self.firmware = rig.start_firmware(self._firmware_command(),
                                                   self.rd.file("firmware.log"),
                                                   env=self.clock.firmware_env())
                self.reaper.watch_group(self.firmware.pid)
                self.rd.events.emit("firmware_start", pid=self.firmware.pid,
                                    argv=self.firmware.argv)
                self.clock.firmware_started(self.firmware.pid)
            self.steal = StealWatch()         # what the host takes from this VM, said
            self._place_realtime()
            set_timer_slack()                 # steps wake on time (timing.py)
            self._wall0 = time.monotonic()
            self.clock.start(self._wall0)
            self.loop = RunLoop(self.clock, rig.world, self.recorders, self.rd.events.emit,
                                self._wall0, on_poll=self.devices.poll, on_flush=self._flush)
            self.loop.run(self._check)
        except _Stopped:
            pass
        except FirmwareHung as e:
            # the watchdog of a virtual-time clock: the firmware goes back on real time
            # so that it can be stopped, and the run ends with a complete directory
            self.stop = Stop(StopReason.FIRMWARE_HUNG, rig.world.time)
            self.rd.events.emit("firmware_hung", message=str(e))
            self.clock.release()
        except OSError as e:
            if not disk_full(e):
                self._error(e)
                raise
            # the disk is full: the reserve makes room for this event and the summary
            self.stop = Stop(StopReason.DISK_FULL, rig.world.time)
            self.rd.release_reserve(keep=RESERVE_BYTES // 2)
            self.rd.events.emit("disk_full", file=e.filename, message=e.strerror or str(e))
        except Exception as e:
            self._error(e)
            raise
        finally:
            try:
                summary = self._finish()
            finally:
                self.reaper.done()
                gc.unfreeze()
                if self._blas is not None:
                    self._blas.restore_original_limits()
                for s, h in old.items():
                    signal.signal(s, h)
        return RunResult(self.rd.path, summary, int(self.outcome.code))

    def _error(self, e: BaseException) -> None:
        self.stop = Stop(StopReason.ERROR, self.rig.world.time)
        self.rd.events.emit("error", message=f"{type(e).__name__}: {e}")

    def _watch_leftovers(self) -> None:
        """Start the reaper: should this process be killed outright, it stops the
        firmware and removes the clock's channel and the pty link."""
        self.reaper.remove(self.rd.reserve)
        for path in self.clock.leftovers():
            self.reaper.remove(path)

    def _on_signal(self, signum, frame) -> None:
        self.stop = Stop(StopReason.INTERRUPTED, self.rig.world.time)
        self._signal = signal.Signals(signum).name

    def _check(self) -> bool:
        """The stop rules at a poll; True (and ``self.stop``) when the run must end."""
        if self.stop is not None:                       # a signal came
            return True
        rig, truth = self.rig, self.truth
        stop = self.rules.check(
            rig.world.time, rig.bus_alive(), rig.bus_exit_code(),
            self.clock.firmware_code(self.firmware) if self.firmware is not None else None,
            truth.last_xy, self._distance)
        if stop is None:
            return False
        self.stop = stop
        self._first_check = self.rules.checks == 1
        if stop.event is not None:
            self.rd.events.emit(stop.event[0], **stop.event[1])
        raise _Stopped

    def _bus_events(self) -> None:
        """The bus's own events (late replies) into events.jsonl, at their sim time."""
        for e in self.rig.bus_events():
            e = dict(e)
            self.rd.events.emit(e.pop("kind"), **e)

    def _place_realtime(self) -> None:
        """``place_realtime`` for this run, said in the events when not permitted."""
        self.scheduler, self._cpus = place_realtime(self.cfg.rt_priority, self.rig.bus,
                                                    self.cfg.pin_cpus)
        if "not permitted" in self.scheduler:
            self.rd.events.emit("realtime_priority_unavailable", requested=self.cfg.rt_priority)

    def _restore_scheduling(self) -> None:
        if self.scheduler.startswith("SCHED_FIFO"):
            restore_scheduling(self._cpus)

    # -- live figures -------------------------------------------------------------------
    def _distance(self) -> float:
        t = self.truth
        if t.last_xy is None:
            return 0.0
        return float(analysis.forward_displacement(np.asarray([t.first_xy, t.last_xy]),
                                                   self.rig.start[2])[-1])

    def _live(self) -> dict[str, Any]:
        wall = time.monotonic() - self._wall0
        return {"sim_time_s": round(self.rig.world.time, 3), "wall_time_s": round(wall, 3),
                "distance_m": round(self._distance(), 4), "overruns": 0,
                **self.clock.live()}

    def _flush(self) -> None:
        live = self._live()
        stolen = self.steal.poll() if self.steal is not None else None
        if stolen is not None:
            self.rd.events.emit("machine_stall", steal_ms=round(stolen, 1))
        self.rd.flush(live)
        if self.cfg.progress:
            rtf = live["sim_time_s"] / live["wall_time_s"] if live["wall_time_s"] > 0 else 0.0
            line = (f"t={live['sim_time_s']:7.2f} s  distance={100 * live['distance_m']:6.1f} cm  "
                    f"rtf={rtf:4.2f}  overruns={live['overruns']}")
            if sys.stderr.isatty():
                print("\r" + line, end="", file=sys.stderr, flush=True)
            else:
                print(line, file=sys.stderr, flush=True)

    # -- the end ------------------------------------------------------------------------
    def _shutdown_firmware(self) -> int | None:
        """SIGTERM the firmware and keep the bus and world running while it shuts
        down; SIGKILL after ``SHUTDOWN_GRACE_S``."""
        fw = self.firmware
        if fw is None:
            return None
        if fw.poll() is not None:
            code = fw.stop()
            if code != 0 and self.cfg.aftermath_s > 0:
                self._aftermath()
            return code
        if self.stop is not None and self.stop.reason is StopReason.DISK_FULL:
            # no more steps (their logs have nowhere to go): stop it off the clock
            self.rd.events.emit("firmware_stop", reason=self.stop.reason.value)
            self.clock.release()
            code = fw.stop(grace=SHUTDOWN_GRACE_S)
            self.rd.events.emit("firmware_exit" if code == 0 else "firmware_crash", code=code,
                                how=describe_exit(code), during="shutdown")
            return code
        reason = self.stop.reason.value if self.stop is not None else "end"
        self.rd.events.emit("firmware_stop", reason=reason)
        self.clock.terminate_firmware(fw)
        clock, world = self.clock, self.rig.world
        wall0, sim0 = time.monotonic(), world.time
        try:
            self.loop.run(lambda: clock.firmware_code(fw) is not None
                          or clock.shutdown_over(wall0, sim0, world.time, SHUTDOWN_GRACE_S))
        except Exception as e:  # keep going: the firmware must still be stopped
            self.rd.events.emit("error", where="shutdown", message=str(e))
        code = fw.stop(grace=0.5)
        self.rd.events.emit("firmware_exit" if code == 0 else "firmware_crash", code=code,
                            how=describe_exit(code), during="shutdown")
        return code

    def _aftermath(self) -> None:
        """The firmware crashed: the world and the bus run on ``aftermath_s`` of sim time,
        so the summary says what its servos do with no control loop."""
        until = self.rig.world.time + self.cfg.aftermath_s
        self.rd.events.emit("aftermath", until_s=round(until, 4))
        try:
            self.loop.run(lambda: self.rig.world.time >= until - 1e-9)
        except Exception as e:  # keep going: the run must still end
            self.rd.events.emit("error", where="aftermath", message=str(e))

    def _finish(self) -> dict[str, Any]:
        rig = self.rig
        t_stop = self.stop.at if self.stop is not None else rig.world.time
        # the firmware shuts down while the loop runs on, if the loop ever ran
        fw_code = self._shutdown_firmware() if self.loop is not None else (
            self.firmware.stop() if self.firmware else None)
        if self.cfg.progress and sys.stderr.isatty():
            print(file=sys.stderr)
        bus_final = rig.stop_bus()
        self._bus_events()
        if getattr(self, "faults", None) is not None:
            self.faults.close()
        counts = rig.bus_counts()
        scheduler = self.scheduler
        self._restore_scheduling()
        self.outcome = outcome(self.stop, self._first_check,
                               interrupt_completes=not self.cfg.wait_for_firmware,
                               shutdown_code=fw_code)
        summary = self._summary(t_stop, fw_code, bus_final, counts, scheduler)
        interrupted = self.stop is not None and self.stop.reason in (
            StopReason.INTERRUPTED, StopReason.ERROR, StopReason.DISK_FULL)
        self.rd.close(summary, interrupted=interrupted)
        try:
            if self.stop is None or self.stop.reason is not StopReason.DISK_FULL:
                self._plots()
        except Exception as e:  # a plot failing must not lose the run
            self.rd.write_summary(plot_error=str(e))
        self.clock.close()
        rig.close()
        return summary

    def _summary(self, t_stop: float, fw_code: int | None, bus_final: dict[str, Any],
                 counts: dict[str, int], scheduler: str) -> dict[str, Any]:
        rig, w = self.rig, self.rig.world
        wall = time.monotonic() - self._wall0
        parts = {}
        if self.steal is not None:
            parts["machine"] = self.steal.summary()
        if self.mocap is not None:
            parts["mocap"] = self.mocap.close()
        if self.live_image is not None:
            parts["mocap_image"] = self.live_image.close()
        if getattr(self, "faults", None) is not None:
            parts["faults"] = self.faults.summary(bus_final.get("faults"))
        # left powered with no control loop? (the firmware has stopped by now)
        parts["torque_on_at_end"] = [sid for sid, j in zip(w.servo_ids, w.joint_names)
                                     if w.servo_state(j).torque_enabled]
        # ... of those, the ones their Bus Watchdog stopped (holding still, goals refused)
        parts["watchdog_stopped_at_end"] = [
            sid for k, sid in enumerate(w.servo_ids)
            if sid in parts["torque_on_at_end"] and rig.watchdog_expired(k)]
        totals = {k: bus_final[k] for k in ("requests", "replies", "errors") if k in bus_final} \
            or counts
        s = RunSummary(
            stop_reason=self.stop.reason if self.stop is not None else StopReason.END,
            sim_time_s=w.time, wall_time_s=wall,
            gait=gait_figures(self.truth.path(), self.servos.goals(), self.contacts.matrix(),
                              t_stop, rig.start[2], rig.robot.body_length),
            body_length_m=rig.robot.body_length, max_penetration_m=w.max_penetration,
            clock=self.clock.summary(), cpu=cpu_figures(wall, bus_final.get("cpu_s"),
                                                 self.firmware.cpu_s if self.firmware else None),
            bus={**totals, "baud": rig.bus_spec.baud, "timing": self.cfg.timing,
                 "reply_lateness_ms": bus_final.get("reply_lateness_ms"),
                 **({"error": bus_final["error"]} if "error" in bus_final else {})},
            firmware_exit_code=fw_code,
            firmware_exit=describe_exit(fw_code) if self.firmware else None,
            events=dict(self.rd.events.counts), scheduler=scheduler,
            bus_scheduler=rig.bus.scheduler, outcome=self.outcome, recorders=parts)
        self.result = s
        return s.to_dict()

    def _plots(self) -> None:
        if not self.cfg.plots:
            return
        from ..run_plots import displacement_plot, trajectory_plot

        rig = self.rig
        t, xy = self.truth.path()
        trajectory_plot(rig.field, xy, self.rd.file("trajectory.png"),
                        title=f"{rig.robot.name} on {rig.field.name}")
        displacement_plot(t, xy, rig.start[2], rig.robot.body_length,
                          self.rd.file("displacement.png"))


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that nothing holds now (the kernel's pick)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]
