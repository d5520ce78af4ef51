"""The instruction engine: parse bytes from the firmware, run them on the devices, and
return the status packets they answer with, in wire order. No I/O and no timing; the
bus loop (``firmware_bridge.bus``) sends the replies after each ``return_delay``.

Addressing follows the e-manual (Protocol 2.0 and Secondary(Shadow) ID):

- a packet for a device's ID is executed and answered per its Status Return Level
  (0: PING only; 1: PING and reads; 2: everything); PING is always answered;
- a packet for a Secondary ID is executed by every device sharing it, EEPROM writes
  refused, and never answered (except by a device whose primary ID it is);
- broadcast 0xFE: PING is answered by every device in ID order; READ is ignored;
  WRITE, REG_WRITE, ACTION, REBOOT, CLEAR, FACTORY_RESET (not with option 0xFF) run
  silently; SYNC/BULK instructions must use it;
- a device whose Baud Rate differs from the line's (``line_baud``) hears only noise and
  stays silent;
- a packet with a bad CRC is dropped by the parser: no reply at all.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

from .devices.base import FACTORY_RESET_ALL, Device
from .protocol import (ALERT_BIT, BROADCAST_ID, ErrorCode, Instruction, Packet, PacketParser,
                       encode_fast_status, encode_status)

READ_LIKE = frozenset((Instruction.READ, Instruction.SYNC_READ, Instruction.BULK_READ,
                       Instruction.FAST_SYNC_READ, Instruction.FAST_BULK_READ))


@dataclass(frozen=True)
class Reply:
    """One status packet a device puts on the wire.

    Attributes:
        device_id: the answering device (for a fast read: the first one).
        data: the encoded status packet (or the whole concatenated fast-read packet).
        return_delay: that device's Return Delay Time in seconds.
        follows_previous: on a real bus this reply starts only after the previous reply
            ends (broadcast ping, sync and bulk reads).
    """

    device_id: int
    data: bytes
    return_delay: float
    follows_previous: bool = False


class BusEngine:
    """Dispatches instruction packets across devices.

    Args:
        devices: the devices on the bus.
        clock: seconds; drives Realtime Tick and Bus Watchdog.

    Attributes:
        on_packet: optional callback(Packet) for each parsed instruction packet.
        parser: the incremental parser (its counters: bad_crc, skipped_bytes).
    """

    def __init__(self, devices: Iterable[Device], clock: Callable[[], float]):
        self._devices = list(devices)
        self.clock = clock
        self.parser = PacketParser(accept_status=False)
        self.on_packet: Callable[[Packet], None] | None = None
        self.packets = 0
        self._routes: dict[int | None, tuple] = {}
        self._route_key = b""
        self._silent: frozenset = frozenset()     # faults: devices that hear nothing
        self._bauds: dict[Device, int] = {}       # faults: devices stuck at another baud
        self._line_baud = 0                       # the line's baud when the caller has none

    def set_faults(self, silent=(), bauds=None, line_baud: int = 0) -> None:
        """Faults (``bus_faults``): ``silent`` devices hear nothing (dead, unplugged);
        ``bauds`` maps a device to the only baud it hears, compared with the line's
        (``line_baud`` when ``feed`` is given none)."""
        self._silent = frozenset(silent)
        self._bauds = dict(bauds or {})
        self._line_baud = line_baud
        self._routes.clear()

    @property
    def devices(self) -> dict[int, Device]:
        """Devices by their current ID (IDs can change at run time)."""
        return {d.id: d for d in self._devices}

    def feed(self, data: bytes, line_baud: int | None = None) -> list[Reply]:
        """Parse ``data`` (incrementally), execute complete packets, return the replies."""
        packets = self.parser.feed(data)
        if not packets:
            return []
        self.tick()
        replies: list[Reply] = []
        for p in packets:
            if self.on_packet is not None:
                self.on_packet(p)
            replies += self.execute(p, line_baud)
        return replies

    def tick(self) -> None:
        """Housekeeping: expire Bus Watchdogs."""
        now = self.clock()
        for d in self._devices:
            d.tick(now)

    def execute(self, p: Packet, line_baud: int | None = None) -> list[Reply]:
        """Run one instruction packet; returns the replies in wire order."""
        self.packets += 1
        now = self.clock()
        hearing, by_id, by_secondary = self._route(line_baud)
        if p.id == BROADCAST_ID:
            for d in hearing:
                d.note_packet(now)
            return self._broadcast(p, hearing, by_id)
        primary = by_id.get(p.id, [])
        shadow = [d for d in by_secondary.get(p.id, ()) if d.id != p.id]
        for d in primary + shadow:
            d.note_packet(now)
        for d in shadow:
            self._run(d, p, via_secondary=True)
        return [r for d in primary for r in self._unicast(d, p)]

    def _route(self, line_baud: int | None):
        """(hearing devices, by ID, by Secondary ID) for this line speed, cached until an
        ID, Baud Rate or Secondary ID register changes."""
        key = b"".join([d.table.mem[7:13] for d in self._devices])
        if key != self._route_key:
            self._routes.clear()
            self._route_key = key
        route = self._routes.get(line_baud)
        if route is None:
            hearing = [d for d in self._devices if line_baud is None or d.baud == line_baud]
            if self._silent or self._bauds:
                line = line_baud if line_baud is not None else self._line_baud
                hearing = [d for d in self._devices if d not in self._silent and (
                    self._bauds[d] == line if d in self._bauds else d in hearing)]
            by_secondary: dict[int, list[Device]] = {}
            for d in hearing:
                if d.secondary_id is not None:
                    by_secondary.setdefault(d.secondary_id, []).append(d)
            route = self._routes[line_baud] = (hearing, _by_id(hearing), by_secondary)
        return route

    # -- unicast --------------------------------------------------------------------------
    def _unicast(self, d: Device, p: Packet) -> list[Reply]:
        inst = p.instruction
        reply_id, delay, level = d.id, d.return_delay, d.status_return_level
        if inst == Instruction.PING:
            return [self._status(d, reply_id, delay, 0, d.ping_params())]
        err, params = self._run(d, p, via_secondary=False)
        if level == 0 or (level == 1 and inst not in READ_LIKE):
            return []
        return [self._status(d, reply_id, delay, err, params)]

    def _run(self, d: Device, p: Packet, via_secondary: bool) -> tuple[int, bytes]:
        """Execute a unicast instruction on ``d``: (error number, status params)."""
        inst, prm = p.instruction, p.params
        if inst == Instruction.PING:
            return 0, b""
        if inst == Instruction.READ:
            if len(prm) != 4:
                return ErrorCode.DATA_LENGTH, b""
            return d.read(_u16(prm, 0), _u16(prm, 2))
        if inst in (Instruction.WRITE, Instruction.REG_WRITE):
            if len(prm) < 3:
                return ErrorCode.DATA_LENGTH, b""
            fn = d.write if inst == Instruction.WRITE else d.reg_write
            return fn(_u16(prm, 0), prm[2:], via_secondary=via_secondary), b""
        if inst == Instruction.ACTION:
            return (d.action() if not prm else ErrorCode.DATA_LENGTH), b""
        if inst == Instruction.FACTORY_RESET:
            if len(prm) != 1:
                return ErrorCode.DATA_LENGTH, b""
            return d.factory_reset(prm[0]), b""
        if inst == Instruction.REBOOT:
            if prm:
                return ErrorCode.DATA_LENGTH, b""
            d.reboot()
            return 0, b""
        if inst == Instruction.CLEAR:
            return d.clear(prm), b""
        # unknown, or a sync/bulk instruction not sent to the broadcast ID
        return ErrorCode.INSTRUCTION, b""

    def _status(self, d: Device, reply_id: int, delay: float, err: int, params: bytes,
                follows: bool = False) -> Reply:
        if d.hardware_error():
            err |= ALERT_BIT
        return Reply(reply_id, encode_status(reply_id, err, params), delay, follows)

    # -- broadcast ------------------------------------------------------------------------
    def _broadcast(self, p: Packet, hearing: list[Device], by_id: dict[int, list[Device]]) -> list[Reply]:
        inst, prm = p.instruction, p.params
        if inst == Instruction.PING:
            out = []
            for d in sorted(hearing, key=lambda d: d.id):
                out.append(self._status(d, d.id, d.return_delay, 0, d.ping_params(), follows=bool(out)))
            return out
        if inst in (Instruction.SYNC_READ, Instruction.FAST_SYNC_READ):
            if len(prm) < 5:
                return []
            address, length = _u16(prm, 0), _u16(prm, 2)
            return self._reads(by_id, [(i, address, length) for i in _unique(prm[4:])],
                               fast=inst == Instruction.FAST_SYNC_READ)
        if inst in (Instruction.BULK_READ, Instruction.FAST_BULK_READ):
            if len(prm) < 5 or len(prm) % 5:
                return []
            reqs, seen = [], set()
            for k in range(0, len(prm), 5):
                if prm[k] not in seen:
                    seen.add(prm[k])
                    reqs.append((prm[k], _u16(prm, k + 1), _u16(prm, k + 3)))
            return self._reads(by_id, reqs, fast=inst == Instruction.FAST_BULK_READ)
        if inst == Instruction.SYNC_WRITE:
            if len(prm) < 5:
                return []
            address, length = _u16(prm, 0), _u16(prm, 2)
            body = prm[4:]
            if length == 0 or len(body) % (length + 1):
                return []
            for k in range(0, len(body), length + 1):
                for d in by_id.get(body[k], ()):
                    d.write(address, body[k + 1:k + 1 + length])
            return []
        if inst == Instruction.BULK_WRITE:
            writes, k = [], 0
            while k + 5 <= len(prm):
                dev_id, address, length = prm[k], _u16(prm, k + 1), _u16(prm, k + 3)
                if length == 0 or k + 5 + length > len(prm):
                    return []
                writes.append((dev_id, address, prm[k + 5:k + 5 + length]))
                k += 5 + length
            if k != len(prm):
                return []
            done = set()
            for dev_id, address, data in writes:
                if dev_id in done:
                    continue
                done.add(dev_id)
                for d in by_id.get(dev_id, ()):
                    d.write(address, data)
            return []
        if inst == Instruction.READ:
            return []
        if inst == Instruction.FACTORY_RESET and prm[:1] == bytes((FACTORY_RESET_ALL,)):
            return []
        if inst in (Instruction.WRITE, Instruction.REG_WRITE, Instruction.ACTION,
                    Instruction.FACTORY_RESET, Instruction.REBOOT, Instruction.CLEAR):
            for d in hearing:
                self._run(d, p, via_secondary=False)
        return []

    def _reads(self, by_id: dict[int, list[Device]], reqs: list[tuple[int, int, int]],
               fast: bool) -> list[Reply]:
        if not fast:
            # one status packet per device: _status inlined (this loop runs per device
            # of every sync read, the hot path of a run)
            out: list[Reply] = []
            follows = False
            for dev_id, address, length in reqs:
                for d in by_id.get(dev_id, ()):
                    if d.status_return_level == 0:
                        continue
                    err, data = d.read(address, length)
                    if d.hardware_error():
                        err |= ALERT_BIT
                    reply_id = d.id
                    out.append(Reply(reply_id, encode_status(reply_id, err, data),
                                     d.return_delay, follows))
                    follows = True
            return out
        # One status packet for all: each device adds ERR ID DATA CRC (a device whose read
        # fails sends its error and no data). A device that is absent or silent leaves a
        # hole the size it was asked for, so the client sees a corrupt packet, as it
        # would on a real bus.
        segments, first, total = [], None, 0
        for dev_id, address, length in reqs:
            devs = by_id.get(dev_id)
            d = devs[0] if devs else None        # the first device of that ID, if it answers
            if d is None or not d.status_return_level or not d.spec.fast_read:
                total += length + 4
                continue
            err, data = d.read(address, length)
            if d.hardware_error():
                err |= ALERT_BIT
            segments.append((err, d.id, data))
            total += len(data) + 4
            first = first or d
        if first is None:
            return []
        total = min(total, 0xFFFF - 1)
        return [Reply(first.id, encode_fast_status(segments, expected_bytes=total), first.return_delay)]


def _u16(b: bytes, i: int) -> int:
    return b[i] | (b[i + 1] << 8)


def _unique(ids: bytes) -> list[int]:
    seen, out = set(), []
    for i in ids:
        if i not in seen:
            seen.add(i)
            out.append(i)
    return out


def _by_id(devices: list[Device]) -> dict[int, list[Device]]:
    out: dict[int, list[Device]] = {}
    for d in devices:
        out.setdefault(d.id, []).append(d)
    return out
