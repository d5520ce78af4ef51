"""The pipelined lockstep: the world steps on one CPU while the firmware and the bus run
the same interval of virtual time on another (docs/clocks.md, "Pipelined").

The step from W to W + dt needs only the commands taken at W, and the firmware's instants
in [W, W + dt) read only the state at W. So at each step boundary the two sides swap one
message each way over a Unix socket (``SOCK_SEQPACKET``: whole messages, and EOF when
the other side dies), and then work at the same time:

- the world sends ``to_host``: step k, the seam's snapshot at W = k dt (sim time, the
  servos' states, the contacts), the MAVLink datagrams it sent at W, and the run's
  controls (faults, the firmware's pid, SIGTERM, release);
- the host (``LockstepHost``, in the bus process) sends ``to_world``: the end of the
  interval before W, the virtual time and instants, the firmware's state (running,
  exited, hung), the bus counters, the Bus Watchdog flags and the commands that changed.

Then the world steps from W with the commands of the interval before W, while the host
runs the interval [W, W + dt) against the snapshot: commands are taken one step (2 ms)
later than by a world and a host taking turns, the same in every run. Both sides keep
their own seam (``firmware_bridge.shared_io``), which only they touch: nothing is read
while the other side writes it.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import select
import signal
import socket
import struct
import time
from typing import Any, Callable, Sequence

from ..shared_io import COMMAND_FIELDS, SharedSeam, pack_command
from .channel import Channel
from .lockstep import FirmwareHung, Lockstep

RUNNING, EXITED, HUNG = 0, 1, 2          # the firmware, in ``to_world``
DISK_FULL = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)

_HOST_HEAD = struct.Struct("<qqI")       # step, datagrams sent, bytes of controls
_WORLD_HEAD = struct.Struct("<qqqBqqqHI")  # step, now, instants, firmware, 3 counters,
#                                            commands, bytes of notes
_ROW = struct.Struct(f"<H{len(COMMAND_FIELDS)}d")   # slot, the command's values


def to_host(k: int, snapshot: bytes, datagrams: int, controls: Sequence[dict]) -> bytes:
    """The world's message before step ``k``."""
    tail = json.dumps(list(controls)).encode() if controls else b""
    return _HOST_HEAD.pack(k, datagrams, len(tail)) + snapshot + tail


def from_world(data: bytes, snapshot_size: int) -> tuple[int, bytes, int, list[dict]]:
    """``to_host``'s fields: step, snapshot, datagrams, controls."""
    k, datagrams, n = _HOST_HEAD.unpack_from(data)
    o = _HOST_HEAD.size
    snap = data[o:o + snapshot_size]
    controls = json.loads(data[o + snapshot_size:]) if n else []
    return k, snap, datagrams, controls


def to_world(k: int, now: int, instants: int, firmware: int, counts: tuple[int, int, int],
             flags: bytes, commands: Sequence[tuple[int, tuple]], notes: dict | None) -> bytes:
    """The host's message at the end of interval ``k``."""
    tail = json.dumps(notes).encode() if notes else b""
    rows = b"".join(_ROW.pack(slot, *values) for slot, values in commands)
    return (_WORLD_HEAD.pack(k, now, instants, firmware, *counts, len(commands), len(tail))
            + flags + rows + tail)


class Interval:
    """``to_world``, read: ``k``, ``now`` (virtual ns), ``instants``, ``firmware``
    (RUNNING, EXITED, HUNG), ``counts`` (requests, replies, errors), ``flags`` (a
    watchdog-expired byte a slot), ``commands`` ((slot, values) that changed), ``notes``."""

    __slots__ = ("k", "now", "instants", "firmware", "counts", "flags", "commands", "notes")

    def __init__(self, data: bytes, slots: int):
        k, now, inst, fw, req, rep, err, nc, nt = _WORLD_HEAD.unpack_from(data)
        self.k, self.now, self.instants, self.firmware = k, now, inst, fw
        self.counts = (req, rep, err)
        o = _WORLD_HEAD.size
        self.flags = data[o:o + slots]
        o += slots
        self.commands = []
        for _ in range(nc):
            row = _ROW.unpack_from(data, o)
            self.commands.append((row[0], row[1:]))
            o += _ROW.size
        self.notes = json.loads(data[o:]) if nt else {}


def listener() -> tuple[socket.socket, str]:
    """The world's listening socket and its name (abstract: no file to leave behind)."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    name = f"\0merbench-lockstep-{os.getpid()}-{os.urandom(6).hex()}"
    s.bind(name)
    s.listen(1)
    return s, name[1:]


def connect(name: str) -> socket.socket:
    """The host's end of the world's socket ``name``."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    s.connect("\0" + name)
    return s


MAX_MESSAGE = 1 << 16


def receive(sock: socket.socket) -> bytes | None:
    """One whole message; None when the other side has gone."""
    try:
        data = sock.recv(MAX_MESSAGE)
    except (ConnectionResetError, OSError):
        return None
    return data or None


def _sigterm_group(pid: int) -> Callable[[], None]:
    def send() -> None:
        try:
            os.killpg(pid, signal.SIGTERM)      # as FirmwareProcess.terminate
        except ProcessLookupError:
            pass
    return send


