"""Devices: ServoCommand/ServoState seam, EEPROM lock, Bus Watchdog, Realtime Tick,
REBOOT/FACTORY_RESET, the contact hub, the bus spec and the EEPROM state file."""

import json
import math

import pytest

from firmware_bridge.bus_spec import BusSpec, load_bus_spec
from firmware_bridge.control_table import load_table
from firmware_bridge.devices import ContactHubDevice, ServoDevice, build_devices
from firmware_bridge.eeprom_store import EepromStore
from firmware_bridge.errors import MerbenchError, SpecError
from firmware_bridge.protocol import ErrorCode
from firmware_bridge.servo_io import ContactState, HardwareError, OperatingMode, ServoState


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def le(v, n=4):
    return int(v).to_bytes(n, "little", signed=v < 0)


@pytest.fixture
def xl():
    clock = Clock()
    return ServoDevice(load_table("XL430-W250-T"), clock), clock


def test_command_rebuilt_only_on_change(xl):
    d, _ = xl
    v0 = d.command_version
    assert d.write(116, le(1024)) == 0
    assert d.command.goal_position == pytest.approx(math.pi / 2) and d.command_version == v0 + 1
    assert d.write(116, le(1024)) == 0 and d.command_version == v0 + 1      # same value
    assert d.write(65, b"\x01") == 0 and d.command_version == v0 + 1        # LED: not commanded
    d.write(10, b"\x05")                                                    # reverse + time based
    d.write(112, le(1500))
    assert d.command.reverse and d.command.time_based_profile
    assert d.command.profile_velocity == pytest.approx(1.5)


def test_eeprom_locked_while_torque_on(xl):
    d, _ = xl
    assert d.write(64, b"\x01") == 0 and d.command.torque_enabled
    assert d.write(11, b"\x01") == ErrorCode.ACCESS
    assert d.table.get("Operating Mode") == 3
    assert d.write(64, b"\x00") == 0 and d.write(11, b"\x01") == 0
    assert d.command.operating_mode == OperatingMode.VELOCITY


def test_operating_modes_per_model(xl):
    d, clock = xl
    assert d.write(11, b"\x00") == ErrorCode.DATA_RANGE       # XL430: no current mode
    xc = ServoDevice(load_table("XC330-M288-T"), clock)
    assert xc.write(11, b"\x00") == 0 and xc.write(11, b"\x02") == ErrorCode.DATA_RANGE
    assert d.write(11, b"\x04") == 0                            # extended position
    assert d.write(116, le(-100000)) == 0 and d.command.goal_position < 0
    assert d.write(116, le(1_048_576)) == ErrorCode.DATA_RANGE


def test_state_source_feeds_measured_registers(xl):
    d, _ = xl
    calls = []

    def state():
        calls.append(1)
        return ServoState(present_position=1.0, present_velocity=-0.5, present_pwm=0.25,
                          input_voltage=11.6, temperature=41.0, moving=True)

    d.state_source = state
    assert d.read(65, 1) == (0, b"\x00") and not calls                     # no measured item
    err, data = d.read(124, 24)
    assert err == 0 and calls
    g = lambda a, n: int.from_bytes(data[a - 124:a - 124 + n], "little", signed=True)  # noqa: E731
    assert g(132, 4) == round(1.0 / (2 * math.pi / 4096))
    assert g(128, 4) == round(-0.5 / (0.229 * 2 * math.pi / 60))
    assert g(124, 2) == round(0.25 / 0.00113) and g(126, 2) == 250       # Present Load ~ PWM
    assert d.read(144, 3) == (0, bytes([116, 0, 41]))


def test_shutdown_mirrors_torque_and_error(xl):
    d, _ = xl
    d.write(64, b"\x01")
    d.state_source = lambda: ServoState(hardware_error=HardwareError.OVERLOAD, torque_enabled=False)
    assert d.hardware_error() == HardwareError.OVERLOAD
    assert d.table.get("Torque Enable") == 0 and not d.command.torque_enabled


