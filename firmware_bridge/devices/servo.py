"""A virtual ROBOTIS X-series servo: its control table on the bus, typed I/O to physics.

The device turns register writes into a ``ServoCommand`` (SI units, rebuilt only when
a commanded register changes; ``command_version`` counts the changes) and turns the
physics' ``ServoState`` into the measured registers, pulled lazily through
``state_source`` when the firmware reads them or a status packet needs the alert bit.
Without a ``state_source`` (``merbench bus serve``) the device moves its own shaft
(``IdleMotion``): it holds with torque off and travels to the goal with torque on.

Multi-turn (e-manual, Present Position(132) and the Clear instruction): the physics'
position is continuous; the device reports it less the whole turns it has dropped. It
drops them (Present Position back to the absolute value within one rotation, Homing
Offset included) on CLEAR, on a change of Operating Mode to Position Control or away
from Extended Position Control, on Torque Enable in Position Control mode, and on
REBOOT (power-on). Goal Position is read in the same reduced coordinate.

Bus Watchdog (e-manual, Bus Watchdog(98)): active while Torque Enable is 1 and the
register is 1..127 (x 20 ms). When no instruction packet reaches the servo for longer,
it stops (Profile Acceleration and Profile Velocity set to 0, the goal of the current
mode set to "stay": Goal Position := Present Position, or Goal Velocity/PWM/Current := 0),
the register reads -1 and writes to goal items give a Data Range Error until the
firmware writes 0 to it.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable

from ..control_table import Item, TableSpec
from ..protocol import ErrorCode
from ..servo_io import HardwareError, OperatingMode, ServoCommand, ServoGains, ServoState
from .base import Clock, Device
from .idle_motion import IdleMotion

GOAL_ITEMS = ("Goal PWM", "Goal Current", "Goal Velocity", "Goal Position")
EXTENDED_RANGE = (-1_048_575, 1_048_575)   # Goal Position in Extended Position modes
MEASURED = ((64, 65), (70, 71), (120, 148))  # Torque Enable mirror, Hardware Error, present values

# Registers that make up the ServoCommand; a write to any other item leaves it alone.
COMMANDED = frozenset((
    "Torque Enable", "Operating Mode", "Drive Mode", "Homing Offset", "Goal Position",
    "Goal Velocity", "Goal Current", "Goal PWM", "Profile Velocity", "Profile Acceleration",
    "Position P Gain", "Position I Gain", "Position D Gain", "Velocity P Gain",
    "Velocity I Gain", "Feedforward 1st Gain", "Feedforward 2nd Gain", "PWM Limit",
    "Current Limit", "Velocity Limit", "Min Position Limit", "Max Position Limit",
    "Moving Threshold", "Shutdown",
))


# Items whose new value maps onto one ServoCommand field on its own (the common case of
# goal writes), so the command is updated with dataclasses.replace, not rebuilt.
SIMPLE_FIELDS = {
    "Goal Position": "goal_position", "Goal Velocity": "goal_velocity",
    "Goal Current": "goal_current", "Goal PWM": "goal_pwm",
}


class ServoDevice(Device):
    """One servo (one axis; a 2XL430 is two of these).

    Attributes:
        command: the current ``ServoCommand``.
        command_version: incremented whenever ``command`` changes.
        state_source: None, or a callable returning the physics' ``ServoState``.
    """

    def __init__(self, spec: TableSpec, clock: Clock, eeprom: dict[str, int] | None = None,
                 state_source: Callable[[], ServoState] | None = None):
        self.state_source = state_source
        self.command = ServoCommand()
        self.command_version = 0
        self._motion = IdleMotion(clock)
        pos = spec.item("Present Position")
        self._resolution = round(2 * math.pi / pos.si_scale)   # counts per turn
        self._present_addr = pos.address
        self._turns = 0            # counts dropped from Present Position (whole turns)
        self._turns_si = 0.0       # the same, rad
        self._has_current = spec.has("Goal Current")
        modes = {OperatingMode.VELOCITY, OperatingMode.POSITION, OperatingMode.EXTENDED_POSITION,
                 OperatingMode.PWM}
        if self._has_current:
            modes |= {OperatingMode.CURRENT, OperatingMode.CURRENT_BASED_POSITION}
        self._modes = frozenset(int(m) for m in modes)
        super().__init__(spec, clock, eeprom)
        self._measured_slots = self._build_measured_slots()
        self._all_fresh = (1 << (len(self._measured_slots) + 2)) - 1
        self._last_state: ServoState | None = None
        self._fresh = 0
        self._moving_addr = spec.item("Moving").address
        self._watchdog_addr = spec.item("Bus Watchdog").address
        self._torque_addr = spec.item("Torque Enable").address
        # one-byte Bus Watchdog (signed: 1..127 read as themselves) and Torque Enable:
        # ``tick`` reads them as bytes (it runs for every servo at every bus service)
        self._tick_bytes = (spec.item("Bus Watchdog").size == 1
                            and spec.item("Torque Enable").size == 1)
        self._opmode_addr = spec.item("Operating Mode").address
        self._moving_status_addr = spec.item("Moving Status").address
        self._power_on_goals()
        self._rebuild_command()

    def _power_on_goals(self) -> None:
        """At power-on and reboot a servo's Goal PWM reads its PWM Limit and its Goal
        Current its Current Limit: in the position and velocity modes these goals are
        the output limits (e-manual, Goal PWM(100), Goal Current(102)), so a fresh servo
        drives with full authority. A table default of 0 here would leave it limp."""
        t = self.table
        t.set("Goal PWM", t.get("PWM Limit"))
        if self._has_current:
            t.set("Goal Current", t.get("Current Limit"))
        # Power-on: the turn count is lost (Present Position within one rotation) and a
        # servo starts with its goal where it stands, so torque on does not move it.
        self._drop_turns(rebuild=False)
        t.set("Goal Position", t.get("Present Position"))

    def _drop_turns(self, rebuild: bool = True) -> None:
        """Present Position back to the absolute value within one rotation (Homing
        Offset included): the whole turns go into ``_turns``."""
        self._refresh_measured(self._present_addr, self._present_addr + 4)
        t = self.table
        rel = t.get("Present Position") - t.get("Homing Offset")
        dropped = rel - rel % self._resolution
        if dropped:
            self._turns += dropped
            self._turns_si = self._turns * 2 * math.pi / self._resolution
            self._last_state = None
            self._fresh = 0
            if rebuild:
                self._rebuild_command()

    def write(self, address: int, data: bytes, via_secondary: bool = False) -> int:
        mem = self.table.mem
        mode0, torque0 = mem[self._opmode_addr], mem[self._torque_addr]
        err = super().write(address, data, via_secondary)
        if not err and (mem[self._opmode_addr] != mode0 or mem[self._torque_addr] != torque0):
            mode = mem[self._opmode_addr]
            if ((mode != mode0 and (mode == OperatingMode.POSITION
                                    or mode0 == OperatingMode.EXTENDED_POSITION))
                    or (torque0 == 0 and mem[self._torque_addr] == 1
                        and mode == OperatingMode.POSITION)):
                self._drop_turns()
        return err

    # -- write rules ------------------------------------------------------------------------
    def _ranges(self):
        if self.table.mem[self._opmode_addr] in (OperatingMode.EXTENDED_POSITION,
                                                 OperatingMode.CURRENT_BASED_POSITION):
            return {"Goal Position": EXTENDED_RANGE}
        return None

    def _check_write(self, plan: list[tuple[Item, int]]) -> int:
        watchdog_error = self.table.mem[self._watchdog_addr] == 0xFF   # -1: expired
        for it, v in plan:
            if it.name == "Operating Mode" and v not in self._modes:
                return ErrorCode.DATA_RANGE
            if watchdog_error and it.name in GOAL_ITEMS:
                return ErrorCode.DATA_RANGE
            if watchdog_error and it.name == "Bus Watchdog" and v != 0:
                return ErrorCode.DATA_RANGE
        return 0

    def _after_write(self, plan: list[tuple[Item, int]]) -> None:
        if len(plan) == 1 and plan[0][0].name in SIMPLE_FIELDS:
            # the hot path (a goal write, e.g. from a Sync Write): one field changes, so
            # the command is copied with it rather than rebuilt (or dataclasses.replace'd)
            it, v = plan[0]
            field, value = SIMPLE_FIELDS[it.name], self.spec.to_si(it.name, v)
            if field == "goal_position":
                value += self._turns_si
            if self.state_source is None:
                self._motion.advance(self.command)
            if getattr(self.command, field) != value:
                cmd = object.__new__(ServoCommand)
                cmd.__dict__.update(self.command.__dict__)
                cmd.__dict__[field] = value
                self.command = cmd
                self.command_version += 1
            return
        if any(it.name == "Bus Watchdog" for it, _ in plan):
            self.last_packet_time = self.clock()
        if all(it.name in SIMPLE_FIELDS for it, _ in plan):
            to_si = self.spec.to_si
            changes = {SIMPLE_FIELDS[it.name]: to_si(it.name, v) for it, v in plan}
            if "goal_position" in changes:
                changes["goal_position"] += self._turns_si
            if self.state_source is None:
                self._motion.advance(self.command)
            if any(getattr(self.command, f) != v for f, v in changes.items()):
                self.command = replace(self.command, **changes)
                self.command_version += 1
        elif any(it.name in COMMANDED for it, _ in plan):
            self._rebuild_command()
        super()._after_write(plan)

    # -- command ------------------------------------------------------------------------------
    def _rebuild_command(self) -> None:
        if self.state_source is None:
            self._motion.advance(self.command)     # the motion so far was under the old one
        t, s = self.table, self.spec
        drive = t.get("Drive Mode")
        time_based = bool(drive & 0x04)
        si = lambda name: s.to_si(name, t.get(name))          # noqa: E731
        cur = self._has_current
        mode = t.get("Operating Mode")
        cmd = ServoCommand(
            torque_enabled=t.get("Torque Enable") == 1,
            operating_mode=OperatingMode(mode) if mode in self._modes else OperatingMode.POSITION,
            reverse=bool(drive & 0x01),
            time_based_profile=time_based,
            homing_offset=si("Homing Offset"),
            goal_position=si("Goal Position") + self._turns_si,
            goal_velocity=si("Goal Velocity"),
            goal_current=si("Goal Current") if cur else 0.0,
            goal_pwm=si("Goal PWM"),
            profile_velocity=s.to_si("Profile Velocity", t.get("Profile Velocity"), time_based),
            profile_acceleration=s.to_si("Profile Acceleration", t.get("Profile Acceleration"), time_based),
            gains=ServoGains(
                position_p=t.get("Position P Gain"), position_i=t.get("Position I Gain"),
                position_d=t.get("Position D Gain"), velocity_p=t.get("Velocity P Gain"),
                velocity_i=t.get("Velocity I Gain"), feedforward_1st=t.get("Feedforward 1st Gain"),
                feedforward_2nd=t.get("Feedforward 2nd Gain")),
            pwm_limit=si("PWM Limit"),
            current_limit=si("Current Limit") if cur else 0.0,
            velocity_limit=si("Velocity Limit"),
            min_position=si("Min Position Limit"),
            max_position=si("Max Position Limit"),
            moving_threshold=si("Moving Threshold"),
            shutdown=HardwareError(t.get("Shutdown") & sum(int(f) for f in HardwareError)),
            reboot_count=self.reboot_count,
        )
        if cmd != self.command:
            self.command = cmd
            self.command_version += 1

    # -- measured registers -------------------------------------------------------------------
    def _before_read(self, address: int, length: int) -> None:
        super()._before_read(address, length)
        t = self.table
        end = address + length
        if end <= t.indirect_start:        # no Indirect Data involved: plain interval test
            for lo, hi in MEASURED:        # (a loop, not any(genexpr): this runs per read)
                if address < hi and end > lo:
                    self._refresh_measured(address, end)
                    return
        elif any(t.touches(address, length, lo, hi) for lo, hi in MEASURED):
            self._refresh_measured()

    def _refresh_hardware_error(self) -> None:
        if self.state_source is not None:
            st = self.state_source()
            if st is not self._last_state:
                self._mirror_errors(st)

    def _mirror_errors(self, st: ServoState) -> None:
        if st.reboot_count != self.reboot_count:
            # measured before the physics applied this servo's latest REBOOT: its errors
            # and torque-off are the ones the reboot cleared, not news
            return
        t = self.table
        hw = int(st.hardware_error)
        if not hw and not t.mem[self._hwerr_addr]:
            return                            # the common case: nothing to mirror
        t.set("Hardware Error Status", hw)
        if not st.torque_enabled and t.get("Torque Enable") == 1 and st.hardware_error:
            t.set("Torque Enable", 0)
            self._rebuild_command()

    def _refresh_measured(self, lo: int = 0, hi: int = 1 << 16) -> None:
        """Write the physics' measured values into the registers in [lo, hi).

        Only the items a read touches are converted (a Fast Sync Read of Present
        Position converts one item, not all ten); ``_fresh`` remembers which items
        already hold the current state, so a later read of others converts those.
        """
        if self.state_source is not None:
            st = self.state_source()
        else:
            st = self._motion.state(self.command, self.spec.nominal_voltage)
        if st is not self._last_state:
            # ServoState is immutable: the same object means the same registers.
            self._last_state = st
            self._fresh = 0
            self._mirror_errors(st)
        fresh = self._fresh
        if fresh == self._all_fresh:
            return
        # The bits of the items in [lo, hi) and those items, cached per range (a sync
        # read asks for the same range every time): when they are all fresh there is
        # nothing to convert.
        try:
            need, items = self._range_items[lo, hi]
        except AttributeError:
            self._range_items = {}
            need = None
        except KeyError:
            need = None
        if need is None:
            need, items = 0, []
            for k, slot in enumerate(self._measured_slots):
                if slot[1] < hi and slot[2] > lo:
                    need |= 1 << k
                    items.append((k, slot))
            k = len(self._measured_slots)
            if lo <= self._moving_addr < hi:
                need |= 1 << k
            if lo <= self._moving_status_addr < hi:
                need |= 1 << (k + 1)
            items = tuple(items)
            if len(self._range_items) < 256:
                self._range_items[lo, hi] = need, items
        if fresh & need == need:
            return
        mem = self.table.mem
        for k, (field, a, e, signed, scale, vlo, vhi, turns) in items:
            if fresh >> k & 1:
                continue
            v = int(round(getattr(st, field) / scale))
            if turns:
                v -= self._turns
            v = vlo if v < vlo else vhi if v > vhi else v
            mem[a:e] = v.to_bytes(e - a, "little", signed=signed)
            fresh |= 1 << k
        k = len(self._measured_slots)
        if not fresh >> k & 1 and lo <= self._moving_addr < hi:
            mem[self._moving_addr] = 1 if st.moving else 0
            fresh |= 1 << k
        if not fresh >> (k + 1) & 1 and lo <= self._moving_status_addr < hi:
            mem[self._moving_status_addr] = int(st.moving_status) & 0xFF
            fresh |= 1 << (k + 1)
        self._fresh = fresh

    def _build_measured_slots(self):
        s = self.spec
        fields = [("present_position", "Present Position"), ("present_velocity", "Present Velocity"),
                  ("present_pwm", "Present PWM"), ("velocity_trajectory", "Velocity Trajectory"),
                  ("position_trajectory", "Position Trajectory"),
                  ("input_voltage", "Present Input Voltage"), ("temperature", "Present Temperature")]
        if self._has_current:
            fields.append(("present_current", "Present Current"))
        slots = []
        for field, name in fields:
            it = s.item(name)
            bits = 8 * it.size
            lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if it.signed else (0, (1 << bits) - 1)
            slots.append((field, it.address, it.end, it.signed, it.si_scale, lo, hi,
                          field in ("present_position", "position_trajectory")))
        if not self._has_current:
            # No current sensing: Present Load (0.1 % units) approximated by the PWM duty.
            it = s.item("Present Load")
            slots.append(("present_pwm", it.address, it.end, True, 0.001, -1000, 1000, False))
        return tuple(slots)

    def _moving(self) -> bool:
        if self.state_source is None:
            return self._motion.moving(self.command)
        return bool(self.state_source().moving)

    def _on_clear(self) -> None:
        # The e-manual is silent on Goal Position; it drops the same turns, so the goal
        # in force stays where it is and a CLEAR never sets the shaft moving.
        before = self._turns
        self._drop_turns(rebuild=False)
        t = self.table
        t.set("Goal Position", t.get("Goal Position") - (self._turns - before))
        self._rebuild_command()

    # -- Bus Watchdog ---------------------------------------------------------------------
    def tick(self, now: float) -> None:
        t = self.table
        if not t.mem[self._watchdog_addr]:
            return                      # disabled: the common case, checked cheaply
        if self._tick_bytes:
            wd = t.mem[self._watchdog_addr]
            on = t.mem[self._torque_addr]
        else:
            wd, on = t.get("Bus Watchdog"), t.get("Torque Enable")
        if not 1 <= wd <= 127 or on != 1:
            return
        if now - self.last_packet_time <= wd * 0.02:
            return
        self._refresh_measured()
        t.set("Bus Watchdog", -1)
        t.set("Profile Acceleration", 0)
        t.set("Profile Velocity", 0)
        mode = t.get("Operating Mode")
        if mode == OperatingMode.VELOCITY:
            t.set("Goal Velocity", 0)
        elif mode == OperatingMode.PWM:
            t.set("Goal PWM", 0)
        elif mode == OperatingMode.CURRENT:
            t.set("Goal Current", 0)
        else:
            t.set("Goal Position", t.get("Present Position"))
        self._rebuild_command()

    def power_off(self) -> None:
        """The servo loses power (a dead servo, an unplugged cable): torque off, limp.
        Power back is a restart (``reboot``)."""
        self.table.set("Torque Enable", 0)
        self._rebuild_command()

    def _restart(self) -> None:
        super()._restart()
        self._last_state = None            # RAM was reset: refresh on next read
        self._power_on_goals()
        self._rebuild_command()