class LockstepHost:
    """The host half of a pipelined lockstep run, in the bus process: the firmware
    (under ``channel``) and ``bus`` in virtual time, one interval a world step.

    Args:
        sock: the connected socket to the world.
        channel: the world's lockstep block (``Channel.attach``).
        bus: the ``firmware_bridge.bus.Bus`` (its reply timing on ``time()``).
        seam: this side's seam: the devices read the world's snapshots from it.
        slots: (slot, servo device) in seam order.
        counts: () -> (requests, replies, errors).
        faults: the bus's ``BusFaults``.
        dt_ns: the world's step, virtual ns.
        stop_fd: readable when the parent says stop (the bus process's stdin).
        stopped: true once the process was asked to stop (SIGTERM).
        after: called after each interval (late-reply events).
        watchdog_s, startup_s, pace_idle: as ``Lockstep``.
    """

    def __init__(self, sock: socket.socket, channel: Channel, bus, seam: SharedSeam,
                 slots: Sequence[tuple[int, Any]], counts: Callable[[], tuple[int, int, int]],
                 faults: Any, dt_ns: int, *, stop_fd: int = 0,
                 stopped: Callable[[], bool] = lambda: False,
                 after: Callable[[], None] = lambda: None, **lockstep: Any):
        self.sock, self.ch, self.seam, self.slots = sock, channel, seam, list(slots)
        self.counts, self.faults, self.dt_ns = counts, faults, int(dt_ns)
        self.stop_fd, self.stopped, self.after = stop_fd, stopped, after
        self.ls = Lockstep(channel, bus, **lockstep)
        self.bus = bus
        self.released = False
        self._firmware = RUNNING
        self._versions = [-1] * len(self.slots)
        # each servo's Bus Watchdog register, compared in place at every step with -1
        # (expired): (memory, start, end, the bytes of -1)
        self._watchdogs = []
        for _, d in self.slots:
            it = d.table.spec.item("Bus Watchdog")
            minus_one = b"\xff" * (it.end - it.address) if it.signed else None
            self._watchdogs.append((d.table.mem, it.address, it.end, minus_one))

    def time(self) -> float:
        """Virtual time, s."""
        return self.ls.time()

    def _control(self, c: dict) -> None:
        if "fault" in c:
            self.faults.apply(c["fault"]["n"], c["fault"])
        elif "fault_end" in c:
            self.faults.end(c["fault_end"])
        elif "pids" in c:
            self.ls.pids = list(c["pids"])
        elif "terminate" in c:
            # at this instant, every thread blocked (Lockstep.signal)
            if self.released or self.ls.exited:
                _sigterm_group(c["terminate"])()
            else:
                self.ls.signal(c["terminate"], _sigterm_group(c["terminate"]))
        elif c.get("release"):
            self.released = True

    def _message(self, k: int, notes: dict | None) -> bytes:
        cmds = []
        for i, (slot, d) in enumerate(self.slots):
            v = d.command_version
            if v != self._versions[i]:
                self._versions[i] = v
                cmds.append((slot, pack_command(d.command)))
        flags = bytes(mem[a:e] == minus_one for mem, a, e, minus_one in self._watchdogs)
        return to_world(k, self.ls.now, self.ls.events, self._firmware, self.counts(), flags,
                        cmds, notes)

    def _drop_capture(self) -> None:
        cap, self.bus.capture = self.bus.capture, None
        for close in (getattr(cap, "close", None), getattr(getattr(cap, "_file", None), "close", None)):
            if close is not None:
                with contextlib.suppress(OSError):
                    close()

    def _next(self) -> bytes | None:
        """The world's next message; None when it has gone or the parent says stop."""
        fds = [self.sock.fileno(), self.stop_fd]
        while True:
            ready = select.select(fds, [], [], 0.5)[0]
            if self.stop_fd in ready or (not ready and self.stopped()):
                return None
            if ready:
                return receive(self.sock)

    def run(self) -> None:
        """Serve step after step until the world goes or the parent says stop."""
        size = self.seam.snapshot_size()
        reply = self._message(-1, None)
        ls = self.ls
        while True:
            try:
                self.sock.send(reply)
            except OSError:
                return
            data = self._next()
            if data is None:
                return
            k, snap, datagrams, controls = from_world(data, size)
            self.seam.load_snapshot(snap)
            if datagrams:
                self.ch.add_datagrams(datagrams)
            for c in controls:
                self._control(c)
            target = (k + 1) * self.dt_ns
            notes = None
            if self.released:
                # the firmware is back on real time: only the bus, at the world's pace
                ls.now = target
                self.bus.service(target / 1e9)
                time.sleep(self.dt_ns / 1e9)
            else:
                try:
                    ls.run_until(target)
                except FirmwareHung as e:
                    self._firmware, self.released = HUNG, True
                    notes = {"hung": str(e)}
                    self.ch.off()
                except OSError as e:
                    if e.errno not in DISK_FULL:
                        raise
                    # the capture could not grow: the world ends the run (disk full)
                    notes = {"disk_full": [e.errno, e.strerror, e.filename]}
                    self._drop_capture()
            if ls.exited and self._firmware == RUNNING:
                self._firmware = EXITED
            self.after()
            reply = self._message(k, notes)