def test_a_reboot_is_not_undone_by_a_state_the_physics_measured_before_it(xl):
    """The physics learns of a REBOOT at its next update; until then it still reports
    the latched error. A firmware that reboots and switches torque on at once (the
    reference firmware does, within 2 ms) must keep its torque: only a state measured
    after the reboot may latch it off again."""
    d, _ = xl
    d.write(64, b"\x01")
    latched = ServoState(hardware_error=HardwareError.OVERLOAD, torque_enabled=False)
    state = [latched]
    d.state_source = lambda: state[0]
    assert d.hardware_error() == HardwareError.OVERLOAD and d.table.get("Torque Enable") == 0
    d.reboot()
    assert d.write(64, b"\x01") == 0
    # the same latched state again, from before the physics saw the reboot: no news
    state[0] = ServoState(hardware_error=HardwareError.OVERLOAD, torque_enabled=False)
    assert d.hardware_error() == HardwareError(0)
    assert d.table.get("Torque Enable") == 1 and d.command.torque_enabled
    # measured after the reboot, cleared and torque on: as it should be
    state[0] = ServoState(torque_enabled=True, reboot_count=d.reboot_count)
    assert d.hardware_error() == HardwareError(0) and d.command.torque_enabled
    # the error back after the reboot (its cause persists): latched off again
    state[0] = ServoState(hardware_error=HardwareError.OVERLOAD, torque_enabled=False,
                          reboot_count=d.reboot_count)
    assert d.hardware_error() == HardwareError.OVERLOAD
    assert d.table.get("Torque Enable") == 0 and not d.command.torque_enabled


PULSE = 2 * math.pi / 4096          # rad per Present Position count (X-series)
RPM_UNIT = 0.229 * 2 * math.pi / 60  # rad/s per Profile Velocity count


def present(d):
    return int.from_bytes(d.read(132, 4)[1], "little", signed=True)


def test_no_physics_holds_position_with_torque_off(xl):
    d, clock = xl
    assert d.write(116, le(3000)) == 0
    clock.t = 5.0
    assert present(d) == 2048 and d.read(122, 1) == (0, b"\x00")     # Moving 0


def test_no_physics_travels_at_profile_velocity_and_reports_moving(xl):
    d, clock = xl
    d.write(112, le(100))                                   # 100 x 0.229 rpm
    d.write(64, b"\x01")
    d.write(116, le(3000))
    speed = 100 * RPM_UNIT / PULSE                          # counts per second
    clock.t = 0.25
    assert present(d) == pytest.approx(2048 + speed * 0.25, abs=1)
    assert d.read(122, 1) == (0, b"\x01")                    # Moving
    assert d.read(123, 1)[1][0] & 0b11 == 0b10              # profile ongoing, not in position
    assert int.from_bytes(d.read(128, 4)[1], "little", signed=True) == 100   # Present Velocity
    clock.t = 10.0
    assert present(d) == 3000 and d.read(122, 1) == (0, b"\x00")
    assert d.read(123, 1)[1][0] & 0b11 == 0b01              # in position
    # torque off mid-travel: it stops where it is
    d.write(116, le(1000))
    clock.t = 10.1
    d.write(64, b"\x00")
    stopped = present(d)
    clock.t = 20.0
    assert present(d) == stopped == pytest.approx(3000 - speed * 0.1, abs=1)


def test_no_physics_reboot_keeps_the_position_and_goal_reads_it(xl):
    d, clock = xl
    d.write(64, b"\x01")
    d.write(116, le(3000))
    clock.t = 10.0
    d.reboot()
    assert present(d) == 3000 and d.table.get("Goal Position") == 3000
    assert d.table.get("Torque Enable") == 0
    d.write(64, b"\x01")
    clock.t = 20.0
    assert present(d) == 3000                               # torque on does not move it


CLEAR = bytes((0x01, 0x44, 0x58, 0x4C, 0x22))


def test_clear_drops_the_turns_no_physics(xl):
    # e-manual, Clear: Present Position to the absolute value within one rotation;
    # Result Fail while the servo moves.
    d, clock = xl
    d.write(11, b"\x04")                                     # Extended Position
    d.write(64, b"\x01")
    d.write(116, le(10000))
    clock.t = 0.5
    assert d.read(122, 1) == (0, b"\x01") and d.clear(CLEAR) == ErrorCode.RESULT_FAIL
    clock.t = 10.0
    assert present(d) == 10000
    assert d.clear(CLEAR) == 0 and present(d) == 10000 % 4096 == 1808
    assert d.table.get("Goal Position") == 1808             # the goal drops the same turns
    clock.t = 20.0
    assert present(d) == 1808 and d.read(122, 1) == (0, b"\x00")
    d.write(116, le(-1000))
    clock.t = 30.0
    assert present(d) == -1000 and d.clear(CLEAR) == 0 and present(d) == 3096


