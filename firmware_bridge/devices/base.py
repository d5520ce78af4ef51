"""The device base: one Protocol 2.0 device with a control table and its own firmware.

A ``Device`` executes the control-table side of instructions (READ, WRITE, REG_WRITE,
ACTION, FACTORY_RESET, REBOOT, CLEAR) and returns error numbers; framing, addressing,
broadcast and status return levels are the engine's job (``firmware_bridge.engine``).
Subclasses hook ``_before_read`` (refresh measured registers), ``_check_write``
(device-specific refusals) and ``_after_write`` (react to new values).
"""

from __future__ import annotations

from typing import Callable

from ..control_table import ControlTable, Item, TableSpec
from ..errors import SpecError
from ..protocol import ErrorCode

Clock = Callable[[], float]

FACTORY_RESET_ALL = 0xFF
FACTORY_RESET_EXCEPT_ID = 0x01
FACTORY_RESET_EXCEPT_ID_BAUD = 0x02
CLEAR_MULTI_TURN = bytes((0x01, 0x44, 0x58, 0x4C, 0x22))


class Device:
    """A virtual Protocol 2.0 device.

    Args:
        spec: the model's control table.
        clock: time in seconds (Realtime Tick, Bus Watchdog).
        eeprom: initial values of named items (applied over the defaults, range-checked).

    Attributes:
        table: the control-table memory.
        on_eeprom_change: called with the device after any change of an EEPROM item
            (the EEPROM store persists it).
    """

    def __init__(self, spec: TableSpec, clock: Clock, eeprom: dict[str, int] | None = None):
        self.spec = spec
        self.table = ControlTable(spec)
        self.clock = clock
        self.on_eeprom_change: Callable[["Device"], None] | None = None
        self._registered: tuple[int, bytes] | None = None
        self._boot_time = clock()
        self.last_packet_time = self._boot_time
        self.reboot_count = 0
        self.clear_count = 0
        self.slot = ""   # stable name in the EEPROM store (the spec's ID), set by build_devices
        # one-byte registers the bus path reads per packet, by address (table.get is
        # a dict lookup and an int conversion; a byte index is what the hot path affords)
        self._srl_addr = spec.item("Status Return Level").address
        self._torque_addr = spec.item("Torque Enable").address if spec.has("Torque Enable") else None
        self._hwerr_addr = (spec.item("Hardware Error Status").address
                            if spec.has("Hardware Error Status") else None)
        self._id_addr = _byte_address(spec, "ID")
        self._rdt_addr = _byte_address(spec, "Return Delay Time")
        # Realtime Tick: (start, end, wrap) of the register, or None if the model has none
        tick = spec.item("Realtime Tick") if spec.has("Realtime Tick") else None
        self._tick_slot = (tick.address, tick.end, 1 << (8 * tick.size)) if tick else None
        for name, value in (eeprom or {}).items():
            self.preset(name, value)

    # -- identity and bus settings ----------------------------------------------------------
    @property
    def model(self) -> str:
        return self.spec.model

    @property
    def id(self) -> int:
        a = self._id_addr
        return self.table.mem[a] if a is not None else self.table.get("ID")

    @property
    def secondary_id(self) -> int | None:
        """The Secondary (Shadow) ID, None when disabled (253..255)."""
        if not self.spec.has("Secondary ID"):
            return None
        sid = self.table.get("Secondary ID")
        return sid if sid <= 252 else None

    @property
    def baud(self) -> int:
        """Line speed in bit/s selected by the Baud Rate register."""
        return self.spec.baud_rates.get(self.table.get("Baud Rate"), 0)

    @property
    def return_delay(self) -> float:
        """Return Delay Time in seconds (register units of 2 us)."""
        a = self._rdt_addr
        return (self.table.mem[a] if a is not None else self.table.get("Return Delay Time")) * 2e-6

    @property
    def status_return_level(self) -> int:
        return self.table.mem[self._srl_addr]

    @property
    def torque_on(self) -> bool:
        return self._torque_addr is not None and self.table.mem[self._torque_addr] == 1

    def hardware_error(self) -> int:
        """Hardware Error Status, refreshed from the device's sensors first."""
        self._refresh_hardware_error()
        return self.table.mem[self._hwerr_addr] if self._hwerr_addr is not None else 0

    def preset(self, name: str, value: int) -> None:
        """Set an item before the bus starts (bus spec overrides), range-checked.

        Raises:
            SpecError: unknown item or out-of-range value.
        """
        if not self.spec.has(name):
            raise SpecError(f"{self.model}: no control-table item {name!r}")
        it = self.spec.item(name)
        err, plan = self.table.plan_write(it.address, it.encode(value) if _fits(it, value) else b"")
        if err or not _fits(it, value):
            raise SpecError(f"{self.model}: {name} = {value} is out of range")
        self.table.apply(plan)
        self._after_write(plan)

    # -- instructions -----------------------------------------------------------------------
    def ping_params(self) -> bytes:
        """PING status parameters: model number (LE) and firmware version."""
        return self.table.get("Model Number").to_bytes(2, "little") + bytes((self.table.get("Firmware Version"),))

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """READ: (error number, data)."""
        end = address + length
        if length <= 0 or end > self.spec.size:
            return ErrorCode.ACCESS, b""
        self._before_read(address, length)
        t = self.table
        if end <= t.indirect_start:          # no Indirect Data: the bytes as they are
            return 0, bytes(t.mem[address:end])
        return t.read(address, length)

    def write(self, address: int, data: bytes, via_secondary: bool = False) -> int:
        """WRITE: validate the whole packet, then apply it; returns the error number."""
        err, plan = self._plan(address, data, via_secondary)
        if err:
            return err
        self.table.apply(plan)
        self._after_write(plan)
        return 0

    def reg_write(self, address: int, data: bytes, via_secondary: bool = False) -> int:
        """REG_WRITE: validate now, keep for ACTION, set Registered Instruction."""
        err, _ = self._plan(address, data, via_secondary)
        if err:
            return err
        self._registered = (address, bytes(data))
        if self.spec.has("Registered Instruction"):
            self.table.set("Registered Instruction", 1)
        return 0

    def action(self) -> int:
        """ACTION: run the registered write; Instruction Error when none is registered."""
        if self._registered is None:
            return ErrorCode.INSTRUCTION
        address, data = self._registered
        self._registered = None
        if self.spec.has("Registered Instruction"):
            self.table.set("Registered Instruction", 0)
        return self.write(address, data)

    def factory_reset(self, option: int) -> int:
        """FACTORY_RESET with option 0xFF (all), 0x01 (keep ID), 0x02 (keep ID, baud)."""
        keep = {FACTORY_RESET_ALL: (), FACTORY_RESET_EXCEPT_ID: ("ID",),
                FACTORY_RESET_EXCEPT_ID_BAUD: ("ID", "Baud Rate")}.get(option)
        if keep is None:
            return ErrorCode.DATA_RANGE
        self.table.reset(names_to_keep=keep)
        self._restart()
        if self.on_eeprom_change:
            self.on_eeprom_change(self)
        return 0

    def reboot(self) -> None:
        """REBOOT: EEPROM kept, RAM back to its defaults, latched errors cleared."""
        self.table.reset(area="RAM")
        self._restart()

    def clear(self, params: bytes) -> int:
        """CLEAR; only option 0x01 (multi-turn reset) exists, and only while stopped."""
        if params != CLEAR_MULTI_TURN:
            return ErrorCode.DATA_RANGE if params[:1] != b"\x01" else ErrorCode.DATA_LENGTH
        if self._moving():
            return ErrorCode.RESULT_FAIL
        self.clear_count += 1
        self._on_clear()
        return 0

    def note_packet(self, now: float) -> None:
        """An instruction packet for this device arrived at ``now`` (Bus Watchdog)."""
        self.last_packet_time = now

    def tick(self, now: float) -> None:
        """Periodic housekeeping (subclasses: Bus Watchdog)."""

    # -- hooks ------------------------------------------------------------------------------
    def _plan(self, address: int, data: bytes, via_secondary: bool):
        err, plan = self.table.plan_write(address, data, self._ranges())
        if err:
            return err, []
        for it, _ in plan:
            if it.eeprom and (via_secondary or self.torque_on):
                return ErrorCode.ACCESS, []
        err = self._check_write(plan)
        return (err, []) if err else (0, plan)

    def _ranges(self) -> dict[str, tuple[int | None, int | None]] | None:
        return None

    def _check_write(self, plan: list[tuple[Item, int]]) -> int:
        return 0

    def _after_write(self, plan: list[tuple[Item, int]]) -> None:
        if self.on_eeprom_change and any(it.eeprom for it, _ in plan):
            self.on_eeprom_change(self)

    def _before_read(self, address: int, length: int) -> None:
        # Realtime Tick is refreshed when a read can see it, like a measured register: a
        # read that ends below Indirect Data and misses its bytes leaves it alone.
        slot = self._tick_slot
        if slot is not None:
            end = address + length
            if end > self.table.indirect_start or (address < slot[1] and end > slot[0]):
                self._update_tick()

    def _refresh_hardware_error(self) -> None:
        pass

    def _moving(self) -> bool:
        return False

    def _on_clear(self) -> None:
        pass

    def _restart(self) -> None:
        self._registered = None
        self._boot_time = self.clock()
        self.last_packet_time = self._boot_time
        self.reboot_count += 1

    def _update_tick(self) -> None:
        slot = self._tick_slot
        if slot is not None:     # every read runs this: the register's bytes directly
            a, e, wrap = slot
            ms = int((self.clock() - self._boot_time) * 1000.0)
            self.table.mem[a:e] = (ms % 32768 % wrap).to_bytes(e - a, "little")

    # -- EEPROM image (for the EEPROM store) ----------------------------------------------
    def eeprom_image(self) -> bytes:
        """The bytes of every EEPROM item (addresses 0 .. end of the EEPROM area)."""
        end = max((it.end for it in self.spec.items if it.eeprom), default=0)
        return bytes(self.table.mem[:end])

    def load_eeprom_image(self, image: bytes) -> None:
        """Restore an image from ``eeprom_image`` (writable EEPROM items only)."""
        for it in self.spec.items:
            if it.eeprom and it.writable and it.end <= len(image):
                self.table.mem[it.address:it.end] = image[it.address:it.end]
        self._after_write([(it, self.table.get(it.name)) for it in self.spec.items if it.eeprom and it.writable])


def _byte_address(spec: TableSpec, name: str) -> int | None:
    """The address of a one-byte unsigned item (read as ``mem[address]``), else None."""
    if not spec.has(name):
        return None
    it = spec.item(name)
    return it.address if it.size == 1 and not it.signed else None


def _fits(it: Item, value: int) -> bool:
    bits = 8 * it.size
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if it.signed else (0, (1 << bits) - 1)
    return isinstance(value, int) and lo <= value <= hi
