"""The physics and the on-board firmware of Dynamixel X-series servos, vectorised.

One ``ServoBank`` simulates every servo of a robot with numpy arrays (no per-servo Python
in the per-step path). It is the servo's own firmware as the ROBOTIS e-manual describes
it (X-series control table pages, e.g. https://emanual.robotis.com/docs/en/dxl/x/xl430-w250/
and .../xl330-m288/):

- the profile generator ("What is the Profile"): step, rectangular, triangular and
  trapezoidal velocity profiles; velocity-based (Profile Velocity = max velocity,
  Profile Acceleration = acceleration; t1 = 64*PV/PA, i.e. v/a) or time-based (Profile
  Velocity = total time t3, Profile Acceleration = acceleration time t1 <= t3/2);
- the controllers of the e-manual block diagrams ("Position PID Gain(80, 82, 84),
  Feedforward 1st/2nd Gains(88, 90)", "Velocity PI Gain(76, 78)"): PID on position error
  in pulses with KPP = P/128, KPI = I/65536, KPD = D/16, feedforward KFF = FF/4, output
  in PWM counts (885 = 100 %); velocity PI in 0.229 rpm units, KVP = P/128,
  KVI = I/65536; in Current-based Position mode the PID output is desired current,
  limited by Goal Current, then a current controller; Goal PWM and PWM Limit cap the
  output in every mode;
- protection: Overload (torque saturated for ``overload_time``) and Overheating raise
  Hardware Error Status bits and switch torque off when enabled in Shutdown, latched
  until ``ServoCommand.reboot_count`` changes.

The motor is a DC motor behind a gearbox, referred to the output shaft: at duty ``u`` and
speed ``w`` it gives ``T = b*(u*w_ideal - w)`` (back-EMF line through the e-manual's stall
torque and no-load speed), current ``T/Kt``, minus gear friction (Coulomb + viscous).

How it is applied (docs/physics.md has the measurement that chose it): each step the
bank solves for the speed at which the whole actuator torque curve (controller, PWM and
current limits, back-EMF, friction) balances to zero, and hands the engine that speed as
a VELOCITY_CONTROL target with the curve's torque at the present speed as the force
limit. The engine's implicit velocity constraint then never overshoots the balance speed,
so stiff back-EMF damping and D gains stay stable at a 2 ms step, where explicit torque
control diverges for light links.

Positions here are in the servo's present-position coordinate (rad); the bank takes the
servo's *shaft* angle (normal mode, no homing) and applies Drive Mode reverse and Homing
Offset itself.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Sequence

import numpy as np

from firmware_bridge.errors import SpecError
from firmware_bridge.servo_io import (
    HardwareError,
    MovingStatus,
    OperatingMode,
    ServoCommand,
    ServoState,
)
from firmware_bridge.specfile import SpecReader

TWO_PI = 2.0 * math.pi
PWM_FULL = 885.0                        # PWM counts for 100 % duty (PWM Limit(36) max)
VELOCITY_UNIT = 0.229 * TWO_PI / 60.0   # rad/s per 0.229 rpm count
MAX_JOINT_SPEED = 50.0                  # rad/s, clamp on velocity targets (engine limit 100)
BIG = 1e9                               # "infinite" profile/current limits, kept finite (no nan)

_DATA = Path(__file__).with_name("data") / "servo_models.toml"

_MODE_CURRENT = int(OperatingMode.CURRENT)
_MODE_VELOCITY = int(OperatingMode.VELOCITY)
_MODE_POSITION = int(OperatingMode.POSITION)
_MODE_EXTENDED = int(OperatingMode.EXTENDED_POSITION)
_MODE_CBP = int(OperatingMode.CURRENT_BASED_POSITION)
_MODE_PWM = int(OperatingMode.PWM)
_POSITION_MODES = (_MODE_POSITION, _MODE_EXTENDED, _MODE_CBP)


@dataclass(frozen=True)
class MotorModel:
    """Motor, gearbox and firmware constants of one servo model. SI units.

    Rated values come from the e-manual (``bench/data/servo_models.toml`` cites the
    pages); the friction, thermal and threshold values are estimates.
    """

    name: str
    supply_voltage: float           # V
    stall_torque: float             # N.m at supply_voltage
    stall_current: float            # A
    no_load_speed: float            # rad/s at supply_voltage (measured, with friction)
    gear_ratio: float
    resolution: int = 4096          # pulse/rev
    current_sensing: bool = False
    current_unit: float = 0.001     # A per current count (Current-based Position PID units)
    current_limit: float = 0.0      # A, Current Limit(38) maximum (0: no current sensing)
    temperature_limit: float = 72.0  # deg C
    coulomb_friction: float = 0.05  # fraction of stall torque
    viscous_friction: float = 0.02  # fraction of stall torque at no-load speed
    overload_time: float = 1.5      # s
    overload_fraction: float = 0.95
    thermal_resistance: float = 10.0      # K/W
    thermal_time_constant: float = 300.0  # s
    ambient_temperature: float = 25.0     # deg C
    in_position_threshold: int = 20       # pulse
    following_error_threshold: int = 256  # pulse
    control_period: float = 0.001         # s
    rotor_inertia: float = 1e-8           # kg m^2, motor side (estimate)

    @property
    def ideal_speed(self) -> float:
        """No-load speed without gear friction (rad/s): where the back-EMF line crosses 0."""
        return self.no_load_speed / (1.0 - self.coulomb_friction - self.viscous_friction)

    @property
    def emf_damping(self) -> float:
        """Slope b of the torque-speed line, N.m per rad/s (stall torque / ideal speed)."""
        return self.stall_torque / self.ideal_speed

    @property
    def reflected_inertia(self) -> float:
        """Rotor inertia seen at the output shaft, kg m^2 (rotor_inertia * gear_ratio^2)."""
        return self.rotor_inertia * self.gear_ratio ** 2

    @property
    def torque_constant(self) -> float:
        """Output-referred torque per ampere, N.m/A."""
        return self.stall_torque / self.stall_current

    @property
    def resistance(self) -> float:
        """Winding resistance, ohm (supply voltage / stall current)."""
        return self.supply_voltage / self.stall_current

    @property
    def coulomb_torque(self) -> float:
        return self.coulomb_friction * self.stall_torque

    @property
    def viscous_coefficient(self) -> float:
        """Gear viscous friction, N.m per rad/s."""
        return self.viscous_friction * self.stall_torque / self.no_load_speed


def load_servo_models(path: str | Path | None = None) -> dict[str, MotorModel]:
    """Read the per-model motor table (default ``bench/data/servo_models.toml``).

    Raises:
        SpecError: a field is missing, mistyped or out of range (the error names it).
    """
    r = SpecReader.from_file(path or _DATA)
    d = r.table("defaults")
    defaults = dict(
        resolution=d.int("resolution", lo=2),
        coulomb_friction=d.float("coulomb_friction", lo=0.0, hi=0.5),
        viscous_friction=d.float("viscous_friction", lo=0.0, hi=0.5, lo_open=True),
        overload_time=d.float("overload_time", lo=0.0, lo_open=True),
        overload_fraction=d.float("overload_fraction", lo=0.0, hi=1.0, lo_open=True),
        thermal_resistance=d.float("thermal_resistance", lo=0.0, lo_open=True),
        thermal_time_constant=d.float("thermal_time_constant", lo=0.0, lo_open=True),
        ambient_temperature=d.float("ambient_temperature", lo=-40.0, hi=100.0),
        in_position_threshold=d.int("in_position_threshold", lo=0),
        following_error_threshold=d.int("following_error_threshold", lo=0),
        control_period=d.float("control_period", lo=0.0, lo_open=True),
        rotor_inertia=d.float("rotor_inertia", lo=0.0),
    )
    d.finish()
    models: dict[str, MotorModel] = {}
    table = r.table("models")
    for name in list(table.data):
        m = table.table(name)
        kw = dict(defaults)
        for key, value in defaults.items():  # per-model overrides of the estimates
            if m.has(key):
                kw[key] = m.int(key) if isinstance(value, int) else m.float(key)
        sensing = m.bool("current_sensing")
        models[name] = MotorModel(
            name=name,
            supply_voltage=m.float("supply_voltage", lo=0.0, lo_open=True),
            stall_torque=m.float("stall_torque", lo=0.0, lo_open=True),
            stall_current=m.float("stall_current", lo=0.0, lo_open=True),
            no_load_speed=m.float("no_load_speed", lo=0.0, lo_open=True) * TWO_PI / 60.0,
            gear_ratio=m.float("gear_ratio", lo=1.0),
            current_sensing=sensing,
            current_unit=m.float("current_unit", lo=0.0, lo_open=True) if sensing else 0.001,
            current_limit=m.float("current_limit", lo=0.0, lo_open=True) if sensing else 0.0,
            temperature_limit=m.float("temperature_limit", lo=0.0, hi=150.0),
            **kw,
        )
        if kw["coulomb_friction"] + kw["viscous_friction"] >= 0.5:
            raise m.fail("coulomb_friction", "friction fractions must sum to less than 0.5")
        m.finish()
    table.finish()
    r.finish()
    return models


# every ServoCommand field but the goal position: a command equal to the last one in all
# of these is a goal-only change (set_command's fast path)
_SETTING_FIELDS = tuple(f.name for f in fields(ServoCommand) if f.name != "goal_position")
_settings = operator.attrgetter(*_SETTING_FIELDS)   # one C call, not 20 getattr


def _only_goal_changed(old: ServoCommand, new: ServoCommand) -> bool:
    return _settings(old) == _settings(new)


def _profile_type(vmax: float, accel: float, distance: float) -> MovingStatus:
    if vmax >= BIG:
        return MovingStatus(0)
    if accel >= BIG:
        return MovingStatus.PROFILE_RECTANGULAR
    if distance <= vmax * vmax / accel * (1 + 1e-9):   # no cruise phase
        return MovingStatus.PROFILE_TRIANGULAR
    return MovingStatus.PROFILE_TRAPEZOIDAL


class ServoBank:
    """All servos of a robot, simulated together.

    Args:
        models: the motor model of each servo, in bank order.
        dt: the period (s) at which ``step`` is called (the servo update period).

    Per update, call ``step(shaft_angle, shaft_speed)`` with the servos' shaft angles and
    speeds (rad, rad/s, servo frame, before Drive Mode and Homing Offset) as measured
    after the previous physics step; it updates the measured values and protection, runs
    the profile and controller, and returns ``(target_speed, max_torque)`` for the
    engine's velocity motors, again in shaft coordinates. Commands change only through
    ``set_command`` (call it when a device's ``command_version`` changed); everything a
    command implies is folded into per-servo arrays there, so ``step`` is a fixed, short
    sequence of numpy operations.
    """

    #: Slow checks (thermal model, overload timers) run every this many updates.
    SLOW_EVERY = 5

    def __init__(self, models: Sequence[MotorModel], dt: float):
        if dt <= 0:
            raise ValueError("dt must be positive")
        self.models = tuple(models)
        self.dt = float(dt)
        n = self.n = len(self.models)
        f = lambda attr: np.array([getattr(m, attr) for m in self.models], dtype=float)
        self._K = f("resolution") / TWO_PI               # pulse per rad
        self._Tc = f("control_period")
        self._b = f("emf_damping")
        self._wi = f("ideal_speed")
        self._kt = f("torque_constant")
        self._R = f("resistance")
        self._tc = f("coulomb_torque")
        self._bv = f("viscous_coefficient")
        self._volt = f("supply_voltage")
        self._ovl_time = f("overload_time")
        self._ovl_frac = f("overload_fraction")
        self._rth = f("thermal_resistance")
        self._tau_th = f("thermal_time_constant")
        self._amb = f("ambient_temperature")
        self._tlim = f("temperature_limit")
        self._inpos = f("in_position_threshold") / self._K
        self._follow = f("following_error_threshold") / self._K
        z = lambda: np.zeros(n)
        # per-command arrays, rebuilt by set_command only ("on" folded in)
        self._commands: list[ServoCommand | None] = [None] * n
        self._on = np.zeros(n, bool)
        self._sign = np.ones(n)          # Drive Mode reverse -> -1
        self._offset = np.full(n, 0.0)   # pi*(1 - sign) + homing
        self._homing = z()
        self._goal = np.full(n, math.pi)
        self._goal_vel = z()
        self._vmax = np.full(n, BIG)
        self._acc = np.full(n, BIG)
        self._posmode = np.zeros(n, bool)
        self._velmode = np.zeros(n, bool)
        self._mode = np.full(n, _MODE_POSITION)
        self._Kp, self._Ki, self._Kvel, self._Kff2, self._Kvi = z(), z(), z(), z(), z()
        self._sA = z()        # N.m per controller output count
        self._A0c = z()       # N.m, constant part of the drive line
        self._A1 = z()        # N.m per rad/s, slope of the drive line
        self._A1bv = np.ones(n)
        self._B0 = z()        # N.m, PWM-cap voltage line at zero speed
        self._B1 = z()        # N.m per rad/s, its slope (back-EMF)
        self._C0 = z()        # N.m, current cap (BIG in voltage modes)
        self._wbc = z()       # rad/s, the saturated lines' balance speed (magnitude)
        self._ovl_thr = np.full(n, BIG)
        self._integ_lim = np.full(n, BIG)
        self._shutdown = np.zeros(n, np.int64)
        self._moving_thr = z()
        self._ptype = np.zeros(n, np.int64)
        self._uses_integral = False
        self._uses_ff2 = False
        # dynamic state
        self._p = np.full(n, math.pi)        # present position (rad, present coordinate)
        self._v = z()
        self._pref = np.full(n, math.pi)
        self._vref = z()
        self._aref = z()
        self._active = np.zeros(n, bool)
        self._any_profile = False
        self._ip = z()                       # position error integral, rad*s
        self._iv = z()                       # velocity error integral, rad
        self._A0 = z()                       # N.m, drive line at zero speed (this update)
        self._A0_meas = z()                  # the line that acted during the last step
        self._ncap = z()                     # -min(B0, C0)
        self._cap = z()                      # min(B0, C0): torque available at zero speed
        self._nB0 = z()
        self._nC0 = z()
        self._temp = self._amb.copy()
        self._ovl_timer = z()
        self._hw = np.zeros(n, np.int64)
        self._reboots = np.zeros(n, np.int64)    # each command's reboot_count, as applied
        self._latched = np.zeros(n, bool)
        self._count = 0
        # faults (bench.faults): torque cap kept, encoder offset (rad), supply / nominal
        self._strength = np.ones(n)
        self._encoder = z()
        self._supply = np.ones(n)
        self._volt0 = self._volt.copy()
        for i in range(n):
            self.set_command(i, ServoCommand())

    # -- commands (per servo, only when the command changed) -----------------------------
    def set_command(self, i: int, cmd: ServoCommand) -> None:
        """Adopt servo ``i``'s new command; re-plans its profile if the goal changed."""
        old = self._commands[i]
        self._commands[i] = cmd
        self._snap = None
        if (old is not None and old is not cmd and _only_goal_changed(old, cmd)
                and bool(self._on[i]) == (cmd.torque_enabled and not self._latched[i])):
            # the common case at the control rate (a Sync Write of Goal Position):
            # everything but the goal is as before, so only the profile is re-planned
            mode = int(self._mode[i])
            on = bool(self._on[i])
            self._adopt_goal(i, cmd, old, mode, on, on, False)
            return
        m = self.models[i]
        if old is not None and cmd.reboot_count != old.reboot_count:
            self._latched[i] = False
            self._hw[i] = 0
            self._ovl_timer[i] = 0.0
        self._reboots[i] = cmd.reboot_count
        mode = int(cmd.operating_mode)
        on = bool(cmd.torque_enabled) and not self._latched[i]
        was_on = bool(self._on[i])
        mode_changed = old is None or int(self._mode[i]) != mode
        self._mode[i] = mode
        self._on[i] = on
        new_sign = -1.0 if cmd.reverse else 1.0
        homing = cmd.homing_offset + self._encoder[i]   # an encoder offset shifts it alike
        if new_sign != self._sign[i] or homing != self._homing[i]:
            # re-express the present position in the new coordinate
            shaft = math.pi + self._sign[i] * (self._p[i] - self._homing[i] - math.pi)
            self._p[i] = math.pi + new_sign * (shaft - math.pi) + homing
            self._v[i] *= new_sign * self._sign[i]
        self._sign[i] = new_sign
        self._homing[i] = homing
        self._offset[i] = math.pi * (1.0 - new_sign) + homing
        self._moving_thr[i] = cmd.moving_threshold
        self._shutdown[i] = int(cmd.shutdown)

        # the motor's ideal speed goes with its supply voltage (a sag slows and weakens it)
        K, Tc, b, wi, kt = (self._K[i], self._Tc[i], self._b[i], self._wi[i] * self._supply[i],
                            self._kt[i])
        tc, bv = self._tc[i], self._bv[i]
        u_cap = min(cmd.pwm_limit, 1.0)
        if mode != _MODE_PWM:
            u_cap = min(u_cap, abs(cmd.goal_pwm))  # Goal PWM limits the output in all modes
        if m.current_sensing:
            i_limit = cmd.current_limit if cmd.current_limit > 0 else m.current_limit
        else:
            i_limit = m.stall_current
        i_cap = min(abs(cmd.goal_current), i_limit)
        g = cmd.gains
        posmode = mode in _POSITION_MODES
        velmode = mode == _MODE_VELOCITY
        self._posmode[i], self._velmode[i] = posmode, velmode
        Kp = Ki = Kvel = Kff2 = Kvi = kw = 0.0
        if posmode:
            Kp = g.position_p / 128.0 * K                 # counts per rad
            Ki = g.position_i / 65536.0 * K / Tc          # counts per rad*s
            Kd = g.position_d / 16.0 * K * Tc             # counts per rad/s
            Kvel = Kd + g.feedforward_1st / 4.0 * K * Tc
            Kff2 = g.feedforward_2nd / 4.0 * K * Tc * Tc  # counts per rad/s^2
            kw = Kd
        elif velmode:
            Kvel = g.velocity_p / 128.0 / VELOCITY_UNIT
            Kvi = g.velocity_i / 65536.0 / VELOCITY_UNIT / Tc
            kw = Kvel
        self._Kp[i], self._Ki[i], self._Kvel[i], self._Kff2[i], self._Kvi[i] = Kp, Ki, Kvel, Kff2, Kvi
        self._uses_integral = bool((self._Ki != 0).any() or (self._Kvi != 0).any())
        self._uses_ff2 = bool((self._Kff2 != 0).any())
        if mode == _MODE_CBP:
            sA, A1c, C0 = kt * m.current_unit, 0.0, kt * i_cap
            lim_counts = i_cap / m.current_unit
        elif mode == _MODE_CURRENT:
            sA, A1c, C0, lim_counts = 0.0, 0.0, kt * i_cap, 0.0
        else:
            sA, A1c, C0 = b * wi / PWM_FULL, b, BIG
            lim_counts = u_cap * PWM_FULL
        if mode == _MODE_PWM:
            A0c = b * wi * max(-u_cap, min(u_cap, cmd.goal_pwm))
        elif mode == _MODE_CURRENT:
            A0c = kt * max(-i_cap, min(i_cap, cmd.goal_current))
        else:
            A0c = 0.0
        k = 1.0 if on else 0.0
        self._sA[i], self._A0c[i] = sA * k, A0c * k
        self._A1[i] = (sA * kw + A1c) * k
        self._A1bv[i] = self._A1[i] + bv
        cut = k * self._strength[i]      # a weakened joint: its torque caps cut
        self._B0[i], self._B1[i], self._C0[i] = b * wi * u_cap * cut, b * k, C0 * cut
        self._nB0[i], self._nC0[i] = -self._B0[i], -self._C0[i]
        self._cap[i] = min(self._B0[i], self._C0[i])
        self._ncap[i] = -self._cap[i]
        self._wbc[i] = min((self._B0[i] - tc) / (self._B1[i] + bv), (self._C0[i] - tc) / bv,
                           MAX_JOINT_SPEED)
        avail = min(self._B0[i], self._C0[i])
        self._ovl_thr[i] = m.overload_fraction * avail if on and avail > 0 else BIG
        # anti-windup: the integral alone may not exceed the output limit
        ki = Ki if posmode else Kvi
        self._integ_lim[i] = lim_counts / ki if ki > 0 else BIG
        if velmode:
            vl = cmd.velocity_limit if cmd.velocity_limit > 0 else BIG
            self._goal_vel[i] = max(-vl, min(vl, cmd.goal_velocity))
        else:
            self._goal_vel[i] = 0.0

        if mode_changed or not on:
            self._ip[i] = self._iv[i] = 0.0
        self._adopt_goal(i, cmd, old, mode, on, was_on, mode_changed)

    def _adopt_goal(self, i: int, cmd: ServoCommand, old: ServoCommand | None, mode: int,
                    on: bool, was_on: bool, mode_changed: bool) -> None:
        """The goal part of ``set_command``: clamp the goal, re-plan the profile."""
        posmode, velmode = bool(self._posmode[i]), bool(self._velmode[i])
        goal = cmd.goal_position
        if mode == _MODE_POSITION:
            goal = max(cmd.min_position, min(cmd.max_position, goal))
        replan = (not was_on or mode_changed or goal != self._goal[i] or old is None
                  or cmd.profile_velocity != old.profile_velocity
                  or cmd.profile_acceleration != old.profile_acceleration
                  or cmd.time_based_profile != old.time_based_profile)
        self._goal[i] = goal
        if not on or not (posmode or velmode):
            self._active[i] = False
            self._pref[i], self._vref[i] = self._p[i], 0.0
            self._ptype[i] = 0
        elif velmode:
            self._acc[i] = cmd.profile_acceleration if cmd.profile_acceleration > 0 else BIG
            if mode_changed or not was_on:
                self._vref[i] = 0.0
            self._pref[i] = self._p[i]
            self._active[i] = False
            self._ptype[i] = int(MovingStatus.PROFILE_TRAPEZOIDAL) if self._acc[i] < BIG else 0
        elif replan:
            if not self._active[i] or not was_on or mode_changed:
                self._pref[i], self._vref[i] = self._p[i], 0.0   # a new profile starts at rest
            distance = abs(goal - self._pref[i])
            pv, pa = cmd.profile_velocity, cmd.profile_acceleration
            if cmd.time_based_profile:
                t3 = pv
                t1 = min(pa, t3 / 2.0)
                if t3 <= 0 or distance == 0:
                    vmax, acc = BIG, BIG
                elif t1 <= 0:
                    vmax, acc = distance / t3, BIG
                else:
                    vmax = distance / (t3 - t1)
                    acc = vmax / t1
            else:
                vmax = pv if pv > 0 else BIG
                acc = pa if pa > 0 and pv > 0 else BIG   # Profile Velocity 0: step
            self._vmax[i], self._acc[i] = vmax, acc
            self._ptype[i] = int(_profile_type(vmax, acc, distance))
            if vmax >= BIG:                               # step: the trajectory jumps
                self._pref[i], self._vref[i], self._active[i] = goal, 0.0, False
            else:
                self._active[i] = True
        self._any_profile = None        # worked out at the next step (one per update)

    # -- the per-update path (vectorised) ------------------------------------------------
    def step(self, shaft_angle: np.ndarray, shaft_speed: np.ndarray):
        """Measure, protect, run profiles and controllers; return the motor demand.

        Args:
            shaft_angle: (n,) rad, servo shaft angle (normal direction, no homing).
            shaft_speed: (n,) rad/s.

        Returns:
            ``(target_speed, max_torque)``, each (n,): the shaft speed (rad/s) where the
            actuator's torque curve balances, and the torque magnitude (N.m) it applies
            at the present speed.
        """
        dt = self.dt
        self._snap = None              # measured values change: states are rebuilt on demand
        s = self._sign
        p = s * shaft_angle
        p += self._offset
        v = s * shaft_speed
        self._p, self._v = p, v
        self._A0_meas = self._A0      # the drive line that acted during the last step
        self._count += 1
        if self._count % self.SLOW_EVERY == 0:
            self._slow_checks(dt * self.SLOW_EVERY)
        if self._any_profile is None:
            self._any_profile = bool(self._active.any() or (self._velmode & self._on).any())
        if self._any_profile:
            self._run_profiles(p)
        # controller: output counts = raw0 - kw*speed (the D / velocity-P term is folded
        # into the slope A1 so the engine treats it implicitly)
        e = self._pref - p
        raw0 = self._Kp * e
        raw0 += self._Kvel * self._vref
        if self._uses_integral:
            pm, vm = self._posmode & self._on, self._velmode & self._on
            self._ip = np.clip(self._ip + e * (dt * pm), -self._integ_lim, self._integ_lim)
            self._iv = np.clip(self._iv + (self._vref - v) * (dt * vm), -self._integ_lim,
                               self._integ_lim)
            raw0 += self._Ki * self._ip + self._Kvi * self._iv
        if self._uses_ff2:
            raw0 += self._Kff2 * self._aref
        A0 = raw0 * self._sA
        A0 += self._A0c
        self._A0 = A0
        # balance speed of the torque curve (along the drive's sign sg; <= 0 means
        # friction holds), and the torque available at the present speed
        tc = self._tc
        T0 = np.minimum(np.maximum(A0, self._ncap), self._cap)
        sg = np.sign(T0)
        w = sg * A0
        w -= tc
        w /= self._A1bv
        w = np.minimum(w, self._wbc)
        hold = np.abs(T0) <= tc
        hold |= w <= 0.0
        target = sg * w
        target[hold] = 0.0
        # The force limit is the curve's torque at the present speed. The engine clamps
        # symmetrically, so Coulomb friction is counted on the resisting side: stiction
        # holds a load up to |T| + friction, as the gearbox does; a joint accelerating the
        # drive's way under load gets up to 2x friction too much. (Taking the friction's
        # sign from the measured speed instead chatters at standstill: docs/physics.md.)
        force = self._line_torque(A0, v)
        force -= self._bv * v
        force = np.abs(force)
        force += tc
        target *= s
        return target, force

    def _line_torque(self, A0: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Motor torque (N.m) of the drive line ``A0`` at output speed ``w`` (rad/s)."""
        lin = A0 - self._A1 * w
        lin = np.minimum(np.maximum(lin, self._nC0), self._C0)
        B1w = self._B1 * w
        return np.minimum(np.maximum(lin, self._nB0 - B1w), self._B0 - B1w)

    def _measured_torque(self) -> np.ndarray:
        """Motor torque (N.m) at the present speed, of the line that acted on it."""
        return self._line_torque(self._A0_meas, self._v)

    def _run_profiles(self, p: np.ndarray) -> None:
        """Advance the profile generators one update: an online trapezoid, exact at the
        update instants while accelerating, cruising and decelerating (the switch to the
        stopping curve v = sqrt(2 a d) and the arrival fall within one update)."""
        dt = self.dt
        on = self._on
        pm = self._posmode & on
        r = self._goal - self._pref
        d = np.sign(r)
        dist = np.abs(r)
        u = self._vref * d
        acc = self._acc
        # the stopping curve, taken at the distance left *after* this update, so that on
        # the curve the speed falls by exactly a*dt per update
        adt = acc * dt
        disc = adt * adt + 8.0 * acc * dist - 4.0 * adt * u
        u_curve = 0.5 * (np.sqrt(np.maximum(disc, 0.0)) - adt)
        u_new = np.minimum(np.minimum(u + adt, self._vmax), u_curve)
        travel = np.where(acc >= BIG, u_new * dt, 0.5 * (u + u_new) * dt)
        arrive = (travel >= dist) | (u_new <= 0.0) & (u >= 0.0)
        pref_pos = np.where(arrive, self._goal, self._pref + d * travel)
        vref_pos = np.where(arrive, 0.0, d * u_new)
        vm = self._velmode & on
        vref_vel = self._vref + np.clip(self._goal_vel - self._vref, -acc * dt, acc * dt)
        vref_new = np.where(pm, vref_pos, np.where(vm, vref_vel, 0.0))
        self._aref = (vref_new - self._vref) / dt
        self._vref = vref_new
        self._pref = np.where(pm, pref_pos, p)
        self._active = pm & ~arrive
        self._any_profile = bool(self._active.any() or vm.any())

    def _slow_checks(self, dt: float) -> None:
        """Thermal model and overload timers, at a fraction of the update rate."""
        torque = self._measured_torque()
        current = torque / self._kt
        heat = current * current * self._R * self._rth
        self._temp = self._temp + dt * (heat - (self._temp - self._amb)) / self._tau_th
        saturated = np.abs(torque) >= self._ovl_thr
        self._ovl_timer = np.where(saturated, self._ovl_timer + dt, 0.0)
        new_err = np.where(self._ovl_timer >= self._ovl_time, int(HardwareError.OVERLOAD), 0)
        new_err |= np.where(self._temp > self._tlim, int(HardwareError.OVERHEATING), 0)
        if new_err.any():
            self._hw |= new_err
            trip = ((self._hw & self._shutdown) != 0) & ~self._latched
            for i in np.flatnonzero(trip):   # rare: rebuild that servo's arrays torque-off
                self._latched[i] = True
                self.set_command(int(i), self._commands[i])

    # -- faults (bench.faults) ---------------------------------------------------------
    def inject_error(self, i: int, bits: int) -> None:
        """Servo ``i`` detects Hardware Error ``bits``: set in its status until a reboot;
        a bit in its Shutdown switches torque off, latched (e-manual, Shutdown(63))."""
        self._hw[i] |= int(bits)
        if self._hw[i] & self._shutdown[i] and not self._latched[i]:
            self._latched[i] = True
            self.set_command(i, self._commands[i])
        self._snap = None

    def set_fault_state(self, i: int, strength: float | None = None,
                        encoder_offset: float | None = None,
                        supply: float | None = None) -> None:
        """Servo ``i``'s faulted hardware: the fraction of its torque caps left
        (``strength``, 1 healthy, 0 stalled), an encoder offset (rad, added to what it
        measures and controls on), its supply voltage over the nominal (``supply``)."""
        if strength is not None:
            self._strength[i] = strength
        if encoder_offset is not None:
            self._encoder[i] = encoder_offset
        if supply is not None:
            self._supply[i] = supply
            self._volt[i] = self._volt0[i] * supply
        self.set_command(i, self._commands[i])

    # -- measured values --------------------------------------------------------------
    @property
    def sign(self) -> np.ndarray:
        """Per servo, -1 where Drive Mode reverse is set, else +1."""
        return self._sign.copy()

    def to_shaft(self, positions: np.ndarray) -> np.ndarray:
        """Present-position coordinates -> shaft angles (undo Homing Offset, reverse)."""
        return (positions - self._offset) * self._sign

    def present_positions(self) -> np.ndarray:
        """Present positions (rad, present-position coordinate), bank order."""
        return self._p.copy()

    def present_velocities(self) -> np.ndarray:
        """Present velocities (rad/s, present-position coordinate), bank order."""
        return self._v.copy()

    def present_currents(self) -> np.ndarray:
        """Present currents (A, signed like the present-position coordinate)."""
        return self._measured_torque() / self._kt

    def torques(self) -> tuple[np.ndarray, np.ndarray]:
        """``(demand, delivered)`` (N.m, present-position coordinate) at the speed the
        latest update measured:
        what the controller's drive line asks for with no limit, and what the motor
        gives after the PWM (back-EMF) and current limits. They differ where a limit
        binds."""
        demand = self._A0 - self._A1 * self._v     # the line of the latest update
        return demand, self._line_torque(self._A0, self._v)

    def goal_positions(self) -> np.ndarray:
        """Goal positions in effect (rad, present-position coordinate, after limits)."""
        return self._goal.copy()

    def state_columns(self) -> tuple[np.ndarray, ...]:
        """Every servo's measured values, vectorised: one array per ``ServoState`` field,
        in field order (what ``state`` builds from, and what a bus in another process
        is sent through ``firmware_bridge.shared_io``)."""
        v, p, on, active = self._v, self._p, self._on, self._active
        lin = np.maximum(-self._C0, np.minimum(self._C0, self._A0_meas - self._A1 * v))
        B1w = self._B1 * v
        T = np.maximum(-self._B0 - B1w, np.minimum(self._B0 - B1w, lin))
        status = self._ptype.copy()
        status |= np.where(active, int(MovingStatus.PROFILE_ONGOING), 0)
        posmode_on = self._posmode & on
        status |= np.where(posmode_on & (np.abs(self._goal - p) <= self._inpos) & ~active,
                           int(MovingStatus.IN_POSITION), 0)
        status |= np.where(posmode_on & (np.abs(self._pref - p) > self._follow),
                           int(MovingStatus.FOLLOWING_ERROR), 0)
        pwm = np.where(on, np.clip((T / self._b + v) / self._wi, -1.0, 1.0), 0.0)
        moving = (np.abs(v) > self._moving_thr) | active
        return (p, v, T / self._kt, pwm, moving, status, self._volt, self._temp, self._hw, on,
                self._pref, self._vref, self._reboots)

    def _snapshot(self) -> list:
        """``state_columns`` once per update and only when the bus asks: per servo a
        ready ``ServoState`` slot (None until built) and the columns as Python lists."""
        self._snap = [[None] * self.n] + [c.tolist() for c in self.state_columns()]
        return self._snap

    def state(self, i: int) -> ServoState:
        """Servo ``i``'s latest measured values as the bus reads them (built on demand,
        once per update)."""
        snap = self._snap if self._snap is not None else self._snapshot()
        st = snap[0][i]
        if st is None:
            st = snap[0][i] = ServoState(
                present_position=snap[1][i], present_velocity=snap[2][i],
                present_current=snap[3][i], present_pwm=snap[4][i], moving=snap[5][i],
                moving_status=MovingStatus(snap[6][i]), input_voltage=snap[7][i],
                temperature=snap[8][i], hardware_error=HardwareError(snap[9][i]),
                torque_enabled=snap[10][i], position_trajectory=snap[11][i],
                velocity_trajectory=snap[12][i], reboot_count=int(snap[13][i]))
        return st

    def state_source(self, i: int):
        """A cheap callable returning ``state(i)``, for a device's ``state_source``."""
        return lambda: self.state(i)