def test_clear_with_physics_shifts_present_and_goal(xl):
    d, _ = xl
    state = [ServoState(present_position=10000 * PULSE, position_trajectory=10000 * PULSE)]
    d.state_source = lambda: state[0]
    d.write(11, b"\x04")
    d.write(64, b"\x01")
    d.write(116, le(10000))
    assert present(d) == 10000 and d.clear(CLEAR) == 0
    assert present(d) == 1808
    assert int.from_bytes(d.read(140, 4)[1], "little", signed=True) == 1808   # Position Trajectory
    # the goal in force is unchanged: the physics does not move
    assert d.table.get("Goal Position") == 1808
    assert d.command.goal_position == pytest.approx(10000 * PULSE)
    d.write(116, le(1808 + 4096))                           # a turn further, in the new coordinate
    assert d.command.goal_position == pytest.approx((10000 + 4096) * PULSE)


def test_turns_dropped_on_position_mode_and_torque_on(xl):
    # e-manual, Present Position(132): reset to one rotation when the mode changes to
    # Position Control and when torque goes on in Position Control (Homing Offset kept).
    d, _ = xl
    state = [ServoState(present_position=5000 * PULSE)]
    d.state_source = lambda: state[0]
    d.write(11, b"\x04")
    assert present(d) == 5000
    d.write(11, b"\x03")
    assert present(d) == 5000 - 4096
    assert d.write(20, le(-512)) == 0                        # Homing Offset -512
    state[0] = ServoState(present_position=3700 * PULSE)    # physics: 3700, register 3700 - 4096
    assert present(d) == -396
    d.write(64, b"\x01")                                    # torque on in Position mode:
    assert present(d) == -396                               # 116 - 512 is within one rotation
    d.write(64, b"\x00")
    state[0] = ServoState(present_position=(2 * 4096 + 3000) * PULSE)   # register 7096
    assert present(d) == 7096
    d.write(64, b"\x01")
    assert present(d) == 3000                               # (7096 + 512) % 4096 - 512


def test_realtime_tick_wraps(xl):
    d, clock = xl
    clock.t = 12.345
    assert int.from_bytes(d.read(120, 2)[1], "little") == 12345
    clock.t = 40.0
    assert int.from_bytes(d.read(120, 2)[1], "little") == 40000 - 32768


def test_bus_watchdog(xl):
    d, clock = xl
    d.state_source = lambda: ServoState(present_position=2.0)
    d.write(108, le(50))                       # Profile Acceleration
    d.write(112, le(60))                       # Profile Velocity
    d.write(64, b"\x01")
    d.write(98, b"\x05")                       # 100 ms
    d.note_packet(clock.t)
    clock.t = 0.09
    d.tick(clock.t)
    assert d.table.get("Bus Watchdog") == 5
    clock.t = 0.1                              # exactly the watchdog time: not yet expired
    d.tick(clock.t)
    assert d.table.get("Bus Watchdog") == 5 and d.command.profile_velocity > 0
    clock.t = 0.2
    d.tick(clock.t)
    assert d.table.get("Bus Watchdog") == -1 and d.read(98, 1) == (0, b"\xff")
    present = round(2.0 / (2 * math.pi / 4096))
    # e-manual: on expiry the servo stops; Profile Acceleration and Profile Velocity go to
    # 0 and the goal becomes the present position
    assert d.table.get("Goal Position") == present and d.table.get("Profile Acceleration") == 0
    assert d.table.get("Profile Velocity") == 0 and d.read(112, 4) == (0, le(0))
    assert d.command.profile_velocity == 0 and d.command.profile_acceleration == 0
    assert d.command.goal_position == pytest.approx(present * 2 * math.pi / 4096)
    assert d.write(116, le(100)) == ErrorCode.DATA_RANGE        # goals read-only until cleared
    assert d.write(98, b"\x07") == ErrorCode.DATA_RANGE
    assert d.write(98, b"\x00") == 0 and d.write(116, le(100)) == 0


