"""The state of a servo bus rebuilt from its traffic alone: what a tap on a real bus knows.

``BusMonitor.feed(time, direction, data)`` takes captured chunks (``capture.BusEvent``
fields). From them it keeps, per device ID:

- what the firmware wrote: a shadow of every device in the bus spec (``build_devices``)
  executes the host's instruction packets, so WRITE, REG WRITE + ACTION, SYNC and BULK
  WRITE, and Indirect Address writes land exactly as on the device (``written``);
- what the devices reported: the data of each read reply is laid over a byte image of
  that device's control table at the physical addresses it came from, Indirect Data
  resolved through the Indirect Addresses the firmware wrote, plain, sync, bulk and fast
  reads alike (``reported``, with the time it was last reported).

It also finds what a lab wants to hear about, through ``emit(kind, **fields)``:

- ``timeout``: a device the shadow says must answer (Status Return Level, broadcast
  rules) sent nothing before the next request;
- ``crc_error``: a packet dropped for a bad CRC, in either direction;
- ``hardware_error``: a status packet's alert bit (the device's Hardware Error Status
  is non-zero), once when it appears on an ID and ``hardware_error_cleared`` when it goes;
- ``status_error``: a status packet with an error code (instruction, range, access...).

Each kind is reported one by one ``EVENTS_EACH`` times, then every 100th (``count``
says how many so far); ``counts`` has them all. ``seen`` holds every ID that answered.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable

from .capture import Direction
from .decode import fast_segments, read_requests
from .devices import ContactHubDevice, build_devices
from .engine import BusEngine
from .protocol import ALERT_BIT, BROADCAST_ID, ErrorCode, Instruction, Packet, PacketParser

EVENTS_EACH = 20
FAST_READS = (Instruction.FAST_SYNC_READ, Instruction.FAST_BULK_READ)


class _Pending:
    """A request and the IDs that must still answer it."""

    def __init__(self, time: float, packet: Packet, expected: list[int]):
        self.time, self.packet = time, packet
        self.expected = expected
        self.answered: set[int] = set()


class BusMonitor:
    """See the module docstring.

    Args:
        spec: the bus spec the traffic is for (``bus_spec.BusSpec``); devices outside it
            are still seen answering, but nothing is expected of them.
        emit: ``emit(kind, **fields)`` for the events above (fields carry ``t``, the
            chunk's time, s).
    """

    def __init__(self, spec, emit: Callable[..., None] = lambda kind, **f: None):
        self._now = 0.0
        if getattr(spec, "state_file", None) is not None:
            spec = replace(spec, state_file=None)    # the shadow must not touch EEPROM files
        self.devices = {d.id: d for d in build_devices(spec, clock=lambda: self._now)}
        self.engine = BusEngine(list(self.devices.values()), lambda: self._now)
        self.parsers = {d: PacketParser(accept_status=True) for d in Direction}
        self._bad_crc = {d: 0 for d in Direction}
        self.emit_raw = emit
        self.images: dict[int, bytearray] = {}
        self.known: dict[int, bytearray] = {}      # 1 where the image holds a reported byte
        self.reported_at: dict[int, float] = {}
        self.seen: set[int] = set()
        self.models: dict[int, int] = {}            # ID -> model number, from pings
        self.counts: dict[str, int] = {}
        self.packets = {d: 0 for d in Direction}
        self._alert: dict[int, bool] = {}
        self._written_ids: set[int] = set()         # IDs the firmware wrote to
        self._pending: _Pending | None = None
        #: optional ``on_packet(time, direction, packet)`` for every valid packet (live decode)
        self.on_packet: Callable[[float, Direction, Packet], None] | None = None

    # -- input ----------------------------------------------------------------------
    def feed(self, time: float, direction: Direction, data: bytes) -> None:
        self._now = time
        parser = self.parsers[direction]
        packets = parser.feed(data)
        if parser.bad_crc != self._bad_crc[direction]:
            n = parser.bad_crc - self._bad_crc[direction]
            self._bad_crc[direction] = parser.bad_crc
            for _ in range(n):
                self._emit("crc_error", t=time, direction=direction.value)
        for p in packets:
            self.packets[direction] += 1
            if self.on_packet is not None:
                self.on_packet(time, direction, p)
            if direction is Direction.HOST:
                self._request(time, p)
            else:
                self._status(time, p)

    def finish(self) -> None:
        """The traffic has ended: a request still unanswered timed out."""
        self._close_pending()

    # -- queries ----------------------------------------------------------------------
    def written(self, dev_id: int, name: str) -> int | None:
        """The register ``name`` of device ``dev_id`` as the firmware's writes left it
        (the device's default where it never wrote it); None for an unknown ID/item."""
        d = self.devices.get(dev_id)
        if d is None or not d.spec.has(name):
            return None
        return d.table.get(name)

    def reported(self, dev_id: int, name: str) -> int | None:
        """The register ``name`` as device ``dev_id`` last reported it; None if it never did."""
        d = self.devices.get(dev_id)
        img = self.images.get(dev_id)
        if d is None or img is None or not d.spec.has(name):
            return None
        it = d.spec.item(name)
        if not all(self.known[dev_id][it.address:it.address + it.size]):
            return None
        return it.decode(bytes(img[it.address:it.address + it.size]))

    def to_si(self, dev_id: int, name: str, raw: int) -> float:
        return self.devices[dev_id].spec.to_si(name, raw)

    def has(self, dev_id: int, name: str) -> bool:
        d = self.devices.get(dev_id)
        return d is not None and d.spec.has(name)

    def torque_ids(self) -> dict[int, list[int]]:
        """Torque Enable address -> the IDs seen (answering or written to) that have one."""
        out: dict[int, list[int]] = {}
        for i in sorted(self.seen | self._written_ids):
            d = self.devices.get(i)
            if d is None:
                if i not in self.seen:
                    continue
                addr = 64             # an ID outside the spec: the X series' address
            elif isinstance(d, ContactHubDevice) or not d.spec.has("Torque Enable"):
                continue
            else:
                addr = d.spec.item("Torque Enable").address
            out.setdefault(addr, []).append(i)
        return out

    # -- internals ----------------------------------------------------------------------
    def _emit(self, kind: str, **fields: Any) -> None:
        n = self.counts[kind] = self.counts.get(kind, 0) + 1
        if n <= EVENTS_EACH or n % 100 == 0:
            self.emit_raw(kind, count=n, **fields)

    def _request(self, time: float, p: Packet) -> None:
        self._close_pending()
        self.engine.tick()
        replies = self.engine.execute(p)
        if p.instruction in (Instruction.WRITE, Instruction.REG_WRITE) and p.id != BROADCAST_ID:
            self._written_ids.add(p.id)
        elif p.instruction in (Instruction.SYNC_WRITE, Instruction.BULK_WRITE):
            self._written_ids.update(_write_targets(p))
        if p.instruction in FAST_READS:
            expected = [i for i, _, _ in read_requests(p) if i in self.devices] if replies else []
        else:
            expected = [r.device_id for r in replies]
        self._pending = _Pending(time, p, expected)

    def _close_pending(self) -> None:
        pend, self._pending = self._pending, None
        if pend is None:
            return
        for i in pend.expected:
            if i not in pend.answered:
                self._emit("timeout", t=round(pend.time, 6), id=i,
                           instruction=_name(pend.packet.instruction))

    def _status(self, time: float, s: Packet) -> None:
        if s.instruction != Instruction.STATUS:
            return
        pend = self._pending
        request = pend.packet if pend is not None else None
        if s.id == BROADCAST_ID and request is not None and request.instruction in FAST_READS:
            for dev, err, addr, data in fast_segments(s, request):
                self._answer(time, dev, err, addr, data, pend)
            return
        addr = None
        data = bytes(s.params)
        if request is not None:
            if request.instruction == Instruction.PING and len(data) >= 2:
                self.models[s.id] = data[0] | data[1] << 8
            for dev, a, _n in read_requests(request):
                if dev == s.id:
                    addr = a
                    break
        self._answer(time, s.id, s.error or 0, addr, data if addr is not None else b"", pend)

    def _answer(self, time: float, dev: int, error: int, addr: int | None, data: bytes,
                pend: _Pending | None) -> None:
        if dev == BROADCAST_ID:          # a fast read's reply with no request to split it
            return
        self.seen.add(dev)
        if pend is not None:
            pend.answered.add(dev)
        alert = bool(error & ALERT_BIT)
        if alert != self._alert.get(dev, False):
            self._alert[dev] = alert
            self._emit("hardware_error" if alert else "hardware_error_cleared", t=round(time, 6),
                       id=dev)
        code = error & ~ALERT_BIT
        if code:
            try:
                what = ErrorCode(code).name
            except ValueError:
                what = f"0x{code:02X}"
            self._emit("status_error", t=round(time, 6), id=dev, error=what)
        d = self.devices.get(dev)
        if d is None or addr is None or not data or code:
            return
        img = self.images.get(dev)
        if img is None:
            img = self.images[dev] = bytearray(d.spec.size)
            self.known[dev] = bytearray(d.spec.size)
        known = self.known[dev]
        for k, phys in enumerate(d.table.physical(addr, len(data))):
            if 0 <= phys < len(img):
                img[phys] = data[k]
                known[phys] = 1
        self.reported_at[dev] = time


def _write_targets(p: Packet) -> list[int]:
    b = p.params
    try:
        if p.instruction == Instruction.SYNC_WRITE:
            n = b[2] | b[3] << 8
            return [b[i] for i in range(4, len(b) - n + 1, n + 1)]
        out, i = [], 0
        while i + 5 <= len(b):
            out.append(b[i])
            i += 5 + (b[i + 3] | b[i + 4] << 8)
        return out
    except IndexError:
        return []


def _name(code: int) -> str:
    try:
        return Instruction(code).name
    except ValueError:
        return f"0x{code:02X}"
