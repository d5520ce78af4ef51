"""The robot's servo bus through the official ROBOTIS dynamixel-sdk (Protocol 2.0).

Control-table addresses are the X-series' own (the same for XL430-W250-T and
XC330-M288-T): https://emanual.robotis.com/docs/en/dxl/x/xl430-w250/#control-table and
https://emanual.robotis.com/docs/en/dxl/x/xc330-m288/#control-table . Units from the same
pages: position 0.088 deg (4096 a turn), Profile Velocity 0.229 rev/min, Profile
Acceleration 214.577 rev/min^2.
"""

from __future__ import annotations

import math
import re

import dynamixel_sdk as sdk

from .errors import BusError, MissingServoError, PortError

# X-series control table (address, size in bytes).
ADDR_OPERATING_MODE = 11        # EEPROM, 1 byte; written only with torque off
ADDR_TORQUE_ENABLE = 64         # 1 byte
ADDR_HARDWARE_ERROR = 70        # 1 byte, read-only
ADDR_BUS_WATCHDOG = 98          # 1 byte, RAM: 1..127 x 20 ms, 0 off (and clears), -1 expired
ADDR_PRESENT_INPUT_VOLTAGE = 144  # 2 bytes, 0.1 V
BUS_WATCHDOG_UNIT_S = 0.02
WATCHDOG_EXPIRED = 0xFF         # the register's -1
VOLTAGE_UNIT = 0.1              # V per unit of Present Input Voltage
# Pings per device at start-up before it counts as missing: the SDK waits ~34 ms for a
# status (its USB latency budget), which a busy host or a slow adapter can overrun once.
PING_TRIES = 3
TORQUE_OFF_TRIES = 3            # tries of each servo's torque-off at shutdown
WRITE_TRIES = 3                 # tries of a confirmed write whose status did not come
ADDR_POSITION_D_GAIN = 80       # 2 bytes, RAM (XC330-M288-T factory 500)
ADDR_POSITION_I_GAIN = 82       # 2 bytes, RAM (factory 0)
ADDR_POSITION_P_GAIN = 84       # 2 bytes, RAM (XC330-M288-T factory 1100)
ADDR_PROFILE_ACCELERATION = 108  # 4 bytes
ADDR_PROFILE_VELOCITY = 112     # 4 bytes, right after Profile Acceleration
ADDR_GOAL_POSITION = 116        # 4 bytes
ADDR_PRESENT_POSITION = 132     # 4 bytes, signed
OPERATING_MODE_POSITION = 3     # Position Control Mode (0..4095 in one turn)

RAD_PER_PULSE = 2 * math.pi / 4096
PROFILE_VELOCITY_UNIT = 0.229 * 2 * math.pi / 60          # rad/s per unit
PROFILE_ACCELERATION_UNIT = 214.577 * 2 * math.pi / 3600  # rad/s^2 per unit


def _signed32(raw: int) -> int:
    return raw - (1 << 32) if raw & (1 << 31) else raw


class _Port(sdk.PortHandler):
    """The SDK's port with ``margin_ms`` more to wait for each status packet.

    The SDK's budget (twice a 16 ms USB latency timer, plus 2 ms) is the adapter's; the
    one-register transfers of start-up and shutdown, whose loss stops the robot, get a
    margin over it (a busy host, a slow adapter), while the control loop's group
    transfers keep the SDK's own timing (a late one is a failed tick, counted).
    """

    margin_ms = 0.0

    def setPacketTimeout(self, packet_length):
        super().setPacketTimeout(packet_length)
        self.packet_timeout += self.margin_ms


# Extra wait for the status of a start-up or shutdown transfer (ping, write, read), ms.
CONFIRM_MARGIN_MS = 200.0