def test_watchdog_idle_without_torque(xl):
    d, clock = xl
    d.write(98, b"\x01")
    clock.t = 5.0
    d.tick(clock.t)
    assert d.table.get("Bus Watchdog") == 1


def test_reboot_keeps_eeprom_resets_ram(xl):
    d, _ = xl
    d.write(9, b"\x00")
    d.write(65, b"\x01")
    d.write(116, le(10))
    d.reboot()
    assert d.table.get("Return Delay Time") == 0 and d.table.get("LED") == 0
    assert d.table.get("Goal Position") == 2048 and d.command.reboot_count == 1


def test_factory_reset_options(xl):
    d, _ = xl
    for option, expect_id, expect_baud in ((0x02, 9, 3), (0x01, 9, 1), (0xFF, 1, 1)):
        d.table.set("ID", 9)
        d.table.set("Baud Rate", 3)
        d.write(9, b"\x00")
        assert d.factory_reset(option) == 0
        assert (d.id, d.table.get("Baud Rate"), d.table.get("Return Delay Time")) == (expect_id, expect_baud, 250)
    assert d.factory_reset(0x05) == ErrorCode.DATA_RANGE


def test_clear_only_when_stopped(xl):
    d, _ = xl
    opt = bytes((0x01, 0x44, 0x58, 0x4C, 0x22))
    d.state_source = lambda: ServoState(moving=True)
    assert d.clear(opt) == ErrorCode.RESULT_FAIL
    d.state_source = lambda: ServoState(moving=False)
    assert d.clear(opt) == 0 and d.clear_count == 1
    assert d.clear(b"\x02") == ErrorCode.DATA_RANGE


def test_contact_hub():
    clock = Clock()
    hub = ContactHubDevice(clock, feet=4)
    assert hub.read(128, 4) == (0, b"\x00" * 4)
    hub.state_source = lambda: ContactState(mask=0b110101, touchdowns=(1, 65537, 0, 7, 99))
    err, data = hub.read(128, 12)
    assert err == 0 and data[:4] == (0b0101).to_bytes(4, "little")       # only 4 feet wired
    assert [int.from_bytes(data[4 + 2 * k:6 + 2 * k], "little") for k in range(4)] == [1, 1, 0, 7]
    assert hub.write(128, b"\x00" * 4) == ErrorCode.ACCESS
    assert hub.write(9, b"\x00") == 0                                     # no torque lock
    # the 5th foot is not wired: its Touchdown Count reads 0, not its count or -1
    assert hub.read(140, 2) == (0, b"\x00\x00")


def test_a_contact_hub_takes_up_to_32_feet_and_counts_the_32nd():
    with pytest.raises(ValueError, match="32 feet"):
        ContactHubDevice(Clock(), feet=33)
    hub = ContactHubDevice(Clock(), feet=32)
    hub.state_source = lambda: ContactState(mask=(1 << 32) - 1, touchdowns=tuple(range(1, 33)))
    err, data = hub.read(128, 4 + 64)
    assert err == 0 and int.from_bytes(data[:4], "little") == (1 << 32) - 1
    assert [int.from_bytes(data[4 + 2 * k:6 + 2 * k], "little") for k in range(32)] == \
        list(range(1, 33))


# -- bus spec ---------------------------------------------------------------------------
def test_bus_spec_builds_devices(tmp_path):
    p = tmp_path / "bus.toml"
    p.write_text('baud = 1000000\n[eeprom]\n"Return Delay Time" = 0\n'
                 '[[device]]\nid = 1\nmodel = "XL430-W250-T"\n'
                 '[[device]]\nids = [5, 6]\nmodel = "2XL430-W250-T"\n'
                 '[[device]]\nid = 200\nmodel = "MERBENCH-CONTACT-HUB"\nfeet = 6\n'
                 'eeprom = { "Return Delay Time" = 10 }\n')
    devs = build_devices(load_bus_spec(p), Clock())
    assert [(d.id, d.model) for d in devs] == [(1, "XL430-W250-T"), (5, "2XL430-W250-T"),
                                               (6, "2XL430-W250-T"), (200, "MERBENCH-CONTACT-HUB")]
    assert [d.table.get("Return Delay Time") for d in devs] == [0, 0, 0, 10]
    assert all(d.baud == 1_000_000 for d in devs) and devs[-1].table.get("Foot Count") == 6


