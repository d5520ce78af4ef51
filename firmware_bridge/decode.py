"""Readable decode of bus captures: one transaction a line.

A transaction is one instruction packet from the host and the status packets that
answer it (everything the devices send until the host's next packet). Each line gives
the time since the capture started, the instruction, the IDs, the control-table items
with their values (names from the devices' control tables when the capture header
lists the devices' models), the errors, and the reply latency (from the time the
request was read to the time its last reply was written, as the bus saw them)::

    0.001234  READ          id 1  Present Position=2048  -> ok  (0.31 ms)

Bytes that form no valid packet are reported as such, so garbage on the line is seen.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator

from .capture import BusEvent, CaptureReader, Direction
from .errors import SpecError
from .protocol import ALERT_BIT, BROADCAST_ID, ErrorCode, Instruction, PacketParser

# (address, size, name, signed) of one control-table item
Item = tuple[int, int, str, bool]
ItemLookup = Callable[[int], "list[Item] | None"]


def packet_events(events: Iterable[BusEvent]) -> Iterator[BusEvent]:
    """Re-frame raw captured chunks into one event per valid packet.

    Each direction has its own incremental parser, so packets split across chunks are
    found; an event's time is that of the chunk that completed its packet.
    """
    parsers = {d: PacketParser(accept_status=True) for d in Direction}
    for event in events:
        for packet in parsers[event.direction].feed(event.data):
            yield BusEvent(event.time, event.direction, packet.raw, packet)


@dataclass
class Transaction:
    """One request and its replies (``BusEvent``s carrying packets)."""

    request: BusEvent | None                 # None: status packets with no request seen
    replies: list[BusEvent] = field(default_factory=list)

    @property
    def time(self) -> float:
        return (self.request or self.replies[0]).time

    @property
    def latency(self) -> float | None:
        """Seconds from the request to its last reply, or None without both."""
        if self.request is None or not self.replies:
            return None
        return self.replies[-1].time - self.request.time


def transactions(events: Iterable[BusEvent]) -> Iterator[Transaction]:
    """Group packet events (``packet_events``) into transactions."""
    current: Transaction | None = None
    for event in events:
        if event.direction is Direction.HOST:
            if current is not None:
                yield current
            current = Transaction(event)
        else:
            if current is None:
                current = Transaction(None)
            current.replies.append(event)
    if current is not None:
        yield current


# -- formatting ---------------------------------------------------------------------
def _u16(b: bytes, i: int) -> int:
    return b[i] | b[i + 1] << 8


def _name(code: int) -> str:
    try:
        return Instruction(code).name
    except ValueError:
        return f"INST_0x{code:02X}"


def _error_text(error: int) -> str:
    code = error & ~ALERT_BIT
    try:
        text = "ok" if code == 0 else ErrorCode(code).name
    except ValueError:
        text = f"ERROR_0x{code:02X}"
    return text + ("+ALERT" if error & ALERT_BIT else "")


def format_values(address: int, data: bytes, items: list[Item] | None) -> str:
    """``Name=value`` for each whole item in ``data`` at ``address``; raw hex otherwise."""
    if not data:
        return ""
    if not items:
        return f"@{address}={data.hex(' ')}"
    parts = []
    pos = address
    end = address + len(data)
    by_address = {a: (a, s, n, sg) for a, s, n, sg in items}
    while pos < end:
        item = by_address.get(pos)
        if item is not None and pos + item[1] <= end:
            _, size, name, signed = item
            value = int.from_bytes(data[pos - address:pos - address + size], "little",
                                   signed=signed)
            parts.append(f"{name}={value}")
            pos += size
            continue
        nxt = min([a for a in by_address if pos < a < end] + [end])
        parts.append(f"@{pos}={data[pos - address:nxt - address].hex(' ')}")
        pos = nxt
    return " ".join(parts)


def format_range(address: int, length: int, items: list[Item] | None) -> str:
    """The item names a read of ``length`` bytes at ``address`` covers."""
    names = [n for a, s, n, _ in (items or []) if address <= a and a + s <= address + length]
    span = f"@{address}[{length}]"
    return f"{span} {'+'.join(names)}" if names else span


class Decoder:
    """Formats transactions, one line each.

    Args:
        items_for_id: the control-table items of the device at an ID, or None if
            unknown (then addresses and raw bytes are printed).
        started: the capture's start on the event clock, s (times print relative to it).
    """

    def __init__(self, items_for_id: ItemLookup = lambda _id: None, started: float = 0.0):
        self.items = items_for_id
        self.started = started

    def line(self, tx: Transaction) -> str:
        t = f"{tx.time - self.started:10.6f}"
        if tx.request is None:
            return f"{t}  (status without a request) " + self._replies(tx, None)
        p = tx.request.packet
        head = f"{t}  {_name(p.instruction):<14} {self._id(p.id)}"
        body = self._request_body(p)
        line = f"{head}  {body}".rstrip() + "  " + self._replies(tx, p)
        if tx.latency is not None:
            line += f"  ({tx.latency * 1e3:.2f} ms)"
        return line

    @staticmethod
    def _id(i: int) -> str:
        return "id ALL" if i == BROADCAST_ID else f"id {i}"

    def _request_body(self, p) -> str:
        inst, b = p.instruction, p.params
        try:
            if inst == Instruction.READ:
                return format_range(_u16(b, 0), _u16(b, 2), self.items(p.id))
            if inst in (Instruction.WRITE, Instruction.REG_WRITE):
                return format_values(_u16(b, 0), b[2:], self.items(p.id))
            if inst in (Instruction.SYNC_READ, Instruction.FAST_SYNC_READ):
                addr, n = _u16(b, 0), _u16(b, 2)
                ids = list(b[4:])
                first = ids[0] if ids else None
                return (f"ids {','.join(map(str, ids))}  "
                        + format_range(addr, n, self.items(first) if first is not None else None))
            if inst == Instruction.SYNC_WRITE:
                addr, n = _u16(b, 0), _u16(b, 2)
                out = []
                for i in range(4, len(b) - n + 1, n + 1):
                    out.append(f"{b[i]}: " + format_values(addr, b[i + 1:i + 1 + n], self.items(b[i])))
                return "; ".join(out)
            if inst in (Instruction.BULK_READ, Instruction.FAST_BULK_READ):
                out = []
                for i in range(0, len(b) - 4, 5):
                    out.append(f"{b[i]}: " + format_range(_u16(b, i + 1), _u16(b, i + 3), self.items(b[i])))
                return "; ".join(out)
            if inst == Instruction.BULK_WRITE:
                out = []
                i = 0
                while i + 5 <= len(b):
                    dev, addr, n = b[i], _u16(b, i + 1), _u16(b, i + 3)
                    out.append(f"{dev}: " + format_values(addr, b[i + 5:i + 5 + n], self.items(dev)))
                    i += 5 + n
                return "; ".join(out)
            if inst == Instruction.FACTORY_RESET and b:
                return f"option 0x{b[0]:02X}"
        except IndexError:
            return f"(malformed params {b.hex(' ')})"
        return b.hex(" ")

    def _replies(self, tx: Transaction, request) -> str:
        if not tx.replies:
            return "-> (no reply)"
        out = []
        for r in tx.replies:
            s = r.packet
            if s.instruction != Instruction.STATUS:
                out.append(f"{s.id}: unexpected {_name(s.instruction)}")
            elif s.id == BROADCAST_ID and request is not None and request.instruction in (
                    Instruction.FAST_SYNC_READ, Instruction.FAST_BULK_READ):
                out.extend(self._fast_segments(s, request))
            else:
                out.append(self._status(s, request))
        return "-> " + "; ".join(out)

    def _status(self, s, request) -> str:
        text = f"{s.id}: {_error_text(s.error or 0)}"
        data = s.params
        if not data or request is None:
            return text
        addr = self._read_address(request, s.id)
        if request.instruction == Instruction.PING and len(data) >= 3:
            return f"{text} model {_u16(data, 0)} fw {data[2]}"
        if addr is not None:
            return f"{text} " + format_values(addr, data, self.items(s.id))
        return f"{text} {data.hex(' ')}"

    @staticmethod
    def _read_address(request, dev: int) -> int | None:
        b = request.params
        try:
            if request.instruction == Instruction.READ:
                return _u16(b, 0)
            if request.instruction in (Instruction.SYNC_READ, Instruction.FAST_SYNC_READ):
                return _u16(b, 0)
            if request.instruction in (Instruction.BULK_READ, Instruction.FAST_BULK_READ):
                for i in range(0, len(b) - 4, 5):
                    if b[i] == dev:
                        return _u16(b, i + 1)
        except IndexError:
            pass
        return None

    def _fast_segments(self, s, request) -> list[str]:
        return [f"{dev}: {_error_text(err)} " + format_values(addr, data, self.items(dev))
                for dev, err, addr, data in fast_segments(s, request)]


def read_requests(request) -> list[tuple[int, int, int]]:
    """(id, address, length) per device a read instruction asks, in reply order; [] for
    an instruction that reads nothing (or malformed params)."""
    b, inst = request.params, request.instruction
    try:
        if inst == Instruction.READ:
            return [(request.id, _u16(b, 0), _u16(b, 2))]
        if inst in (Instruction.SYNC_READ, Instruction.FAST_SYNC_READ):
            addr, n = _u16(b, 0), _u16(b, 2)
            return [(i, addr, n) for i in b[4:]]
        if inst in (Instruction.BULK_READ, Instruction.FAST_BULK_READ):
            return [(b[i], _u16(b, i + 1), _u16(b, i + 3)) for i in range(0, len(b) - 4, 5)]
    except IndexError:
        pass
    return []


def fast_segments(s, request) -> list[tuple[int, int, int, bytes]]:
    """(id, error, address, data) of each device in the one status packet ``s`` that
    answers a fast sync/bulk read ``request``.

    Its params are [ID data CRC2] then [ERR ID data CRC2]... (the first segment's error
    byte is the packet's error field; the last CRC is the packet's own, which the parser
    strips)."""
    b = s.params
    out = []
    pos = 0
    error = s.error or 0
    for n, (_dev, addr, length) in enumerate(read_requests(request)):
        if n > 0:
            if pos >= len(b):
                break
            error, pos = b[pos], pos + 1
        if pos + 1 + length > len(b):
            break
        seg_id, data = b[pos], bytes(b[pos + 1:pos + 1 + length])
        pos += 1 + length + 2
        out.append((seg_id, error, addr, data))
    return out


def table_items(model: str) -> list[Item] | None:
    """The items of a model's control-table data file, or None for an unknown model."""
    from .control_table import load_table

    try:
        table = load_table(model)
    except SpecError:
        return None
    return [(i.address, i.size, i.name, i.signed) for i in table.items]


def decode_capture(path, items_for_model: Callable[[str], "list[Item] | None"] = table_items
                   ) -> Iterator[str]:
    """The decoded lines of a capture file.

    Args:
        path: a capture written by ``capture.CaptureWriter``.
        items_for_model: control-table items of a model name (from the capture header's
            ``devices``: ID -> model), or None if unknown.
    """
    reader = CaptureReader(path)
    models = {int(k): v for k, v in (reader.header.get("devices") or {}).items()}
    cache: dict[str, list[Item] | None] = {}

    def items(dev_id: int):
        model = models.get(dev_id)
        if model is None:
            return None
        if model not in cache:
            cache[model] = items_for_model(model)
        return cache[model]

    decoder = Decoder(items, started=reader.started)
    for tx in transactions(packet_events(reader)):
        yield decoder.line(tx)
