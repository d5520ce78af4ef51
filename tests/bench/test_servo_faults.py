"""Servo faults in the servo physics (``ServoBank``), against the e-manual and the motor
model: a Hardware Error in Shutdown switches torque off until a REBOOT (Shutdown(63):
"REBOOT is the only method to reset Torque Enable(64) to 1 after the shutdown"), one
outside Shutdown leaves it on; a weakened joint's torque cap, a supply sag's stall
torque (a DC motor's stall torque is proportional to its voltage), an encoder offset."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from bench.servo_model import ServoBank, load_servo_models
from firmware_bridge.servo_io import HardwareError, ServoCommand

DT = 0.002
ON = ServoCommand(torque_enabled=True, goal_pwm=1.0, goal_position=math.pi + 1.0)


@pytest.fixture(scope="module")
def xl430():
    return load_servo_models()["XL430-W250-T"]


def stalled_torque(bank):
    """Torque delivered at rest, the goal 1 rad away: the saturated cap, N.m."""
    for _ in range(5):
        bank.step(np.array([math.pi]), np.array([0.0]))
    return abs(float(bank.torques()[1][0]))


def test_an_error_in_shutdown_latches_torque_off_until_a_reboot(xl430):
    bank = ServoBank([xl430], DT)
    bank.set_command(0, ON)
    assert bank.state(0).torque_enabled
    bank.inject_error(0, HardwareError.OVERLOAD)
    bank.step(np.array([math.pi]), np.array([0.0]))
    st = bank.state(0)
    assert st.hardware_error == HardwareError.OVERLOAD and not st.torque_enabled
    bank.set_command(0, replace(ON, goal_position=math.pi + 0.5))     # no effect: latched
    assert not bank.state(0).torque_enabled and stalled_torque(bank) == 0.0
    bank.set_command(0, replace(ON, reboot_count=1))
    st = bank.state(0)
    assert st.torque_enabled and st.hardware_error == HardwareError(0)


def test_an_error_outside_shutdown_is_reported_and_keeps_torque(xl430):
    bank = ServoBank([xl430], DT)
    bank.set_command(0, ON)                    # factory Shutdown: overload, shock, heat
    bank.inject_error(0, HardwareError.INPUT_VOLTAGE)
    st = bank.state(0)
    assert st.hardware_error == HardwareError.INPUT_VOLTAGE and st.torque_enabled


def test_a_weakened_joint_delivers_its_fraction_of_the_cap(xl430):
    bank = ServoBank([xl430], DT)
    bank.set_command(0, ON)
    full = stalled_torque(bank)
    assert full > 0.5 * xl430.stall_torque
    bank.set_fault_state(0, strength=0.3)
    assert stalled_torque(bank) == pytest.approx(0.3 * full, rel=1e-6)
    bank.set_fault_state(0, strength=0.0)
    assert stalled_torque(bank) == 0.0
    bank.set_fault_state(0, strength=1.0)
    assert stalled_torque(bank) == pytest.approx(full, rel=1e-6)


def test_a_supply_sag_lowers_the_voltage_read_and_the_stall_torque_with_it(xl430):
    bank = ServoBank([xl430], DT)
    bank.set_command(0, ON)
    full = stalled_torque(bank)
    bank.set_fault_state(0, supply=0.75)
    assert bank.state(0).input_voltage == pytest.approx(0.75 * xl430.supply_voltage)
    # at rest the back-EMF is 0: the drive line's torque is b * w_ideal(V), and w_ideal
    # is proportional to V, less the same gear friction either way
    tc = xl430.coulomb_torque
    assert stalled_torque(bank) == pytest.approx(0.75 * (full + tc) - tc, rel=0.02)


def test_an_encoder_offset_shifts_what_the_servo_measures(xl430):
    bank = ServoBank([xl430], DT)
    shaft = np.array([math.pi + 0.3])
    bank.step(shaft, np.array([0.0]))
    assert bank.state(0).present_position == pytest.approx(math.pi + 0.3)
    bank.set_fault_state(0, encoder_offset=math.radians(10))
    bank.step(shaft, np.array([0.0]))
    assert bank.state(0).present_position == pytest.approx(math.pi + 0.3 + math.radians(10))
    bank.set_fault_state(0, encoder_offset=0.0)
    bank.step(shaft, np.array([0.0]))
    assert bank.state(0).present_position == pytest.approx(math.pi + 0.3)
