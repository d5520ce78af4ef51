"""The seam between the servo bus and the physics: typed, address-free servo I/O.

The bus side (``firmware_bridge.devices``) owns the control tables. The physics side
(``bench``) simulates the motor, gearbox and the servo's own controller. They meet here
and nowhere else:

- ``ServoCommand``: everything the firmware has commanded a servo to do, in SI units,
  rebuilt by the device only when a write changes a register (``ServoDevice.command``
  and its ``command_version`` counter), so the physics can cache per servo.
- ``ServoState``: everything a servo measures and reports, in SI units, produced by the
  physics. The device pulls it lazily through the ``state_source`` callable the world
  attaches, only when the firmware reads a measured register.
- ``ContactState``: the foot-contact hub's view of the feet.

Unit conversion between raw register values and these SI fields lives in the devices
(one place, driven by the per-model control-table data files). Positions are in the
servo's own *present-position* coordinate: ``raw_position * 2*pi / resolution``
(so raw 2048 of a 4096-count servo is pi rad), after Homing Offset and Drive Mode
reverse have been applied by the servo model. Mapping that onto a URDF joint angle is
the robot spec's job (direction, zero offset), done in ``bench``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum, IntFlag


class OperatingMode(IntEnum):
    """Operating Mode (address 11 on X-series), values from the e-manual."""

    CURRENT = 0
    VELOCITY = 1
    POSITION = 3
    EXTENDED_POSITION = 4
    CURRENT_BASED_POSITION = 5
    PWM = 16


class HardwareError(IntFlag):
    """Hardware Error Status (address 70) bits, X-series e-manual."""

    INPUT_VOLTAGE = 1 << 0
    OVERHEATING = 1 << 2
    MOTOR_ENCODER = 1 << 3
    ELECTRICAL_SHOCK = 1 << 4
    OVERLOAD = 1 << 5


class MovingStatus(IntFlag):
    """Moving Status (address 123) bits, X-series e-manual."""

    IN_POSITION = 1 << 0
    PROFILE_ONGOING = 1 << 1
    FOLLOWING_ERROR = 1 << 3
    # bits 4-5: profile type (00 step, 01 rectangle, 10 triangle, 11 trapezoid)
    PROFILE_RECTANGULAR = 1 << 4
    PROFILE_TRIANGULAR = 2 << 4
    PROFILE_TRAPEZOIDAL = 3 << 4


@dataclass(frozen=True)
class ServoGains:
    """Controller gains exactly as the control-table integers (KPP, KPI, ...).

    The servo model applies the e-manual's scaling (e.g. KPP = P/128, KPI = I/65536,
    KPD = D/16 for position; KVP = P/128, KVI = I/65536 for velocity).
    """

    position_p: int = 800
    position_i: int = 0
    position_d: int = 0
    velocity_p: int = 100
    velocity_i: int = 1920
    feedforward_1st: int = 0
    feedforward_2nd: int = 0


@dataclass(frozen=True)
class ServoCommand:
    """What the firmware has commanded one servo to do. SI units unless noted.

    Profile values keep their control-table meaning: with a velocity-based profile
    ``profile_velocity`` is rad/s and ``profile_acceleration`` rad/s^2; with a
    time-based profile (Drive Mode bit 2) both are seconds (time to reach the goal,
    acceleration time). 0 means "infinite" (no profile) in both.
    """

    torque_enabled: bool = False
    operating_mode: OperatingMode = OperatingMode.POSITION
    reverse: bool = False                 # Drive Mode bit 0
    time_based_profile: bool = False      # Drive Mode bit 2
    homing_offset: float = 0.0            # rad
    goal_position: float = 3.141592653589793  # rad, present-position coordinate
    goal_velocity: float = 0.0            # rad/s
    goal_current: float = 0.0             # A
    goal_pwm: float = 1.0                 # fraction of full duty, -1..1 (a power-on servo reads PWM Limit)
    profile_velocity: float = 0.0         # rad/s, or s when time based
    profile_acceleration: float = 0.0     # rad/s^2, or s when time based
    gains: ServoGains = field(default_factory=ServoGains)
    pwm_limit: float = 1.0                # fraction of full duty
    current_limit: float = 0.0            # A (0 for models without current sensing)
    velocity_limit: float = 0.0           # rad/s
    min_position: float = 0.0             # rad
    max_position: float = 6.283185307179586  # rad
    moving_threshold: float = 0.0         # rad/s
    shutdown: HardwareError = HardwareError.OVERLOAD | HardwareError.ELECTRICAL_SHOCK | HardwareError.OVERHEATING
    reboot_count: int = 0                 # incremented by REBOOT: clears latched errors


@dataclass(frozen=True)
class ServoState:
    """What a servo measures and reports. SI units."""

    present_position: float = 3.141592653589793  # rad, present-position coordinate
    present_velocity: float = 0.0          # rad/s
    present_current: float = 0.0           # A (signed)
    present_pwm: float = 0.0               # fraction of full duty, -1..1
    moving: bool = False
    moving_status: MovingStatus = MovingStatus(0)
    input_voltage: float = 12.0            # V
    temperature: float = 25.0              # deg C
    hardware_error: HardwareError = HardwareError(0)
    torque_enabled: bool = False           # false once a shutdown error switched it off
    position_trajectory: float = 3.141592653589793  # rad, profile output
    velocity_trajectory: float = 0.0       # rad/s, profile output
    # the command's reboot_count the physics had applied: a state measured before the
    # servo's latest REBOOT reached the physics says so (its errors are not yet cleared)
    reboot_count: int = 0


@dataclass(frozen=True)
class ContactState:
    """The feet as the contact hub senses them.

    ``mask`` has bit k set while foot k (the robot spec's hub bit) is in contact;
    ``touchdowns[k]`` counts its off-to-on transitions since start (wrapping is the
    device's business).
    """

    mask: int = 0
    touchdowns: tuple[int, ...] = ()