class ServoBus:
    """One Protocol 2.0 bus: open, ping, configure, and the per-tick group transfers.

    Args:
        port: serial device path (``/dev/ttyUSB0``, a pty).
        baud: bit/s, one of the rates the SDK knows (1000000 for the MER).
    """

    def __init__(self, port: str, baud: int):
        self.port_name = port
        self.port = _Port(port)
        self.port.margin_ms = CONFIRM_MARGIN_MS     # the control loop's reads: 0
        self.packet = sdk.PacketHandler(2.0)
        if self.port.getCFlagBaud(baud) <= 0:
            raise PortError(f"cannot open port {port}: baud {baud} is not one the SDK supports")
        try:
            self.port.setBaudRate(baud)  # opens the port at this baud
        except Exception as e:  # pyserial raises SerialException/OSError/ValueError
            raise PortError(f"cannot open port {port}: {_reason(e)}") from None
        self._writer: sdk.GroupSyncWrite | None = None
        self._reader: sdk.GroupSyncRead | None = None
        self._read_ids: tuple[int, ...] = ()
        self.errors = 0  # failed transfers while running

    # -- start-up -------------------------------------------------------------------
    def ping(self, dxl_id: int, tries: int = PING_TRIES, patient: bool = True) -> int | None:
        """Model number of ``dxl_id``, or None when it answers none of ``tries`` pings
        (``patient`` False: the SDK's own timeout, no margin; for a running robot)."""
        if not patient:
            self.port.margin_ms = 0.0
        try:
            for _ in range(tries):
                model, result, _ = self.packet.ping(self.port, dxl_id)
                if result == sdk.COMM_SUCCESS:
                    return model
                self.port.clearPort()
        finally:
            self.port.margin_ms = CONFIRM_MARGIN_MS
        return None

    def reboot(self, dxl_id: int) -> bool:
        """REBOOT one servo (clears a latched Hardware Error; RAM back to its defaults,
        so torque off); True when it confirmed."""
        result, _ = self.packet.reboot(self.port, dxl_id)
        return result == sdk.COMM_SUCCESS

    def group_read(self, ids: tuple[int, ...], address: int, size: int,
                   fast: bool = False) -> dict[int, int] | None:
        """One register of every servo in ``ids`` by one Sync Read (or Fast Sync Read: one
        status packet), with the SDK's own timeout; None when it failed (counted)."""
        reader = sdk.GroupSyncRead(self.port, self.packet, address, size)
        for i in ids:
            reader.addParam(i)
        self.port.margin_ms = 0.0
        try:
            result = reader.fastSyncRead() if fast else reader.txRxPacket()
        except (IndexError, ValueError):     # the SDK's unchecked fast-read reply (below)
            result = sdk.COMM_RX_CORRUPT
        finally:
            self.port.margin_ms = CONFIRM_MARGIN_MS
        if result != sdk.COMM_SUCCESS:
            self.errors += 1
            self.port.clearPort()
            return None
        return {i: reader.getData(i, address, size) for i in ids}

    def hardware_errors(self, ids: tuple[int, ...], fast: bool = False) -> dict[int, int] | None:
        """Hardware Error Status of ``ids`` by one Sync Read (or Fast Sync Read: about 2 ms
        for 34 servos at 1 Mbps), or None when it failed."""
        return self.group_read(ids, ADDR_HARDWARE_ERROR, 1, fast)

    def bus_watchdogs(self, ids: tuple[int, ...], fast: bool = False) -> dict[int, int] | None:
        """Bus Watchdog of ``ids`` (``WATCHDOG_EXPIRED`` where it expired), or None."""
        return self.group_read(ids, ADDR_BUS_WATCHDOG, 1, fast)

    def input_voltages(self, ids: tuple[int, ...], fast: bool = False) -> dict[int, float] | None:
        """Present Input Voltage (V) of ``ids``, or None when the read failed."""
        raw = self.group_read(ids, ADDR_PRESENT_INPUT_VOLTAGE, 2, fast)
        return None if raw is None else {i: v * VOLTAGE_UNIT for i, v in raw.items()}

    def require(self, ids: list[int], name_of=lambda i: "") -> dict[int, int]:
        """Ping every ID; the first silent one raises ``MissingServoError`` naming it.

        Returns:
            model number per ID.
        """
        models = {}
        for i in ids:
            model = self.ping(i)
            if model is None:
                name = name_of(i)
                raise MissingServoError(
                    f"servo ID {i}{f' ({name})' if name else ''} did not answer ping "
                    f"on {self.port_name}")
            models[i] = model
        return models

    def write(self, dxl_id: int, address: int, size: int, value: int) -> None:
        """Write one register and wait for its status; raises ``BusError`` on failure."""
        fn = {1: self.packet.write1ByteTxRx, 2: self.packet.write2ByteTxRx,
              4: self.packet.write4ByteTxRx}[size]
        for _ in range(WRITE_TRIES):     # a lost or corrupt status: the write is sent again
            result, error = fn(self.port, dxl_id, address, value)
            if result == sdk.COMM_SUCCESS:
                break
            self.port.clearPort()
        if result != sdk.COMM_SUCCESS:
            raise BusError(f"servo ID {dxl_id}: write of address {address} failed: "
                           f"{self.packet.getTxRxResult(result)}")
        if error & 0x7F:  # bit 7 is the Alert flag, reported by hardware_error()
            raise BusError(f"servo ID {dxl_id}: write of address {address} refused: "
                           f"{self.packet.getRxPacketError(error)}")

    def read(self, dxl_id: int, address: int, size: int) -> int:
        """Read one unsigned register; raises ``BusError`` on failure."""
        fn = {1: self.packet.read1ByteTxRx, 2: self.packet.read2ByteTxRx,
              4: self.packet.read4ByteTxRx}[size]
        value, result, error = fn(self.port, dxl_id, address)
        if result != sdk.COMM_SUCCESS:
            raise BusError(f"ID {dxl_id}: read of address {address} failed: "
                           f"{self.packet.getTxRxResult(result)}")
        return value

    def configure(self, ids: list[int], profile_velocity: float,
                  profile_acceleration: float,
                  position_gains: dict[int, tuple[int, int, int]] | None = None,
                  watchdog_s: float = 0.0) -> None:
        """Torque off, Position Control Mode, profiles (rad/s, rad/s^2), Bus Watchdog,
        torque on.

        ``position_gains`` maps a servo ID to its Position (P, I, D) Gain, the control
        table's integers (80, 82, 84); servos not in it keep the gains they have.
        ``watchdog_s`` (s, 0 = off) arms each servo's Bus Watchdog; it is first written 0,
        which clears one a killed predecessor left expired (goal writes refused).
        """
        vel = round(profile_velocity / PROFILE_VELOCITY_UNIT)
        acc = round(profile_acceleration / PROFILE_ACCELERATION_UNIT)
        gains = position_gains or {}
        for i in ids:
            self.write(i, ADDR_TORQUE_ENABLE, 1, 0)
            self.write(i, ADDR_OPERATING_MODE, 1, OPERATING_MODE_POSITION)
            self.write(i, ADDR_PROFILE_ACCELERATION, 4, acc)
            self.write(i, ADDR_PROFILE_VELOCITY, 4, vel)
            if i in gains:
                kp, ki, kd = gains[i]
                self.write(i, ADDR_POSITION_P_GAIN, 2, kp)
                self.write(i, ADDR_POSITION_I_GAIN, 2, ki)
                self.write(i, ADDR_POSITION_D_GAIN, 2, kd)
            self.arm_watchdog(i, watchdog_s)
        for i in ids:
            self.write(i, ADDR_TORQUE_ENABLE, 1, 1)

    def arm_watchdog(self, dxl_id: int, watchdog_s: float) -> None:
        """Bus Watchdog := 0 (off; clears an expired one), then ``watchdog_s`` (s, 0 = off)."""
        self.write(dxl_id, ADDR_BUS_WATCHDOG, 1, 0)
        units = round(watchdog_s / BUS_WATCHDOG_UNIT_S)
        if units:
            self.write(dxl_id, ADDR_BUS_WATCHDOG, 1, units)

    def rearm_watchdog(self, dxl_id: int, watchdog_s: float, profile_velocity: float,
                       profile_acceleration: float) -> None:
        """A servo whose Bus Watchdog expired: cleared, its profiles (which the expiry set
        to 0) written again, and armed again; goals are accepted from the next write."""
        self.write(dxl_id, ADDR_BUS_WATCHDOG, 1, 0)
        self.write(dxl_id, ADDR_PROFILE_ACCELERATION, 4,
                   round(profile_acceleration / PROFILE_ACCELERATION_UNIT))
        self.write(dxl_id, ADDR_PROFILE_VELOCITY, 4,
                   round(profile_velocity / PROFILE_VELOCITY_UNIT))
        self.arm_watchdog(dxl_id, watchdog_s)

    def hardware_error(self, dxl_id: int) -> int:
        """Hardware Error Status of one servo (0 = none)."""
        return self.read(dxl_id, ADDR_HARDWARE_ERROR, 1)

    # -- every tick -----------------------------------------------------------------
    def write_goals(self, goals: dict[int, int]) -> None:
        """One Sync Write of Goal Position (raw pulses) to every servo in ``goals``."""
        if self._writer is None:
            self._writer = sdk.GroupSyncWrite(self.port, self.packet, ADDR_GOAL_POSITION, 4)
            for i, raw in goals.items():
                self._writer.addParam(i, _le32(raw))
        else:
            for i, raw in goals.items():
                self._writer.changeParam(i, _le32(raw))
        result = self._writer.txPacket()
        if result != sdk.COMM_SUCCESS:
            self.errors += 1
            raise BusError(f"sync write failed: {self.packet.getTxRxResult(result)}")

    def read_positions(self, ids: tuple[int, ...], fast: bool = False) -> dict[int, int] | None:
        """Present Position (raw, signed) of ``ids`` by one Sync Read (or Fast Sync Read).

        Returns:
            raw position per ID, or None when the transfer failed (counted in ``errors``).
        """
        if self._reader is None or self._read_ids != ids:
            self._reader = sdk.GroupSyncRead(self.port, self.packet, ADDR_PRESENT_POSITION, 4)
            for i in ids:
                self._reader.addParam(i)
            self._read_ids = ids
        try:
            self.port.margin_ms = 0.0
            result = self._reader.fastSyncRead() if fast else self._reader.txRxPacket()
        except (IndexError, ValueError):
            # dynamixel-sdk 4.1.0's fastSyncReadRxPacket indexes a reply it has not
            # length-checked; a late or corrupt reply (e.g. the previous one arriving
            # after its timeout) raises instead of failing. Count it as a failed read.
            result = sdk.COMM_RX_CORRUPT
        finally:
            self.port.margin_ms = CONFIRM_MARGIN_MS
        if result != sdk.COMM_SUCCESS:
            self.errors += 1
            self.port.clearPort()  # drop a half-received reply before the next transfer
            return None
        return {i: _signed32(self._reader.getData(i, ADDR_PRESENT_POSITION, 4)) for i in ids}

    def read_contacts(self, hub_id: int, address: int, size: int) -> int | None:
        """The hub's contact bitmask, or None when the read failed (counted in ``errors``)."""
        fn = {1: self.packet.read1ByteTxRx, 2: self.packet.read2ByteTxRx,
              4: self.packet.read4ByteTxRx}[size]
        self.port.margin_ms = 0.0
        try:
            value, result, _ = fn(self.port, hub_id, address)
        finally:
            self.port.margin_ms = CONFIRM_MARGIN_MS
        if result != sdk.COMM_SUCCESS:
            self.errors += 1
            self.port.clearPort()
            return None
        return value

    # -- shutdown -------------------------------------------------------------------
    def torque_off(self, ids: list[int], tries: int = TORQUE_OFF_TRIES,
                   patient: bool = True) -> list[int]:
        """Torque Enable = 0 on every servo, each confirmed (a lost status is tried again,
        ``tries`` in all; ``patient`` False: the SDK's timeout, no margin); returns the
        IDs that failed."""
        failed = []
        if not patient:
            self.port.margin_ms = 0.0
        try:
            for i in ids:
                for _ in range(tries):
                    result, _ = self.packet.write1ByteTxRx(self.port, i, ADDR_TORQUE_ENABLE, 0)
                    if result == sdk.COMM_SUCCESS:
                        break
                    self.port.clearPort()
                else:
                    failed.append(i)
        finally:
            self.port.margin_ms = CONFIRM_MARGIN_MS
        return failed

    def close(self) -> None:
        if self.port.is_open:
            self.port.closePort()


def _le32(value: int) -> list[int]:
    return list((value & 0xFFFFFFFF).to_bytes(4, "little"))


def _reason(e: Exception) -> str:
    text = getattr(e, "strerror", None) or str(e)
    errnos = re.findall(r"\[Errno \d+\] ([^:']+)", text)  # pyserial nests the OSError text
    if errnos:
        return errnos[-1].strip()
    return text.splitlines()[0] if text else type(e).__name__
