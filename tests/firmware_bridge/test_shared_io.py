"""The shared-memory seam: commands and states cross it unchanged, and only once."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from firmware_bridge.errors import MerbenchError
from firmware_bridge.servo_io import (ContactState, HardwareError, MovingStatus, OperatingMode,
                                      ServoCommand, ServoGains, ServoState)
from firmware_bridge.shared_io import (COMMAND_FIELDS, STATE_FIELDS, SharedSeam, pack_command,
                                       unpack_command)

finite = st.floats(-1e6, 1e6, allow_nan=False)
u16 = st.integers(0, 16383)
commands = st.builds(
    ServoCommand, torque_enabled=st.booleans(), operating_mode=st.sampled_from(list(OperatingMode)),
    reverse=st.booleans(), time_based_profile=st.booleans(), homing_offset=finite,
    goal_position=finite, goal_velocity=finite, goal_current=finite, goal_pwm=finite,
    profile_velocity=finite, profile_acceleration=finite,
    gains=st.builds(ServoGains, u16, u16, u16, u16, u16, u16, u16),
    pwm_limit=finite, current_limit=finite, velocity_limit=finite, min_position=finite,
    max_position=finite, moving_threshold=finite,
    shutdown=st.sampled_from([HardwareError(0), HardwareError.OVERLOAD,
                              HardwareError.OVERLOAD | HardwareError.OVERHEATING]),
    reboot_count=st.integers(0, 1000))


@pytest.fixture
def seam():
    s = SharedSeam.create(5)
    other = SharedSeam.attach(s.path)
    yield s, other
    other.close()
    s.close()


def test_every_command_field_has_a_word():
    names = {f.name for f in dataclasses.fields(ServoCommand)} - {"gains"}
    names |= {f"gains.{f.name}" for f in dataclasses.fields(ServoGains)}
    assert set(COMMAND_FIELDS) == names
    assert STATE_FIELDS == tuple(f.name for f in dataclasses.fields(ServoState))


@settings(max_examples=200, deadline=None)
@given(commands, commands)
def test_command_round_trip_exact_and_typed(a, b):
    back = unpack_command(pack_command(a))
    assert back == a
    assert type(back.operating_mode) is OperatingMode and type(back.shutdown) is HardwareError
    assert type(back.torque_enabled) is bool and type(back.reboot_count) is int
    # the incremental path (only changed fields converted) gives the same command
    inc = unpack_command(pack_command(b), a, pack_command(a))
    assert inc == b and hash(inc) == hash(b)


def test_published_command_reaches_the_other_side_once(seam):
    physics, bus = seam
    assert physics.changed_commands() == []                 # nothing published yet
    cmd = ServoCommand(torque_enabled=True, goal_position=1.25, gains=ServoGains(position_p=500))
    bus.publish_command(3, cmd)
    assert physics.changed_commands() == [(3, cmd)]
    assert physics.changed_commands() == []                 # taken once
    bus.publish_command(3, dataclasses.replace(cmd, goal_position=2.5))
    bus.publish_command(1, cmd)
    got = dict(physics.changed_commands())
    assert got == {1: cmd, 3: dataclasses.replace(cmd, goal_position=2.5)}
    assert bus.command_version(3) == 2 and bus.command_version(0) == 0


def test_states_cross_as_servo_states(seam):
    physics, bus = seam
    # before the physics publishes: a servo at rest
    assert bus.servo_state(2) == ServoState()
    cols = np.zeros((len(STATE_FIELDS), 5))
    cols[0] = [0.5, 1.0, 1.5, 2.0, 2.5]                    # present_position
    cols[5] = int(MovingStatus.IN_POSITION | MovingStatus.PROFILE_TRAPEZOIDAL)
    cols[8, 4] = int(HardwareError.OVERLOAD)
    cols[9] = 1                                            # torque on
    physics.publish_states(cols)
    s = bus.servo_state(4)
    assert s.present_position == 2.5 and s.torque_enabled is True
    assert s.hardware_error == HardwareError.OVERLOAD
    assert s.moving_status == MovingStatus.IN_POSITION | MovingStatus.PROFILE_TRAPEZOIDAL
    assert bus.servo_state(4) is s                          # one object per publication
    cols[0, 4] = -1.0
    physics.publish_states(cols)
    assert bus.servo_state(4).present_position == -1.0


def test_contacts_and_time(seam):
    physics, bus = seam
    physics.publish_contacts(ContactState(mask=0b101, touchdowns=(3, 0, 7)))
    st_ = bus.contact_state()
    assert st_.mask == 5 and st_.touchdowns[:3] == (3, 0, 7) and not any(st_.touchdowns[3:])
    physics.time = 12.346
    assert bus.clock() == 12.346
    bus.set_watchdog_expired(2, True)
    assert physics.watchdog_expired(2) and not physics.watchdog_expired(1)
    bus.set_bus_counts(10, 9, 1)
    assert physics.bus_counts() == {"requests": 10, "replies": 9, "errors": 1}


def test_a_torn_row_is_not_taken(seam):
    physics, bus = seam
    cmd = ServoCommand(goal_position=1.0)
    bus.publish_command(0, cmd)
    # the writer stopped mid-row: its sequence word is odd
    base = bus._cmd_off
    bus._h[base] += 1.0
    assert physics.changed_commands() == []
    bus._h[base] += 1.0                                     # the write completes
    assert physics.changed_commands() == [(0, cmd)]


def test_creator_removes_the_file_and_bad_files_are_refused(tmp_path):
    s = SharedSeam.create(2, directory=tmp_path)
    path = s.path
    assert path.exists() and path.stat().st_size == SharedSeam.size(2)
    s.close()
    assert not path.exists()
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"\0" * 4096)
    with pytest.raises(MerbenchError, match="not a merbench seam"):
        SharedSeam.attach(junk)
