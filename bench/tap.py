"""``merbench tap``: a recording tap between a firmware and a real servo bus.

``TapRun(config).execute()``:

1. opens the real port (``firmware_bridge.tap.Tap``: exclusive, at ``baud``) and the
   firmware's pty; a missing or busy port still leaves a complete run directory whose
   event (``port_error``) names the cause, and ends with one line (exit 2);
2. writes the run directory of a simulated run, ``meta.json`` saying ``"kind": "real"``:
   ``bus_capture.jsonl`` (every byte both ways), ``servos.csv`` and ``contacts.csv``
   rebuilt from the traffic (``recorders.rebuilt``), ``events.jsonl`` (timeouts, CRC
   errors, hardware-error bits: ``firmware_bridge.bus_monitor``), ``summary.json``;
   with ``decode``, one decoded line a transaction on stdout as it happens;
3. starts the firmware (``{port}`` is the tap's pty) or, without one, waits for one on
   the link until Ctrl-C; forwards until the firmware exits or a signal comes (then
   the firmware is stopped, SIGTERM then SIGKILL, while the tap still forwards: a
   firmware that switches torque off as it exits reaches the servos);
4. safe stop, unless ``safe_stop`` is off: SYNC WRITE Torque Enable = 0 to every ID
   seen, twice, then a SYNC READ of Torque Enable to confirm (``safe_stop`` event with
   the IDs confirmed off); a real robot must not keep pushing at its last goal;
5. with ``twin``, the simulated robot beside the real one (``bench.twin``);
6. with ``natnet``, a Motive's NatNet stream recorded as ``mocap.csv`` on the tap's
   clock (``bench.mocap.natnet_record``); no Motive answering ends the run before the
   firmware starts (exit 2, one line).

A port that vanishes mid-run (``port_lost``) ends the run the same way, but for the
safe stop (nothing to send it on): exit 1, one line.
"""

from __future__ import annotations

import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_bridge.bus_monitor import BusMonitor
from firmware_bridge.bus_spec import robot_bus_spec
from firmware_bridge.capture import BusEvent, CaptureWriter, Direction
from firmware_bridge.commands import device_models
from firmware_bridge.decode import Decoder, Transaction, table_items
from firmware_bridge.errors import MerbenchError
from firmware_bridge.protocol import BROADCAST_ID, Instruction, encode_instruction
from firmware_bridge.tap import PortError, Tap, safe_stop_packets
from firmware_bridge.timing import set_timer_slack, short_slice

from .firmware_process import FirmwareProcess, describe_exit
from .robot import load_robot
from .run.outcome import ExitCode, OUTCOME
from .run.realtime import restore_scheduling
from .run.recorders.rebuilt import RebuiltContactRecorder, RebuiltServoRecorder
from .run_dir import RunDirectory

SHUTDOWN_GRACE_S = 3.0      # SIGTERM to SIGKILL of the firmware, s
SAFE_STOP_REPEAT = 2        # the torque-off packets are sent this many times
CONFIRM_S = 0.5             # longest the confirming read waits for its replies, s
BOOKKEEPING_SLICE_S = 1e-4  # the bookkeeping's fair-scheduler slice, s (the kernel's least)


class TapFailure(MerbenchError):
    """The tap ended on a port failure (the run directory is complete)."""

    def __init__(self, message: str, exit_code: int):
        super().__init__(message)
        self.exit_code = exit_code


@dataclass
class TapConfig:
    port: str
    baud: int = 1_000_000
    robot: str = "mer_n6_point"
    firmware: str | None = None        # None: an external firmware on the link
    link: str | None = None
    runs_root: Path = Path("runs")
    run_dir: Path | None = None
    decode: bool = False
    safe_stop: bool = True
    twin: bool = False
    terrain: str = "flat"
    start: tuple[float, float, float] | None = None
    seed: int = 0
    plots: bool = True
    progress: bool = True
    rt_priority: int = 50               # SCHED_FIFO while forwarding, when permitted (0: normal)
    natnet: str | None = None           # a Motive's NatNet command address HOST[:PORT] to record
    natnet_local: str = "127.0.0.1"     # ... this machine's address on Motive's network
    natnet_multicast: str | None = None  # ... the group, when Motive streams multicast
    extra: dict[str, Any] = field(default_factory=dict)


