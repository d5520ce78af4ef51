"""The servo bus in a process of its own, joined to the physics through a ``SharedSeam``.

``merbench run`` starts it (``BusProcess``) so that replies never wait behind a physics
step and a request never delays one (docs/realtime.md). The child runs
``python -m firmware_bridge.bus_process`` and talks JSON lines:

1. It opens the transport and builds the devices, then prints
   ``{"ready": true, "port": ..., "description": ...}``, or ``{"error": "..."}`` and
   exits 2 (a busy port, a bad spec): the parent fails before it writes anything.
2. It waits for one line on stdin, ``{"serve": {"seam": PATH, "slots": [ID, ...],
   "hub": ID, "capture": PATH or null, "capture_started": MONOTONIC_S}}``: slot k of the
   seam is the servo with ID ``slots[k]``. Once it has mapped the seam it prints
   ``{"serving": true}`` (the parent then unlinks the file: nothing is left behind,
   even after a kill -9). With ``"scaled": {"scale": K, "at": S, "wall": W}`` it times
   replies on a firmware's scaled clock, which read S s when the wall's MONOTONIC read W
   and runs K x as fast. While serving it also reads ``{"fault": {"n": N, "kind": ...}}``
   and ``{"fault_end": N}``: scripted faults (``bus_faults``), whose counts its stats give.
3. It serves until stdin closes or reads ``{"stop": true}`` (SIGINT is ignored: on
   Ctrl-C the parent still needs the bus while the firmware shuts down; SIGTERM ends
   it too), then prints ``{"stats": {...}}`` (counters, CPU, and ``reply_lateness_ms``,
   how late replies went out: ``reply_latency``) and exits 0. Meanwhile it prints
   ``{"event": {"kind": "late_reply", "t_sim": ..., ...}}`` for each reply later than
   the SDK's packet timeout (the first 20, then every 100th), which the parent takes
   with ``BusProcess.events()``.

Devices keep sim time (the seam's clock): Realtime Tick and the Bus Watchdog follow the
simulation, as in one process.
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import resource
import select
import signal
import subprocess
import sys
import threading
import time
from typing import Any, Callable, Sequence

from .errors import MerbenchError, TransportError
from .timing import lock_memory, realtime_scheduling

PUBLISH_FLAGS_S = 0.05      # watchdog flags and counters to the seam, s
IDLE_S = 0.005              # longest select() without traffic (Bus Watchdog ticks)
LATE_EVENTS = 20            # late replies reported one by one; then every 100th


def late_reply_event(t_sim: float, late_s: float, count: int) -> dict[str, Any]:
    """The event of a reply later than the SDK's packet timeout (``reply_latency``):
    the firmware had stopped waiting, so to it the request got no reply."""
    return {"kind": "late_reply", "t_sim": round(t_sim, 6),
            "late_ms": round(late_s * 1e3, 3), "count": count}


# -- the child ---------------------------------------------------------------------------
class CountingEngine:
    """The bus engine, counting replies and status packets that carry an error."""

    def __init__(self, engine):
        self.engine = engine
        self.replies = 0
        self.errors = 0

    def feed(self, data: bytes, line_baud: int | None = None) -> list:
        replies = self.engine.feed(data, line_baud)
        self.replies += len(replies)
        for r in replies:
            if len(r.data) > 8 and r.data[8] & 0x7F:  # status packet's error byte
                self.errors += 1
        return replies

    def tick(self) -> None:
        self.engine.tick()


def _say(obj: dict) -> None:
    try:
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()
    except BrokenPipeError:
        # The parent is gone (killed): nobody reads; stdout to /dev/null so that the
        # interpreter's own flush at exit does not fail again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


def _read_line(fd: int, buf: bytearray) -> str | None:
    """Read what stdin has; the first complete line, '' at EOF, None if incomplete."""
    chunk = os.read(fd, 65536)
    if not chunk:
        return ""
    buf.extend(chunk)
    if b"\n" in buf:
        line, _, rest = bytes(buf).partition(b"\n")
        buf[:] = rest
        return line.decode() or " "
    return None


def _next_line(buf: bytearray) -> str | None:
    """The next complete line already in ``buf``, or None."""
    if b"\n" not in buf:
        return None
    line, _, rest = bytes(buf).partition(b"\n")
    buf[:] = rest
    return line.decode() or " "


def child_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m firmware_bridge.bus_process")
    ap.add_argument("--robot", required=True, help="robot spec name or path (its bus)")
    ap.add_argument("--transport", default="pty://")
    ap.add_argument("--timing", default="wire", choices=("wire", "fast"))
    ap.add_argument("--ignore-baud", action="store_true")
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="serve at this SCHED_FIFO priority when permitted (0: normal)")
    args = ap.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    from .bus import Bus
    from .bus_spec import robot_bus_spec
    from .capture import CaptureWriter
    from .commands import device_models
    from .devices import ServoDevice, ContactHubDevice, build_devices
    from .engine import BusEngine
    from .shared_io import SharedSeam
    from .timing import set_timer_slack
    from .transports import open_transport

    seam_box: list[SharedSeam] = []
    clock = lambda: seam_box[0].clock() if seam_box else 0.0  # noqa: E731
    try:
        spec = robot_bus_spec(args.robot)
        devices = build_devices(spec, clock=clock)
        transport = open_transport(args.transport)
    except MerbenchError as e:
        _say({"error": str(e)})
        return 2
    port = getattr(transport, "link", None) or getattr(transport, "slave_path", None) \
        or transport.description
    scheduler = realtime_scheduling(args.rt_priority)
    if scheduler.startswith("SCHED_FIFO") and lock_memory():
        scheduler += ", memory locked"
    _say({"ready": True, "port": str(port), "description": transport.description,
          "baud": spec.baud, "devices": device_models(devices), "scheduler": scheduler})

    buf = bytearray()
    line = None
    while line is None and not stop.is_set():
        r, _, _ = select.select([0], [], [], 0.5)
        if r:
            line = _read_line(0, buf)
    if not line or not line.strip():
        transport.close()
        return 0
    serve = json.loads(line).get("serve")
    if serve is None:                            # told to stop before serving
        transport.close()
        return 0
    seam = SharedSeam.attach(serve["seam"])
    seam_box.append(seam)
    by_id = {d.id: d for d in devices}
    slots: list[tuple[int, Any]] = []
    for k, dev_id in enumerate(serve["slots"]):
        d = by_id.get(dev_id)
        if not isinstance(d, ServoDevice):
            _say({"error": f"the bus has no servo with ID {dev_id}"})
            return 2
        d.state_source = seam.state_source(k)
        slots.append((k, d))
    hub = by_id.get(serve.get("hub"))
    if isinstance(hub, ContactHubDevice):
        hub.state_source = seam.contact_state
    lockstep = serve.get("lockstep")
    if lockstep is not None:                     # the host of a pipelined lockstep run
        from .vtime import pipeline

        try:
            sock = pipeline.connect(lockstep["socket"])
        except OSError as e:
            _say({"error": f"lockstep: cannot reach the world ({e})"})
            return 2
    _say({"serving": True})                      # mapped: the parent may unlink the file

    engine = CountingEngine(BusEngine(devices, clock))
    capture = None
    host_box: list[Any] = []
    bus_clock, rate = (lambda: host_box[0].time()) if lockstep is not None else time.monotonic, 1.0
    scaled = serve.get("scaled")
    if scaled is not None:                       # the firmware's clock, K x the wall's
        rate, s0, m0 = float(scaled["scale"]), float(scaled["at"]), float(scaled["wall"])
        bus_clock = lambda: s0 + rate * (time.monotonic() - m0)  # noqa: E731
    if serve.get("capture"):
        repeatable = lockstep is not None        # no wall-clock fields in a lockstep capture
        capture = CaptureWriter(serve["capture"], started=serve.get("capture_started",
                                time.monotonic()), baud=spec.baud, timing=args.timing,
                                wall_stamp=not repeatable,
                                transport="pty" if repeatable else transport.description,
                                devices=device_models(devices))
    bus = Bus(transport, engine, timing=args.timing, baud=spec.baud,
              ignore_baud=args.ignore_baud, capture=capture, clock=bus_clock)
    bus.tick_interval = IDLE_S
    from .bus_faults import BusFaults

    faults = bus.faults = BusFaults(devices, engine.engine, spec.baud, serve.get("fault_seed", 0))
    set_timer_slack()
    versions = [-1] * len(slots)
    expired = [False] * len(slots)
    next_flags = [0.0]
    late = [0]

    def after(ready: list[int]) -> bool:
        """Publish what the firmware changed; False when the parent says stop."""
        for k, d in slots:
            v = d.command_version
            if v != versions[k]:
                versions[k] = v
                seam.publish_command(k, d.command)
        now = time.monotonic()
        if now >= next_flags[0]:
            next_flags[0] = now + PUBLISH_FLAGS_S
            for k, d in slots:
                e = d.table.get("Bus Watchdog") == -1
                if e != expired[k]:
                    expired[k] = e
                    seam.set_watchdog_expired(k, e)
            seam.set_bus_counts(bus.requests, engine.replies, engine.errors)
        report_late()
        if 0 in ready:
            line = _read_line(0, buf)
            while line is not None:
                msg = json.loads(line) if line.strip() else {"stop": True}
                if msg.get("stop"):
                    return False
                if "fault" in msg:
                    faults.apply(msg["fault"]["n"], msg["fault"])
                elif "fault_end" in msg:
                    faults.end(msg["fault_end"])
                line = _next_line(buf)
        return True

    def report_late() -> None:
        if bus.latency.late:
            for _, lateness in bus.latency.take_late():
                late[0] += 1
                if late[0] <= LATE_EVENTS or late[0] % 100 == 0:
                    _say({"event": late_reply_event(seam.clock(), lateness, late[0])})

    try:
        if lockstep is not None:
            from .vtime.channel import Channel

            host = pipeline.LockstepHost(
                sock, Channel.attach(lockstep["channel"]), bus, seam, slots,
                lambda: (bus.requests, engine.replies, engine.errors), faults,
                lockstep["dt_ns"], stop_fd=0, stopped=stop.is_set, after=report_late,
                watchdog_s=lockstep["watchdog_s"], startup_s=lockstep["startup_s"],
                pace_idle=lockstep["pace_idle"])
            host_box.append(host)
            host.run()
        else:
            bus.serve_forever(stop, idle=IDLE_S, watch=(0,), after=after, rate=rate)
        # last replies still due go out before the port closes
        end = time.monotonic() + 0.05
        while bus.next_deadline() is not None and time.monotonic() < end:
            bus.service(bus_clock())
    finally:
        seam.set_bus_counts(bus.requests, engine.replies, engine.errors)
        try:
            bus.close()
        except OSError as e:
            if e.errno not in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
                raise
            transport.close()                    # the capture's last lines had no room
        seam.close()
    me = resource.getrusage(resource.RUSAGE_SELF)
    _say({"stats": {"requests": bus.requests, "replies": engine.replies,
                    "errors": engine.errors, "cpu_s": round(me.ru_utime + me.ru_stime, 3),
                    "reply_lateness_ms": bus.latency.summary(),
                    "faults": dict(faults.counts)}})
    return 0


# -- the parent's handle --------------------------------------------------------------------
class BusProcess:
    """Starts and stops the bus child (see the module docstring).

    ``BusProcess(robot, transport_url, timing=..., ignore_baud=...)`` returns once the
    port is open (``port``, ``description``) or raises ``TransportError`` with the
    child's message.
    """

    def __init__(self, robot: str | os.PathLike, transport: str = "pty://", *,
                 timing: str = "wire", ignore_baud: bool = False, rt_priority: int = 0,
                 ready_timeout: float = 30.0, extra_args: Sequence[str] = ()):
        argv = [sys.executable, "-m", "firmware_bridge.bus_process", "--robot", str(robot),
                "--transport", transport, "--timing", timing, "--rt-priority", str(rt_priority)]
        if ignore_baud:
            argv.append("--ignore-baud")
        argv += list(extra_args)            # what the run's clock tells the bus
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, bufsize=1)
        self.stats: dict[str, Any] = {}
        #: where faults go instead of the child's stdin (a lockstep clock applies them
        #: at a step boundary of virtual time, the same in every run)
        self.route: Callable[[dict[str, Any]], None] | None = None
        self._out = b""                       # what events() read and did not parse
        self._lines: list[str] = []           # whole lines it left for stop()
        self.pending_events: list[dict[str, Any]] = []   # events found by stop()
        msg = self._message(ready_timeout)
        if msg is None or "error" in msg:
            self.proc.wait(timeout=5)
            why = msg["error"] if msg else f"the bus process exited ({self.proc.returncode})"
            raise TransportError(why)
        self.port: str = msg["port"]
        self.description: str = msg["description"]
        self.baud: int = msg["baud"]
        self.devices: dict[str, str] = msg["devices"]
        self.scheduler: str = msg.get("scheduler", "normal")

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _message(self, timeout: float) -> dict | None:
        r, _, _ = select.select([self.proc.stdout], [], [], timeout)
        if not r:
            self.proc.kill()
            raise TransportError(f"the bus process did not start within {timeout:.0f} s")
        line = self.proc.stdout.readline()
        return json.loads(line) if line.strip() else None

    def serve(self, seam_path: str | os.PathLike, slots: list[int], hub: int | None,
              capture: str | os.PathLike | None, capture_started: float,
              fault_seed: int = 0, options: dict[str, Any] | None = None) -> None:
        """Start serving: seam slot k is the servo ``slots[k]`` (``fault_seed``: the
        random choices of scripted faults, ``bus_faults``; ``options``: the run clock's
        additions to the serve message, e.g. lockstep's, ``Clock.bus_serve_options``)."""
        self.proc.stdin.write(json.dumps({"serve": {
            "seam": str(seam_path), "slots": list(slots), "hub": hub,
            "capture": None if capture is None else str(capture),
            "capture_started": capture_started, "fault_seed": fault_seed,
            **(options or {})}}) + "\n")
        self.proc.stdin.flush()
        msg = self._message(30.0)
        if not msg or not msg.get("serving"):
            why = (msg or {}).get("error") or f"the bus process exited ({self.proc.poll()})"
            raise TransportError(why)

    def events(self) -> list[dict[str, Any]]:
        """The events the child has printed since the last call (never blocks)."""
        fd = self.proc.stdout.fileno()
        try:
            while select.select([fd], [], [], 0)[0]:
                chunk = os.read(fd, 65536)
                if not chunk:
                    break
                self._out += chunk
        except (OSError, ValueError):         # closed: stop() has the rest
            pass
        *lines, rest = self._out.split(b"\n")
        self._out = rest
        self._lines += [line.decode() for line in lines]
        return self._take_events()

    def _take_events(self) -> list[dict[str, Any]]:
        out, keep = [], []
        for line in self._lines:
            msg = json.loads(line) if line.strip().startswith("{") else {}
            (out.append(msg["event"]) if "event" in msg else keep.append(line))
        self._lines = keep
        return out

    def apply_fault(self, n: int, fault: dict[str, Any]) -> None:
        """Start bus fault ``n`` in the child (``bus_faults``); it acts once read."""
        self._tell({"fault": {**fault, "n": n}})

    def end_fault(self, n: int) -> None:
        self._tell({"fault_end": n})

    def _tell(self, msg: dict[str, Any]) -> None:
        if self.route is not None:           # the clock carries it, at its own instant
            self.route(msg)
            return
        try:
            self.proc.stdin.write(json.dumps(msg) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, ValueError):   # the bus is gone: the run sees it die
            pass

    def pin(self, cpus: set[int]) -> None:
        """Keep the bus process on these CPUs (``sched_setaffinity``)."""
        os.sched_setaffinity(self.proc.pid, cpus)

    def alive(self) -> bool:
        return self.proc.poll() is None

    @property
    def returncode(self) -> int | None:
        """The child's exit code once it has exited, else None."""
        return self.proc.poll()

    def stop(self, timeout: float = 5.0) -> dict[str, Any]:
        """Stop serving and return the child's final stats ({} if it had none)."""
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write(json.dumps({"stop": True}) + "\n")
                self.proc.stdin.flush()
            except (BrokenPipeError, ValueError):
                pass
        try:
            out, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        except ValueError:                      # already communicated
            out = ""
        self._lines += (self._out.decode() + (out or "")).splitlines()
        self._out = b""
        self.pending_events += self._take_events()
        for line in self._lines:
            if line.strip().startswith("{"):
                msg = json.loads(line)
                if "stats" in msg:
                    self.stats = msg["stats"]
                elif "error" in msg:
                    self.stats = {"error": msg["error"]}
        self._lines = []
        return self.stats


if __name__ == "__main__":
    sys.exit(child_main())