@pytest.mark.parametrize("data,field", [
    ({"device": [{"id": 1, "model": "XL999"}]}, r"device\[0\]\.model"),
    ({"device": [{"id": 300, "model": "XL430-W250-T"}]}, r"device\[0\]\.id"),
    ({"device": [{"id": 1, "model": "XL430-W250-T"}, {"id": 1, "model": "XC330-M288-T"}]}, r"device\[1\]\.id"),
    ({"device": [{"id": 1, "model": "XC330-M288-T", "baud": 4500000}]}, r"device\[0\]\.baud"),
    ({"device": [{"id": 1, "model": "XL430-W250-T", "eeprom": {"Return Delay Time": 255}}]},
     r"device\[0\]\.eeprom\.Return Delay Time"),
    ({"device": [{"id": 1, "model": "XL430-W250-T", "eeprom": {"Nope": 1}}]}, r"device\[0\]\.eeprom\.Nope"),
    ({"device": [{"ids": [1], "model": "2XL430-W250-T"}]}, r"device\[0\]\.ids"),
    ({"device": [{"id": 1, "model": "XL430-W250-T", "colour": "red"}]}, r"device\[0\]\.colour"),
    ({"device": []}, "device"),
])
def test_bus_spec_errors_name_the_field(data, field):
    with pytest.raises(SpecError, match=field):
        BusSpec.from_dict(data, source="bus.toml")