class LiveDecode:
    """Prints one decoded line a transaction as the monitor sees its packets."""

    def __init__(self, models: dict[str, str], started: float, out=sys.stdout):
        cache = {m: table_items(m) for m in set(models.values())}
        by_id = {int(k): cache[v] for k, v in models.items()}
        self.decoder = Decoder(lambda i: by_id.get(i), started=started)
        self.current: Transaction | None = None
        self.out = out

    def packet(self, time: float, direction: Direction, p) -> None:
        event = BusEvent(time, direction, p.raw, p)
        if direction is Direction.HOST:
            self.flush()
            self.current = Transaction(event)
        else:
            if self.current is None:
                self.current = Transaction(None)
            self.current.replies.append(event)

    def flush(self) -> None:
        if self.current is not None:
            print(self.decoder.line(self.current), file=self.out, flush=True)
            self.current = None


class TapRun:
    """One tapped run (see the module docstring)."""

    def __init__(self, config: TapConfig, on_ready=None):
        self.cfg = config
        self.on_ready = on_ready
        self.stop_reason: str | None = None
        self.port_error: PortError | None = None
        self.firmware: FirmwareProcess | None = None
        self.twin = None
        self.natnet = None
        self.start_error: MerbenchError | None = None
        self.dropped_said = False

    # -- set-up -------------------------------------------------------------------------
    def execute(self) -> dict[str, Any]:
        cfg = self.cfg
        self.robot = load_robot(cfg.robot)
        self.spec = robot_bus_spec(cfg.robot)
        try:
            self.tap = Tap(cfg.port, cfg.baud, cfg.link, priority=cfg.rt_priority)
        except PortError as e:
            self._failed_start(e)
            raise TapFailure(str(e), ExitCode.BAD_INPUT) from None
        try:
            return self._run()
        finally:
            self.tap.close()

    def _open_dir(self) -> RunDirectory:
        rd = RunDirectory(self.cfg.runs_root, label=f"real-{self.robot.name}",
                          path=self.cfg.run_dir)
        self.t0 = time.monotonic()
        self.t0_unix = time.time()      # when the tap's clock read 0 (aligns a Motive export)
        rd.events._clock_sim = lambda: time.monotonic() - self.t0
        return rd

    def _meta(self, rd: RunDirectory, **more: Any) -> None:
        cfg = self.cfg
        rd.write_meta({"kind": "real", "robot": self.robot.name, "robot_spec": cfg.robot,
                       "bus": {"port": cfg.port, "baud": cfg.baud, "link": cfg.link,
                               "safe_stop": cfg.safe_stop},
                       "firmware": cfg.firmware, "twin": cfg.twin,
                       "started_unix": round(self.t0_unix, 6),
                       "config": {k: (str(v) if isinstance(v, Path) else v)
                                  for k, v in cfg.__dict__.items()}, **more})

    def _failed_start(self, e: PortError) -> None:
        rd = self._open_dir()
        self._meta(rd)
        rd.events.emit("port_error", cause=e.cause, port=self.cfg.port, message=str(e))
        rd.close({"kind": "real", "stop_reason": f"port {e.cause}", "sim_time_s": 0.0,
                  "outcome": OUTCOME[ExitCode.BAD_INPUT], "outcome_why": str(e),
                  "exit_code": int(ExitCode.BAD_INPUT)}, interrupted=False)
        self.run_dir = rd.path

    def _run(self) -> dict[str, Any]:
        cfg, tap = self.cfg, self.tap
        rd = self.rd = self._open_dir()
        self.run_dir = rd.path
        t0 = self.t0

        def emit(kind: str, t: float | None = None, **fields: Any) -> None:
            rd.events.emit(kind, **({} if t is None else {"t": round(t - t0, 6)}), **fields)

        self.monitor = BusMonitor(self.spec, emit=emit)
        models = device_models(self.monitor.devices.values())
        self._meta(rd, port=tap.firmware_port)
        self.capture = CaptureWriter(rd.file("bus_capture.jsonl"), started=self.t0,
                                     baud=cfg.baud, timing="real",
                                     transport=f"tap {cfg.port}", devices=models)
        self.decode = LiveDecode(models, self.t0) if cfg.decode else None
        if self.decode is not None:
            self.monitor.on_packet = self.decode.packet
        self.servos = RebuiltServoRecorder(rd, self.robot, self.monitor)
        self.contacts = RebuiltContactRecorder(rd, self.robot, self.monitor)
        if cfg.twin:
            from .twin import Twin

            self.twin = Twin(self.robot, cfg.robot, cfg.terrain, cfg.start, cfg.seed, rd.path)
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        fw_code = None
        try:
            if cfg.natnet:      # first: its client's threads stay at normal priority
                self._start_natnet()
            # the tap's forwarding thread runs at real-time priority where permitted: on a
            # loaded machine a normal thread waits milliseconds to run, and every reply with
            # it. This thread (the bookkeeping: capture, decoding, the rows, the twin's feed)
            # stays normal: every pty hop is finished by a kernel worker of normal priority,
            # and this thread's bursts at real-time priority kept them off its CPU (0.2-0.8
            # ms every wake-up: the tail of every pty on the machine, docs/real-robot.md).
            # With a short slice (taken once the children are started: they would inherit
            # it) a waking worker preempts it within 0.1 ms. Its files do not depend on when
            # it runs (the rows are due at the traffic's stamps); the ring holds a minute of
            # a full bus while it waits
            self.scheduler = f"{tap.scheduler}, bookkeeping normal"
            set_timer_slack()
            if "not permitted" in self.scheduler:
                rd.events.emit("realtime_priority_unavailable", requested=cfg.rt_priority)
            if cfg.firmware:
                self.firmware = FirmwareProcess(cfg.firmware, tap.firmware_port,
                                                rd.file("firmware.log"))
                self.firmware.start()
                rd.events.emit("firmware_start", pid=self.firmware.pid, argv=self.firmware.argv)
            if short_slice(BOOKKEEPING_SLICE_S):
                self.scheduler += f" (slice {BOOKKEEPING_SLICE_S * 1e3:g} ms)"
            if self.on_ready:
                self.on_ready(tap.firmware_port, rd.path)
            try:
                tap.serve(self._until, self._record)
                fw_code = self._stop_firmware()
                if cfg.safe_stop:
                    self._safe_stop()
            except PortError as e:
                self.port_error = e
                self.stop_reason = "port lost"
                rd.events.emit("port_lost", cause=e.cause, port=cfg.port, message=str(e))
                tap.drain(self._record)
                fw_code = self._stop_firmware(forward=False)
        finally:
            restore_scheduling(None)
            for s, h in old.items():
                signal.signal(s, h)
            if self.firmware is not None and self.firmware.poll() is None:
                self.firmware.stop(grace=0.5)
            summary = self._finish(fw_code)
        if self.port_error is not None:
            raise TapFailure(str(self.port_error), ExitCode.BENCH_FAILURE)
        return summary

    def _start_natnet(self) -> None:
        """Record the Motive's stream into mocap.csv on the tap's clock."""
        from .mocap.natnet_record import NatNetRecorder
        from .mocap.recorder import CSV_NAME

        cfg, rd = self.cfg, self.rd
        self.natnet = NatNetRecorder(rd.file(CSV_NAME), cfg.natnet, local=cfg.natnet_local,
                                     multicast=cfg.natnet_multicast,
                                     clock=lambda: time.monotonic() - self.t0,
                                     take_name=rd.path.name)
        try:
            self.natnet.start()
        except MerbenchError as e:
            rd.events.emit("natnet_error", server=cfg.natnet, message=str(e))
            self.stop_reason = "no NatNet server"
            self.start_error = e
            raise TapFailure(str(e), ExitCode.BAD_INPUT) from None
        rd.events.emit("natnet_connected", server=cfg.natnet)

    # -- the loop -----------------------------------------------------------------------
    def _on_signal(self, signum, frame) -> None:
        self.stop_reason = "interrupted"

    def _record(self, t: float, direction: Direction, data: bytes) -> None:
        self._rows(t - self.t0)         # the rows due before this chunk, without it
        self.capture.write(BusEvent(t, direction, data))
        self.monitor.feed(t, direction, data)
        if self.twin is not None and direction is Direction.HOST:
            self.twin.send(t - self.t0, data)

    def _say_dropped(self) -> None:
        """Once: the bookkeeping fell a ring behind and the record lost bytes (the
        forwarding did not)."""
        if self.tap.dropped_bytes and not self.dropped_said:
            self.dropped_said = True
            self.rd.events.emit("capture_overflow", dropped_bytes=self.tap.dropped_bytes)

    def _rows(self, t: float) -> None:
        self.servos.record(t)
        self.contacts.record(t)

    def _until(self) -> bool:
        t = time.monotonic() - self.t0
        self._rows(self.tap.taken_at - self.t0)     # every chunk stamped before is fed
        self._say_dropped()
        self.capture.flush()
        if self.twin is not None:
            self.twin.tick(t)
        if self.rd.flush_if_due():
            self._progress(t)
        if self.stop_reason is not None:
            return True
        fw = self.firmware
        if fw is not None and fw.poll() is not None:
            self.stop_reason = "firmware exited"
            return True
        return False

    def _progress(self, t: float) -> None:
        if not self.cfg.progress or self.cfg.decode:
            return
        m = self.monitor
        line = (f"t={t:7.1f} s  packets {m.packets[Direction.HOST]} out / "
                f"{m.packets[Direction.DEVICE]} in  timeouts {m.counts.get('timeout', 0)}  "
                f"ids seen {len(m.seen)}")
        end = "" if sys.stderr.isatty() else "\n"
        print(("\r" if end == "" else "") + line, end=end, file=sys.stderr, flush=True)

    # -- the end ------------------------------------------------------------------------
    def _stop_firmware(self, forward: bool = True) -> int | None:
        """Stop the firmware if it still runs, forwarding meanwhile (``forward``)."""
        fw = self.firmware
        if fw is None:
            return None
        if fw.poll() is not None:
            code = fw.stop()
            self.rd.events.emit("firmware_exit" if code == 0 else "firmware_crash", code=code,
                                how=describe_exit(code))
            return code
        self.rd.events.emit("firmware_stop", reason=self.stop_reason or "end")
        fw.terminate()
        if forward:
            deadline = time.monotonic() + SHUTDOWN_GRACE_S
            self.tap.serve(lambda: fw.poll() is not None or time.monotonic() > deadline,
                           self._record)
        code = fw.stop(grace=0.5)
        self.rd.events.emit("firmware_exit" if code == 0 else "firmware_crash", code=code,
                            how=describe_exit(code), during="shutdown")
        return code

    def _safe_stop(self) -> None:
        """Torque Enable = 0 to every ID seen; confirmed by reading it back."""
        self.tap.drain(self._record)
        self.monitor.finish()
        targets = self.monitor.torque_ids()
        packets = safe_stop_packets(targets)
        if not packets:
            self.rd.events.emit("safe_stop", ids=[], confirmed=[], note="no servo seen")
            self.safe = {"ids": [], "confirmed": []}
            return
        for _ in range(SAFE_STOP_REPEAT):
            for p in packets:
                self.tap.send(p)
            self.tap.listen(0.01)
        t_sent = time.monotonic()
        ids = sorted(i for v in targets.values() for i in v)
        m = self.monitor

        def confirmed() -> list[int]:
            return [i for i in ids if m.reported(i, "Torque Enable") == 0
                    and m.reported_at.get(i, 0.0) >= t_sent]

        for addr, group in sorted(targets.items()):
            params = bytes([addr & 0xFF, addr >> 8, 1, 0, *sorted(group)])
            self.tap.send(encode_instruction(BROADCAST_ID, Instruction.SYNC_READ, params))
            end = time.monotonic() + CONFIRM_S
            while time.monotonic() < end:
                self.tap.listen(0.005)
                self.tap.drain(self._record)
                if all(i in confirmed() for i in group):
                    break
        self.monitor.finish()
        confirmed = confirmed()
        self.safe = {"ids": ids, "confirmed": confirmed,
                     "unconfirmed": [i for i in ids if i not in confirmed]}
        self.rd.events.emit("safe_stop", **self.safe)

    def _finish(self, fw_code: int | None) -> dict[str, Any]:
        cfg, rd, m = self.cfg, self.rd, self.monitor
        try:
            self.tap.pump()
        except PortError:       # already said (port_lost)
            pass
        self.tap.drain(self._record)
        self._say_dropped()
        m.finish()
        if self.decode is not None:
            self.decode.flush()
        # the recording stops before the run's end is taken: no row lies past it
        mocap = None
        if self.natnet is not None:
            try:
                mocap = self.natnet.close()
            except Exception as e:   # a failing recorder does not fail the run
                mocap = {"error": f"{type(e).__name__}: {e}"}
        t_end = time.monotonic() - self.t0
        self._rows(t_end)
        self.capture.close()
        if self.cfg.progress and not cfg.decode and sys.stderr.isatty():
            print(file=sys.stderr)
        reason = self.stop_reason or "end"
        if self.port_error is not None:
            code, why = ExitCode.BENCH_FAILURE, f"the port was lost: {self.port_error}"
        elif self.start_error is not None:
            code, why = ExitCode.BAD_INPUT, str(self.start_error)
        elif reason == "interrupted":
            code, why = (ExitCode.INTERRUPTED if cfg.firmware else ExitCode.COMPLETED), reason
        elif fw_code not in (None, 0) and reason == "firmware exited":
            code, why = ExitCode.FIRMWARE_FAILURE, f"the firmware {describe_exit(fw_code)}"
        else:
            code, why = ExitCode.COMPLETED, reason
        from .analysis import duty_factor, estimate_period

        ts, goal = self.servos.goals()
        _, c = self.contacts.matrix()
        period = estimate_period(ts, goal) if len(goal) > 10 else None
        summary: dict[str, Any] = {
            "kind": "real", "stop_reason": reason, "sim_time_s": round(t_end, 4),
            "wall_time_s": round(t_end, 3), "gait_period_s": None if period is None
            else round(period, 4),
            "duty_factor": round(duty_factor(c), 4) if c.size else None,
            "bus": {"port": cfg.port, "baud": self.tap.baud,
                    "packets_out": m.packets[Direction.HOST],
                    "packets_in": m.packets[Direction.DEVICE],
                    "bytes_out": self.tap.bytes[Direction.HOST],
                    "bytes_in": self.tap.bytes[Direction.DEVICE],
                    "timeouts": m.counts.get("timeout", 0),
                    "crc_errors": m.counts.get("crc_error", 0),
                    "hardware_errors": m.counts.get("hardware_error", 0),
                    "status_errors": m.counts.get("status_error", 0),
                    "capture_dropped_bytes": self.tap.dropped_bytes,
                    "ids_seen": sorted(m.seen)},
            "safe_stop": getattr(self, "safe", None) if cfg.safe_stop else "off",
            "scheduler": getattr(self, "scheduler", "normal"),
            "firmware_exit_code": fw_code,
            "firmware_exit": describe_exit(fw_code) if self.firmware else None,
            "events": dict(rd.events.counts),
            "outcome": OUTCOME[code], "outcome_why": why, "exit_code": int(code),
        }
        if mocap is not None:
            summary["mocap"] = mocap
        if self.twin is not None:
            if cfg.progress:
                print("waiting for the twin to catch up with the real run...", file=sys.stderr,
                      flush=True)
            try:
                summary["twin"] = self.twin.finish(rd, self.servos, plots=cfg.plots)
            except Exception as e:   # the twin failing must not lose the real run
                summary["twin"] = {"error": f"{type(e).__name__}: {e}"}
        rd.close(summary, interrupted=reason == "interrupted" or self.port_error is not None)
        self.summary = summary
        return summary
