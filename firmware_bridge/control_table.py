"""Control tables: the per-model data files, a typed view of them, and raw<->SI units.

Each model's table is a TOML file in ``firmware_bridge/control_tables/<MODEL>.toml``
(addresses, sizes, names, access, area, defaults, ranges and units copied from the
model's ROBOTIS e-manual page, which each file cites). ``TableSpec`` is the immutable,
validated form of one file; ``ControlTable`` is one device's memory with byte-level
access that resolves Indirect Address/Data and checks writes the way the device does.

Unit conversion between raw register values and SI lives here and only here
(``TableSpec.to_si`` / ``TableSpec.from_si``), driven by each item's ``si_scale``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

from .errors import SpecError
from .protocol import ErrorCode
from .specfile import SpecReader

TABLE_DIR = Path(__file__).with_name("control_tables")
EEPROM_END = 64   # X-series: addresses below 64 are the EEPROM area


@dataclass(frozen=True)
class Item:
    """One control-table item.

    Attributes:
        address, size: byte address and length (1, 2 or 4); values are little-endian.
        name: the e-manual's name ("Goal Position").
        access: "R" or "RW".
        area: "EEPROM" or "RAM".
        default: initial raw value.
        min, max: static write range of the raw value (None: any value of the size).
        min_item, max_item: names of items whose current values bound writes instead.
        symmetric_item: name of an item L such that writes must be within -L..L.
        unit: the e-manual's unit text; si_scale: SI value per raw count; si_unit.
        time_si_scale: SI (s) per raw count when the servo uses a time-based profile.
        signed: two's complement.
    """

    address: int
    size: int
    name: str
    access: str
    area: str
    default: int = 0
    min: int | None = None
    max: int | None = None
    min_item: str | None = None
    max_item: str | None = None
    symmetric_item: str | None = None
    unit: str | None = None
    si_scale: float | None = None
    si_unit: str | None = None
    time_si_scale: float | None = None
    signed: bool = False

    @property
    def writable(self) -> bool:
        return self.access == "RW"

    @property
    def eeprom(self) -> bool:
        return self.area == "EEPROM"

    @property
    def end(self) -> int:
        return self.address + self.size

    def decode(self, data: bytes) -> int:
        return int.from_bytes(data, "little", signed=self.signed)

    def encode(self, value: int) -> bytes:
        if not self.signed and value < 0:
            value &= (1 << (8 * self.size)) - 1
        return int(value).to_bytes(self.size, "little", signed=self.signed)


@dataclass(frozen=True)
class IndirectBlock:
    """``count`` Indirect Address items (2 bytes each) at ``address`` that map the
    Indirect Data bytes at ``data``; an Indirect Address may name ``min``..``max``."""

    address: int
    data: int
    count: int
    min: int
    max: int


@dataclass(frozen=True)
class TableSpec:
    """The validated data file of one model. Build with ``load_table``."""

    model: str
    model_number: int
    source: str
    axes: int
    fast_read: bool
    nominal_voltage: float
    baud_rates: dict[int, int]
    items: tuple[Item, ...]
    indirect: tuple[IndirectBlock, ...] = ()
    size: int = 0
    by_name: dict[str, Item] = field(default_factory=dict, repr=False)
    byte_item: tuple[Item | None, ...] = field(default=(), repr=False)

    def item(self, name: str) -> Item:
        try:
            return self.by_name[name]
        except KeyError:
            raise KeyError(f"{self.model} has no control-table item {name!r}") from None

    def has(self, name: str) -> bool:
        return name in self.by_name

    def baud_value(self, bps: int) -> int:
        """The Baud Rate register value for ``bps``; SpecError if the model lacks it."""
        for value, rate in self.baud_rates.items():
            if rate == bps:
                return value
        rates = ", ".join(str(r) for r in sorted(self.baud_rates.values()))
        raise SpecError(f"{self.model} cannot run at {bps} baud (it supports {rates})")

    def to_si(self, name: str, raw: int, time_based: bool = False) -> float:
        """Raw register value -> SI (rad, rad/s, A, V, s, fraction...)."""
        it = self.by_name[name]
        scale = it.time_si_scale if time_based and it.time_si_scale else it.si_scale
        return raw * (1.0 if scale is None else scale)

    def from_si(self, name: str, value: float, time_based: bool = False) -> int:
        """SI -> nearest raw register value (not range-checked)."""
        it = self.by_name[name]
        scale = it.time_si_scale if time_based and it.time_si_scale else it.si_scale
        return int(round(value / (1.0 if scale is None else scale)))

    def defaults(self) -> bytearray:
        """A fresh memory image with every item at its default."""
        mem = bytearray(self.size)
        for it in self.items:
            mem[it.address:it.end] = it.encode(it.default)
        return mem


def _parse(reader: SpecReader) -> TableSpec:
    model = reader.str("model")
    number = reader.int("model_number", lo=0, hi=0xFFFF)
    source = reader.str("source")
    axes = reader.int("axes", default=1, lo=1, hi=2)
    fast = reader.bool("fast_read", default=True)
    vnom = reader.float("nominal_voltage", default=12.0, lo=0.0)
    bauds_r = reader.table("baud_rates")
    bauds = {}
    for key in list(bauds_r.data):
        try:
            k = int(key)
        except ValueError:
            raise bauds_r.fail(key, "keys must be register values (integers)") from None
        bauds[k] = bauds_r.int(key, lo=1)
    items: list[Item] = []
    blocks: list[IndirectBlock] = []
    for r in reader.tables("indirect", default=[]):
        b = IndirectBlock(r.int("address", lo=0), r.int("data", lo=0), r.int("count", lo=1),
                          r.int("min", lo=0), r.int("max", lo=0))
        r.finish()
        blocks.append(b)
        for k in range(b.count):
            items.append(Item(b.address + 2 * k, 2, f"Indirect Address {k + 1 + _offset(blocks, b)}",
                              "RW", "RAM", b.data + k, b.min, b.max))
            items.append(Item(b.data + k, 1, f"Indirect Data {k + 1 + _offset(blocks, b)}",
                              "RW", "RAM", 0, 0, 255))
    def one(r: SpecReader, address: int, name: str) -> Item:
        size = r.int("size", lo=1, hi=4)
        if size == 3:
            raise r.fail("size", "must be 1, 2 or 4")
        signed = r.bool("signed", default=False)
        bits = 8 * size
        lo_lim, hi_lim = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
        it = Item(
            address=address, size=size, name=name,
            access=r.str("access", choices=("R", "RW")),
            area=r.str("area", choices=("EEPROM", "RAM")),
            default=r.int("default", default=0, lo=lo_lim, hi=hi_lim),
            min=r.int("min") if r.has("min") else None,
            max=r.int("max") if r.has("max") else None,
            min_item=r.str("min_item") if r.has("min_item") else None,
            max_item=r.str("max_item") if r.has("max_item") else None,
            symmetric_item=r.str("symmetric_item") if r.has("symmetric_item") else None,
            unit=r.str("unit") if r.has("unit") else None,
            si_scale=r.float("si_scale", lo=0.0, lo_open=True) if r.has("si_scale") else None,
            si_unit=r.str("si_unit") if r.has("si_unit") else None,
            time_si_scale=r.float("time_si_scale", lo=0.0, lo_open=True) if r.has("time_si_scale") else None,
            signed=signed,
        )
        return it
    for r in reader.tables("item", default=[]):
        items.append(one(r, r.int("address", lo=0, hi=0xFFFF), r.str("name")))
        r.finish()
    for r in reader.tables("block", default=[]):
        address, count, name = r.int("address", lo=0), r.int("count", lo=1, hi=64), r.str("name")
        proto = one(r, address, name)
        r.finish()
        for k in range(count):
            items.append(Item(**{**proto.__dict__, "address": address + k * proto.size, "name": f"{name} {k}"}))
    reader.finish()
    items.sort(key=lambda it: it.address)
    by_name: dict[str, Item] = {}
    size = max(it.end for it in items)
    byte_item: list[Item | None] = [None] * size
    for it in items:
        if it.name in by_name:
            raise reader.fail("item", f"duplicate item name {it.name!r}")
        by_name[it.name] = it
        for a in range(it.address, it.end):
            if byte_item[a] is not None:
                raise reader.fail("item", f"{it.name!r} overlaps {byte_item[a].name!r} at address {a}")
            byte_item[a] = it
    for it in items:
        for ref in (it.min_item, it.max_item, it.symmetric_item):
            if ref is not None and ref not in by_name:
                raise reader.fail("item", f"{it.name!r} refers to unknown item {ref!r}")
    return TableSpec(model, number, source, axes, fast, vnom, bauds, tuple(items), tuple(blocks),
                     size, by_name, tuple(byte_item))


def _offset(blocks: list[IndirectBlock], block: IndirectBlock) -> int:
    """Indirect items are numbered across blocks (29..56 follow 1..28)."""
    n = 0
    for b in blocks:
        if b is block:
            return n
        n += b.count
    return n


def available_models() -> list[str]:
    """Models that have a control-table data file."""
    return sorted(p.stem for p in TABLE_DIR.glob("*.toml"))


@functools.lru_cache(maxsize=None)
def load_table(model: str) -> TableSpec:
    """Load and validate the data file of ``model`` (cached).

    Raises:
        SpecError: unknown model (the message lists the known ones) or a bad file.
    """
    path = TABLE_DIR / f"{model}.toml"
    if not path.is_file():
        raise SpecError(f"unknown servo model {model!r}; known models: {', '.join(available_models())}")
    return _parse(SpecReader.from_file(path))


class ControlTable:
    """One device's control-table memory with the device's access rules.

    The memory is a bytearray indexed by address; gaps (reserved addresses) read 0.
    Writes are planned first (``plan_write``) and applied only when the whole packet is
    valid, so a refused write changes nothing.
    """

    def __init__(self, spec: TableSpec, memory: bytearray | None = None):
        self.spec = spec
        self.mem = memory if memory is not None else spec.defaults()
        self._indirect_data: dict[int, tuple[IndirectBlock, int]] = {}
        for b in spec.indirect:
            for k in range(b.count):
                self._indirect_data[b.data + k] = (b, b.address + 2 * k)
        self._ind_lo = min((b.data for b in spec.indirect), default=1 << 30)
        #: Lowest Indirect Data address: accesses ending below it map 1:1 (a plain
        #: attribute, not a property: every bus read looks at it, some twice).
        self.indirect_start = self._ind_lo
        # name -> (start, end, signed): get/set sit on the hot path of every packet
        self._slots = {it.name: (it.address, it.end, it.signed) for it in spec.items}

    # -- typed access (no checks: the device's own firmware) ------------------------------
    def get(self, name: str) -> int:
        a, e, signed = self._slots[name]
        return int.from_bytes(self.mem[a:e], "little", signed=signed)

    def set(self, name: str, value: int) -> None:
        """Store a raw value (wrapped to the item's size: the device's own firmware)."""
        a, e, signed = self._slots[name]
        bits = 8 * (e - a)
        value = int(value) & ((1 << bits) - 1)
        self.mem[a:e] = value.to_bytes(e - a, "little")

    def reset(self, names_to_keep: tuple[str, ...] = (), area: str | None = None) -> None:
        """Restore defaults (of one area only, if given), keeping the named items."""
        fresh = self.spec.defaults()
        for it in self.spec.items:
            if it.name in names_to_keep or (area is not None and it.area != area):
                continue
            self.mem[it.address:it.end] = fresh[it.address:it.end]

    # -- byte-level access as seen from the bus ----------------------------------------------
    def resolve(self, address: int) -> int:
        """The physical address behind ``address`` (Indirect Data -> its target)."""
        entry = self._indirect_data.get(address)
        if entry is None:
            return address
        target = int.from_bytes(self.mem[entry[1]:entry[1] + 2], "little")
        # An Indirect Address pointing at indirect data (its default) is plain memory.
        if target in self._indirect_data or not 0 <= target < self.spec.size:
            return address
        return target

    def physical(self, address: int, length: int) -> list[int] | range:
        """Physical addresses of a bus access of ``length`` bytes at ``address``."""
        if address + length <= self._ind_lo or not self._indirect_data:
            return range(address, address + length)
        return [self.resolve(a) for a in range(address, address + length)]

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """(error, data) of a READ; past the table's end is an access error."""
        if length < 0 or address + length > self.spec.size:
            return ErrorCode.ACCESS, b""
        if address + length <= self._ind_lo:
            return 0, bytes(self.mem[address:address + length])
        mem = self.mem
        return 0, bytes(mem[a] for a in self.physical(address, length))

    def plan_write(self, address: int, data: bytes,
                   ranges: dict[str, tuple[int | None, int | None]] | None = None
                   ) -> tuple[int, list[tuple[Item, int]]]:
        """Check a WRITE of ``data`` at ``address`` against sizes, access and ranges.

        Returns:
            (error, [(item, new raw value), ...]); the list is empty on error. Rules:
            past the table's end or only reserved bytes -> Access; a write covering part
            of a multi-byte item -> Data Length; a read-only item -> Access; a value out of
            range -> Data Range. Reserved bytes between items are ignored.
            ``ranges`` overrides the range of named items (the device's mode-dependent
            rules, e.g. Goal Position in Extended Position mode).
        """
        n = len(data)
        if n == 0 or address + n > self.spec.size:
            return ErrorCode.ACCESS, []
        if address + n <= self._ind_lo:
            # the common case (a goal write): exactly one whole item, no Indirect Data
            it = self.spec.byte_item[address]
            if it is not None and it.address == address and it.size == n:
                if not it.writable:
                    return ErrorCode.ACCESS, []
                v = it.decode(bytes(data))
                if ranges and it.name in ranges:
                    lo, hi = ranges[it.name]
                    if (lo is not None and v < lo) or (hi is not None and v > hi):
                        return ErrorCode.DATA_RANGE, []
                elif not self._in_range(it, v, {it.name: v}):
                    return ErrorCode.DATA_RANGE, []
                return 0, [(it, v)]
        phys = self.physical(address, n)
        touched: dict[int, int] = {}
        for a, v in zip(phys, data):
            touched[a] = v
        byte_item = self.spec.byte_item
        groups: dict[int, tuple[Item, dict[int, int]]] = {}
        for a, v in touched.items():
            it = byte_item[a]
            if it is not None:
                groups.setdefault(it.address, (it, {}))[1][a] = v
        if not groups:
            return ErrorCode.ACCESS, []
        plan: list[tuple[Item, int]] = []
        for it, bytes_ in groups.values():
            if len(bytes_) != it.size:
                return ErrorCode.DATA_LENGTH, []
            if not it.writable:
                return ErrorCode.ACCESS, []
            raw = bytes(bytes_[a] for a in range(it.address, it.end))
            plan.append((it, it.decode(raw)))
        pending = {it.name: v for it, v in plan}
        for it, v in plan:
            if ranges and it.name in ranges:
                lo, hi = ranges[it.name]
                if (lo is not None and v < lo) or (hi is not None and v > hi):
                    return ErrorCode.DATA_RANGE, []
            elif not self._in_range(it, v, pending):
                return ErrorCode.DATA_RANGE, []
        return 0, plan

    def _in_range(self, it: Item, v: int, pending: dict[str, int]) -> bool:
        def val(name: str) -> int:
            return pending[name] if name in pending else self.get(name)
        lo, hi = it.min, it.max
        if it.symmetric_item is not None:
            lim = val(it.symmetric_item)
            lo, hi = -lim, lim
        if it.min_item is not None:
            lo = val(it.min_item)
        if it.max_item is not None:
            hi = val(it.max_item)
        return (lo is None or v >= lo) and (hi is None or v <= hi)

    def apply(self, plan: list[tuple[Item, int]]) -> None:
        for it, v in plan:
            self.mem[it.address:it.end] = it.encode(v)

    def touches(self, address: int, length: int, lo: int, hi: int) -> bool:
        """Does a bus access reach any physical address in [lo, hi)?"""
        phys = self.physical(address, length)
        if isinstance(phys, range):
            return phys.start < hi and phys.stop > lo
        return any(lo <= a < hi for a in phys)