# -- EEPROM state file -------------------------------------------------------------------
def test_eeprom_survives_restart(tmp_path):
    state = tmp_path / "eeprom.json"
    spec = BusSpec.from_dict({"device": [{"id": 1, "model": "XL430-W250-T"}]})
    (d,) = build_devices(spec, Clock(), EepromStore(state))
    assert d.write(7, b"\x09") == 0 and d.write(9, b"\x03") == 0 and d.write(65, b"\x01") == 0
    assert json.loads(state.read_text())["version"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eeprom.json"]   # no temp files left
    (d2,) = build_devices(spec, Clock(), EepromStore(state))
    assert (d2.id, d2.table.get("Return Delay Time"), d2.table.get("LED")) == (9, 3, 0)


def test_eeprom_store_rejects_a_bad_file(tmp_path):
    state = tmp_path / "eeprom.json"
    state.write_text("{not json")
    spec = BusSpec.from_dict({"device": [{"id": 1, "model": "XL430-W250-T"}]})
    with pytest.raises(MerbenchError, match="eeprom.json"):
        build_devices(spec, Clock(), EepromStore(state))


def test_indirect_read_of_measured_value_is_fresh(xl):
    d, _ = xl
    d.state_source = lambda: ServoState(present_position=100 * 2 * math.pi / 4096)
    for k, a in enumerate(range(132, 136)):          # Indirect Data 1..4 -> Present Position
        assert d.write(168 + 2 * k, le(a, 2)) == 0
    assert d.read(224, 4) == (0, le(100))


def test_a_fresh_or_rebooted_servo_has_full_pwm_and_current_authority():
    # Goal PWM / Goal Current limit the output in position mode; at power-on they read
    # PWM Limit / Current Limit, so a servo moves as soon as torque is on.
    from firmware_bridge.control_table import load_table
    from firmware_bridge.devices import ServoDevice

    for model in ("XL430-W250-T", "XC330-M288-T"):
        spec = load_table(model)
        d = ServoDevice(spec, lambda: 0.0)
        assert d.table.get("Goal PWM") == d.table.get("PWM Limit") > 0
        assert d.command.goal_pwm == pytest.approx(d.command.pwm_limit)
        if spec.has("Goal Current"):
            assert d.table.get("Goal Current") == d.table.get("Current Limit") > 0
        d.write(spec.item("Goal PWM").address, (100).to_bytes(2, "little"))
        d.reboot()
        assert d.table.get("Goal PWM") == d.table.get("PWM Limit")


def test_reads_convert_only_what_they_touch_yet_every_read_sees_the_current_state():
    # A read of Present Position converts that item alone; a later read of another
    # measured item in the same physics update still returns that update's value.
    spec = load_table("XC330-M288-T")
    states = [ServoState(present_position=1.0, present_velocity=0.5, temperature=30.0)]
    d = ServoDevice(spec, lambda: 0.0, state_source=lambda: states[-1])
    pos, vel, temp = (spec.item(n) for n in ("Present Position", "Present Velocity",
                                             "Present Temperature"))

    def read(item):
        err, data = d.read(item.address, item.size)
        assert err == 0
        return spec.to_si(item.name, int.from_bytes(data, "little", signed=item.signed))

    assert read(pos) == pytest.approx(1.0, abs=2e-3)
    assert d.table.get("Present Temperature") != 30   # not converted yet
    assert read(vel) == pytest.approx(0.5, abs=0.03)
    assert read(temp) == pytest.approx(30.0)
    states.append(ServoState(present_position=2.0, present_velocity=-0.5, temperature=31.0))
    assert read(vel) == pytest.approx(-0.5, abs=0.03)
    assert read(pos) == pytest.approx(2.0, abs=2e-3)


@pytest.mark.parametrize("model", ["XL430-W250-T", "XC330-M288-T", "XM430-W350-T", "XL330-M288-T"])
def test_plain_reads_match_the_same_bytes_read_through_indirect_data(model):
    # A read that ends below Indirect Data takes the fast path (a slice; only the
    # measured items and Realtime Tick it covers are refreshed, with a per-range cache
    # of which items that is). The same bytes read through Indirect Data take the
    # general path (address resolution, a full refresh). Both must agree, across state
    # changes and in either order.
    import random

    rng = random.Random(5)
    clock = Clock()
    spec = load_table(model)
    state = [ServoState()]
    d = ServoDevice(spec, clock, state_source=lambda: state[0])
    for _ in range(400):
        clock.t += rng.random() * 0.01
        if rng.random() < 0.4:
            state[0] = ServoState(present_position=rng.uniform(-9, 9), present_velocity=rng.uniform(-9, 9),
                                  present_current=rng.uniform(-2, 2), present_pwm=rng.uniform(-1, 1),
                                  moving=rng.random() < 0.5, input_voltage=rng.uniform(5, 14),
                                  temperature=rng.uniform(0, 80), position_trajectory=rng.uniform(-9, 9),
                                  velocity_trajectory=rng.uniform(-9, 9))
        block = spec.indirect[0]
        length = min(rng.choice([1, 2, 4, 8, 10, 28]), block.count)
        address = rng.choice([64, 65, 70, 120, 122, 124, 126, 128, 132, 136, 140, 144, 146])
        address = min(address, block.data - length)
        for k in range(length):                                   # Indirect Data k -> address + k
            assert d.write(block.address + 2 * k, le(address + k, 2)) == 0
        first_plain = rng.random() < 0.5
        reads = [(address, length), (block.data, length)]
        got = [d.read(*r) for r in (reads if first_plain else reads[::-1])]
        assert got[0] == got[1] and got[0][0] == 0


def test_eeprom_file_survives_a_kill_between_write_and_rename(tmp_path):
    # A child saves once, then is SIGKILLed inside its second save, after the new file
    # is written and fsynced but before the rename over the old one: the old file must
    # be whole and load, and the half-done save's temp file must not be taken for it.
    import signal
    import subprocess
    import sys
    import textwrap

    state = tmp_path / "eeprom.json"
    code = textwrap.dedent(f"""
        import os, signal
        from firmware_bridge.bus_spec import BusSpec
        from firmware_bridge.devices import build_devices
        from firmware_bridge.eeprom_store import EepromStore
        spec = BusSpec.from_dict({{"device": [{{"id": 1, "model": "XL430-W250-T"}}]}})
        import time
        (d,) = build_devices(spec, time.monotonic, EepromStore(r"{state}"))
        assert d.write(9, b"\\x03") == 0                  # saved: Return Delay Time 3
        os.replace = lambda *a: os.kill(os.getpid(), signal.SIGKILL)
        d.write(9, b"\\x07")                              # killed before the rename
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == -signal.SIGKILL, p.stderr
    leftovers = sorted(f.name for f in tmp_path.iterdir() if f.name != "eeprom.json")
    assert len(leftovers) == 1 and leftovers[0].endswith(".tmp")     # the unrenamed save
    spec = BusSpec.from_dict({"device": [{"id": 1, "model": "XL430-W250-T"}]})
    (d,) = build_devices(spec, Clock(), EepromStore(state))
    assert d.table.get("Return Delay Time") == 3                    # the last whole save


@pytest.mark.parametrize("model, mode, item, address, size", [
    ("XL430-W250-T", 1, "Goal Velocity", 104, 4),     # Velocity Control
    ("XL430-W250-T", 16, "Goal PWM", 100, 2),         # PWM Control
    ("XM430-W350-T", 0, "Goal Current", 102, 2),      # Current Control
])
def test_watchdog_expiry_zeroes_the_goal_of_the_mode(model, mode, item, address, size):
    # e-manual, Bus Watchdog: on expiry the servo stops; in velocity, PWM and current
    # control that is a goal of 0 (found by mutation testing: these went untested)
    clock = Clock()
    d = ServoDevice(load_table(model), clock)
    d.state_source = lambda: ServoState(present_position=1.0)
    assert d.write(11, bytes([mode])) == 0
    assert d.write(64, b"\x01") == 0 and d.write(address, le(50, size)) == 0
    assert d.table.get(item) == 50
    assert d.write(98, b"\x05") == 0
    d.note_packet(clock.t)
    clock.t = 0.2
    d.tick(clock.t)
    assert d.table.get("Bus Watchdog") == -1 and d.table.get(item) == 0


def test_extended_position_goal_range_is_the_e_manuals():
    # e-manual, Goal Position in Extended Position Control: -1,048,575 to 1,048,575
    d = ServoDevice(load_table("XL430-W250-T"), Clock())
    assert d.write(11, bytes([4])) == 0 and d.write(64, b"\x01") == 0
    assert d.write(116, le(-1_048_575)) == 0 and d.write(116, le(1_048_575)) == 0
    assert d.write(116, le(-1_048_576)) == ErrorCode.DATA_RANGE
    assert d.write(116, le(1_048_576)) == ErrorCode.DATA_RANGE


def test_one_write_of_several_goals_sets_each_in_the_command():
    # Goal PWM(100), Goal Current(102) and Goal Velocity(104) are contiguous: one WRITE
    # of 8 bytes at 100 sets all three (found by mutation testing: a write of several
    # goals, each of them new, was never checked). Units: e-manual, 0.113 %, 2.69 mA,
    # 0.229 rev/min.
    d = ServoDevice(load_table("XM430-W350-T"), Clock())
    assert d.write(11, b"\x01") == 0                        # Velocity Control
    v0 = d.command_version
    assert d.write(100, le(600, 2) + le(500, 2) + le(100, 4)) == 0
    assert d.command_version == v0 + 1
    assert d.command.goal_pwm == pytest.approx(600 * 0.113 / 100)
    assert d.command.goal_current == pytest.approx(500 * 2.69e-3)
    assert d.command.goal_velocity == pytest.approx(100 * 0.229 * 2 * math.pi / 60)


@pytest.mark.parametrize("name, value, ok", [
    ("Secondary ID", 255, True),                 # e-manual: its initial value, 255 (off)
    ("Homing Offset", 1_044_479, True),          # e-manual: its range's ends
    ("Homing Offset", -1_044_479, True),
    ("Homing Offset", 1 << 31, False),           # past a 4-byte signed item
    ("Homing Offset", -(1 << 31) - 1, False),
    ("Goal Position", 1 << 32, False),
    ("Return Delay Time", 256, False),           # past a 1-byte item
    ("Return Delay Time", -1, False),
])
def test_a_preset_at_or_past_an_items_byte_range(name, value, ok):
    # A bus spec's preset is refused with SpecError, never an OverflowError from the
    # encoder (found by mutation testing: the byte-size bounds went untested)
    d = ServoDevice(load_table("XL430-W250-T"), Clock())
    if ok:
        d.preset(name, value)
        assert d.table.get(name) == value
    else:
        with pytest.raises(SpecError, match=name):
            d.preset(name, value)


def test_a_contact_hub_never_moves_so_clear_succeeds():
    # e-manual, Clear: Result Fail only while the device moves; the hub has no shaft
    # (found by mutation testing: only servos were cleared)
    hub = ContactHubDevice(Clock(), feet=4)
    assert hub.clear(CLEAR) == 0 and hub.clear_count == 1
