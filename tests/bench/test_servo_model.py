"""The servo model on a one-joint rig, against analytic expectations.

The rig is one arm on one revolute joint of a fixed base, written as a URDF into the
test's tmp folder, driven exactly as the World drives a robot (ServoBank -> Engine
velocity motors). Expectations come from the e-manual's formulas (profile times
t1 = v/a, t2 = distance/v, t3 = t1 + t2; time-based t3 = Profile Velocity; P-only
steady state from KPP/128 and the PWM scale 885) and from statics and the motor model's
own constants, never from a recorded run.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pybullet as p
import pytest

from bench.engine import Engine
from bench.servo_model import PWM_FULL, MotorModel, ServoBank, load_servo_models
from firmware_bridge.errors import SpecError
from firmware_bridge.servo_io import (HardwareError, MovingStatus, OperatingMode,
                                      ServoCommand, ServoGains)

DT = 0.002
G = 9.81
ARM_MASS, ARM_R = 0.05, 0.08      # kg, m: point-like mass at the arm's end


def rig_urdf(path, axis: str, limit: float, mass: float) -> str:
    text = f"""<?xml version="1.0"?>
<robot name="rig">
  <link name="base"><inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <link name="arm">
    <inertial><origin xyz="{ARM_R} 0 0"/><mass value="{mass}"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="j" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="{axis}"/>
    <limit lower="{-limit}" upper="{limit}" effort="10" velocity="100"/></joint>
</robot>"""
    f = path / f"rig_{axis.replace(' ', '')}_{limit}_{mass}.urdf"
    f.write_text(text)
    return str(f)


class Rig:
    """One servo on one arm. ``axis="0 1 0"``: gravity loads the arm (0 rad is
    horizontal, and its weight turns it toward positive angles); ``axis="0 0 1"``: no
    gravity load."""

    def __init__(self, tmp_path, model: MotorModel, axis="0 0 1", limit=1000.0,
                 mass=ARM_MASS, armature=True):
        self.c = p.connect(p.DIRECT)
        p.setPhysicsEngineParameter(fixedTimeStep=DT, numSolverIterations=50,
                                    deterministicOverlappingPairs=1, physicsClientId=self.c)
        p.setGravity(0, 0, -G, physicsClientId=self.c)
        body = p.loadURDF(rig_urdf(tmp_path, axis, limit, mass), useFixedBase=True,
                          flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=self.c)
        self.engine = Engine(self.c, body, ["j"])
        self.engine.disable_default_motors()
        self.J = mass * ARM_R ** 2 + 1e-6 + (model.reflected_inertia if armature else 0.0)
        self.load = mass * G * ARM_R            # N.m of weight at the horizontal
        if armature:
            self.engine.add_axis_inertia([model.reflected_inertia])
        self.model = model
        self.bank = ServoBank([model], DT)
        self.t = 0.0

    def command(self, **kw) -> None:
        self.bank.set_command(0, ServoCommand(**kw))

    def step(self, n=1) -> None:
        for _ in range(n):
            q, qd = self.engine.joint_states()
            target, force = self.bank.step(q + math.pi, qd)  # zero 2048 = pi, direction +1
            self.engine.drive(target, force)
            p.stepSimulation(physicsClientId=self.c)
            self.t += DT

    def angle(self) -> float:
        return float(self.engine.joint_states()[0][0])

    def state(self):
        return self.bank.state(0)

    def close(self):
        p.disconnect(self.c)


@pytest.fixture
def models():
    return load_servo_models()


@pytest.fixture
def quiet_xc330(models):
    """XC330 constants with almost no gear friction, for sharp analytic checks."""
    return dataclasses.replace(models["XC330-M288-T"], coulomb_friction=0.002,
                               viscous_friction=0.002)


ON = dict(torque_enabled=True, goal_pwm=1.0)


def run_until(rig, predicate, t_max):
    while rig.t < t_max:
        rig.step()
        if predicate():
            return rig.t
    return None


# -- data -------------------------------------------------------------------------------
def test_models_table_has_the_required_models_with_emanual_ratings(models):
    for name in ("XL430-W250-T", "XC330-M288-T", "XL330-M288-T", "XM430-W350-T",
                 "2XL430-W250-T"):
        assert name in models
    xl430 = models["XL430-W250-T"]
    # e-manual: 1.4 N.m at 11.1 V, 1.3 A -> 1.077 N.m/A; 57 rpm
    assert xl430.torque_constant == pytest.approx(1.077, abs=0.001)
    assert xl430.no_load_speed == pytest.approx(57 * 2 * math.pi / 60)
    # the back-EMF line passes through the stall point and, net of friction, the no-load speed
    m = xl430
    net_at_no_load = m.emf_damping * (m.ideal_speed - m.no_load_speed)
    assert net_at_no_load == pytest.approx(m.coulomb_torque + m.viscous_coefficient * m.no_load_speed)


def test_a_bad_models_table_names_the_field(tmp_path):
    bad = tmp_path / "m.toml"
    text = (load_servo_models.__globals__["_DATA"]).read_text()
    bad.write_text(text.replace("stall_torque = 0.93", "stall_torque = -1"))
    with pytest.raises(SpecError, match=r'models\.XC330-M288-T\.stall_torque'):
        load_servo_models(bad)


# -- profiles ---------------------------------------------------------------------------
@pytest.mark.parametrize("distance, vmax, acc, kind", [
    (1.0, 2.0, 8.0, MovingStatus.PROFILE_TRAPEZOIDAL),   # t1 = 0.25, t3 = 0.75
    (0.2, 2.0, 8.0, MovingStatus.PROFILE_TRIANGULAR),    # peak never reached
])
def test_velocity_based_profile_reaches_goal_at_emanual_time(tmp_path, quiet_xc330,
                                                             distance, vmax, acc, kind):
    rig = Rig(tmp_path, quiet_xc330)
    try:
        rig.step(5)
        start = rig.state().present_position
        goal = start + distance
        rig.command(**ON, goal_position=goal, profile_velocity=vmax, profile_acceleration=acc)
        t0 = rig.t
        if kind == MovingStatus.PROFILE_TRAPEZOIDAL:
            t3 = vmax / acc + distance / vmax            # e-manual t1 + t2
        else:
            t3 = 2 * math.sqrt(distance / acc)
        assert rig.state().moving_status & (3 << 4) == kind
        # mid-acceleration the trajectory is the parabola a t^2 / 2
        rig.step(int(round(0.1 / DT)))
        assert rig.state().position_trajectory - start == pytest.approx(0.5 * acc * 0.1 ** 2, rel=1e-6)
        arrived = run_until(rig, lambda: rig.state().position_trajectory == goal, t0 + 2 * t3)
        assert arrived is not None and arrived - t0 == pytest.approx(t3, abs=2 * DT)
        assert not rig.state().moving_status & MovingStatus.PROFILE_ONGOING
        # the profile ends at rest: Velocity Trajectory reads 0 at the goal (found by
        # mutation testing: the reference speed on arrival went unread)
        rig.step(2)
        assert rig.state().velocity_trajectory == 0.0
        # the servo itself follows: within 1 degree of the goal soon after, and in position
        rig.step(int(round(0.3 / DT)))
        st = rig.state()
        assert abs(st.present_position - goal) < math.radians(1)
        assert st.moving_status & MovingStatus.IN_POSITION
    finally:
        rig.close()


def test_time_based_profile_takes_profile_velocity_seconds(tmp_path, quiet_xc330):
    rig = Rig(tmp_path, quiet_xc330)
    try:
        rig.step(5)
        goal = rig.state().present_position - 0.8
        # Profile Acceleration above half of Profile Velocity is clamped to t3/2
        rig.command(**ON, goal_position=goal, time_based_profile=True,
                    profile_velocity=0.6, profile_acceleration=0.5)
        t0 = rig.t
        arrived = run_until(rig, lambda: rig.state().position_trajectory == goal, t0 + 2.0)
        assert arrived - t0 == pytest.approx(0.6, abs=2 * DT)
        # t1 = t3/2: a triangle whose peak speed is distance / (t3 - t1)
        assert rig.state().moving_status & (3 << 4) == MovingStatus.PROFILE_TRIANGULAR
    finally:
        rig.close()


# -- position control -------------------------------------------------------------------
def test_p_only_steady_state_error_matches_the_gain(tmp_path, quiet_xc330):
    """Holding the arm horizontal against gravity: the PWM the P term must supply is
    the load over the stall torque, so error = load * 885 / (stall * KPP/128 * 4096/2pi)."""
    m = quiet_xc330
    rig = Rig(tmp_path, m, axis="0 1 0")
    try:
        kpp = 800
        rig.command(**ON, goal_position=math.pi, gains=ServoGains(position_p=kpp, position_d=0,
                                                                  position_i=0))
        rig.step(int(round(2.0 / DT)))
        load = rig.load
        counts_per_rad = kpp / 128 * 4096 / (2 * math.pi)
        expected = load * PWM_FULL / (m.stall_torque * counts_per_rad)
        band = m.coulomb_torque * PWM_FULL / (m.stall_torque * counts_per_rad)
        error = abs(rig.angle())
        assert abs(error - expected) <= band + 0.02 * expected
        assert rig.state().present_velocity == pytest.approx(0.0, abs=1e-3)
    finally:
        rig.close()


def test_velocity_mode_ramps_at_profile_acceleration_and_settles(tmp_path, quiet_xc330):
    rig = Rig(tmp_path, quiet_xc330)
    try:
        rig.command(**ON, operating_mode=OperatingMode.VELOCITY, goal_velocity=3.0,
                    profile_acceleration=10.0)
        rig.step(int(round(0.1 / DT)))
        assert rig.state().velocity_trajectory == pytest.approx(1.0, abs=1e-9)  # 10 * 0.1
        rig.step(int(round(1.5 / DT)))
        assert rig.state().present_velocity == pytest.approx(3.0, rel=0.03)
    finally:
        rig.close()


def test_pwm_mode_free_speed_is_the_motor_curve(tmp_path, quiet_xc330):
    """At a constant duty with no load, the shaft runs where the back-EMF line meets the
    gear friction: u * w_ideal less the friction's share."""
    m = quiet_xc330
    rig = Rig(tmp_path, m)
    try:
        u = 0.5
        rig.command(torque_enabled=True, operating_mode=OperatingMode.PWM, goal_pwm=u)
        rig.step(int(round(0.5 / DT)))
        b, bv = m.emf_damping, m.viscous_coefficient
        expected = (b * u * m.ideal_speed - m.coulomb_torque) / (b + bv)
        assert rig.state().present_velocity == pytest.approx(expected, rel=0.01)
        assert rig.state().present_pwm == pytest.approx(u, abs=0.01)
    finally:
        rig.close()


def test_current_mode_holds_the_torque_kt_times_current(tmp_path, quiet_xc330):
    """Goal current whose torque Kt*I balances the arm's weight holds it; half sinks it."""
    m = quiet_xc330
    for factor, moves in ((1.0, False), (0.5, True)):
        rig = Rig(tmp_path, m, axis="0 1 0")
        try:
            current = -factor * rig.load / m.torque_constant    # weight turns it toward +
            rig.command(**ON, operating_mode=OperatingMode.CURRENT, goal_current=current)
            rig.step(int(round(0.3 / DT)))
            assert (rig.angle() > 0.05) == moves
            if not moves:
                assert rig.state().present_current == pytest.approx(current, rel=0.03)
        finally:
            rig.close()


# -- torque off, overload ---------------------------------------------------------------
def test_torque_off_is_backdrivable_and_slowed_by_gear_friction(tmp_path, models):
    m = models["XC330-M288-T"]
    rig = Rig(tmp_path, m, axis="0 1 0", mass=0.2)
    try:
        assert rig.load > m.coulomb_torque        # the weight beats the gear friction
        rig.command(torque_enabled=False)
        rig.step(25)                              # 50 ms from rest, still near horizontal
        t = rig.t
        fell = rig.angle()
        # net torque = weight - Coulomb friction, on the arm plus the reflected rotor
        expected = 0.5 * (rig.load - m.coulomb_torque) / rig.J * t ** 2
        frictionless = 0.5 * rig.load / rig.J * t ** 2
        assert fell == pytest.approx(expected, rel=0.1)
        assert fell < 0.9 * frictionless
        # torque off, the arm far from where it was: no Following Error (a position-mode
        # fault of a servo that drives, e-manual Moving Status bit 3)
        rig.step(250)
        assert abs(rig.angle()) > 0.5
        assert not rig.state().moving_status & MovingStatus.FOLLOWING_ERROR
    finally:
        rig.close()
    # a Coulomb friction above the load holds the arm where it is
    rig = Rig(tmp_path, m, axis="0 1 0", mass=0.2)
    sticky = dataclasses.replace(m, coulomb_friction=0.3, viscous_friction=0.01)
    assert sticky.coulomb_torque > rig.load
    rig.bank = ServoBank([sticky], DT)
    try:
        rig.command(torque_enabled=False)
        rig.step(250)
        assert abs(rig.angle()) < 1e-3
    finally:
        rig.close()


def test_blocked_joint_overloads_and_shuts_down_until_reboot(tmp_path, models):
    m = models["XL430-W250-T"]
    rig = Rig(tmp_path, m, limit=0.3)                     # joint stop at 0.3 rad
    try:
        cmd = dict(**ON, goal_position=math.pi + 1.0)     # beyond the stop
        rig.command(**cmd)
        rig.step(int(round((0.3 + 0.8 * m.overload_time) / DT)))
        assert rig.state().hardware_error == HardwareError(0)
        assert rig.state().torque_enabled
        rig.step(int(round(0.4 * m.overload_time / DT)))
        st = rig.state()
        assert st.hardware_error & HardwareError.OVERLOAD
        assert not st.torque_enabled and st.present_pwm == 0.0
        # latched: rewriting the same goal does not bring torque back
        rig.command(**cmd, goal_velocity=0.1)
        rig.step(10)
        assert not rig.state().torque_enabled
        # a reboot clears it
        rig.command(**dict(cmd, goal_position=math.pi), reboot_count=1)
        rig.step(10)
        assert rig.state().torque_enabled and rig.state().hardware_error == HardwareError(0)
    finally:
        rig.close()


def test_overload_not_in_shutdown_keeps_torque(tmp_path, models):
    m = models["XL430-W250-T"]
    rig = Rig(tmp_path, m, limit=0.3)
    try:
        rig.command(**ON, goal_position=math.pi + 1.0, shutdown=HardwareError.OVERHEATING)
        rig.step(int(round((0.5 + 1.5 * m.overload_time) / DT)))
        st = rig.state()
        assert st.hardware_error & HardwareError.OVERLOAD and st.torque_enabled
    finally:
        rig.close()


# -- coordinates ------------------------------------------------------------------------
def test_reverse_and_homing_offset_map_the_present_position(models):
    bank = ServoBank([models["XL430-W250-T"]], DT)
    shaft = np.array([math.pi + 0.3])
    bank.step(shaft, np.array([0.5]))
    assert bank.state(0).present_position == pytest.approx(math.pi + 0.3)
    bank.set_command(0, ServoCommand(reverse=True, homing_offset=0.1))
    bank.step(shaft, np.array([0.5]))
    st = bank.state(0)
    # reverse mirrors about the centre (2048), then Homing Offset adds (not mirrored)
    assert st.present_position == pytest.approx(math.pi - 0.3 + 0.1)
    assert st.present_velocity == pytest.approx(-0.5)


def test_current_based_position_mode_caps_the_current_at_goal_current(tmp_path, models):
    m = models["XC330-M288-T"]
    rig = Rig(tmp_path, m, limit=0.3)                     # blocked at the stop
    try:
        rig.command(**ON, operating_mode=OperatingMode.CURRENT_BASED_POSITION,
                    goal_position=math.pi + 1.0, goal_current=0.4)
        rig.step(int(round(0.3 / DT)))
        st = rig.state()
        assert rig.angle() == pytest.approx(0.3, abs=0.01)
        assert st.present_current == pytest.approx(0.4, rel=0.01)
    finally:
        rig.close()


def test_stalled_servo_heats_as_a_first_order_model_and_overheats(tmp_path, models):
    m = dataclasses.replace(models["XL430-W250-T"], thermal_time_constant=2.0,
                            temperature_limit=100.0)
    rig = Rig(tmp_path, m, limit=0.3)
    try:
        rig.command(**ON, goal_position=math.pi + 1.0, shutdown=HardwareError.OVERHEATING)
        rig.step(int(round(0.3 / DT)))                    # pinned at the stop, full PWM
        t0, T0 = rig.t, rig.state().temperature
        current = rig.state().present_current
        assert current == pytest.approx(m.stall_current, rel=0.01)
        rise = current ** 2 * m.resistance * m.thermal_resistance   # steady-state K
        rig.step(int(round(1.0 / DT)))
        expected = m.ambient_temperature + rise - (m.ambient_temperature + rise - T0) * math.exp(
            -(rig.t - t0) / m.thermal_time_constant)
        assert rig.state().temperature == pytest.approx(expected, abs=0.5)
        run_until(rig, lambda: not rig.state().torque_enabled, rig.t + 5.0)
        st = rig.state()
        assert st.hardware_error & HardwareError.OVERHEATING and not st.torque_enabled
        assert st.temperature > 100.0
    finally:
        rig.close()


def test_goal_only_fast_path_matches_the_full_command_path(monkeypatch):
    # set_command takes a shortcut when only the goal changed (a Sync Write of Goal
    # Position); it must leave the bank exactly as the full re-computation does.
    import bench.servo_model as sm

    models = load_servo_models()
    ms = [models["XL430-W250-T"], models["XC330-M288-T"]] * 3
    rng = np.random.default_rng(7)
    goals = rng.uniform(2.5, 3.8, size=(60, len(ms)))

    def trajectory(fast: bool):
        if not fast:
            monkeypatch.setattr(sm, "_only_goal_changed", lambda old, new: False)
        bank = ServoBank(ms, DT)
        base = ServoCommand(torque_enabled=True, profile_velocity=4.0, profile_acceleration=40.0)
        for i in range(len(ms)):
            bank.set_command(i, base)
        shaft, speed = np.full(len(ms), math.pi), np.zeros(len(ms))
        out = []
        for k, g in enumerate(goals):
            if k % 3 == 0:
                for i in range(len(ms)):
                    bank.set_command(i, dataclasses.replace(base, goal_position=float(g[i])))
            target, force = bank.step(shaft, speed)
            speed = 0.5 * target
            shaft = shaft + speed * DT
            out.append((target.copy(), force.copy(), bank.state(0), bank.state(5)))
        monkeypatch.undo()
        return out

    for a, b in zip(trajectory(True), trajectory(False)):
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
        assert a[2] == b[2] and a[3] == b[3]


def test_a_state_read_twice_in_one_update_is_the_same_and_changes_after_a_step():
    bank = ServoBank([load_servo_models()["XC330-M288-T"]], DT)
    bank.set_command(0, ServoCommand(torque_enabled=True, goal_position=3.5))
    bank.step(np.array([math.pi]), np.array([0.0]))
    first = bank.state(0)
    assert bank.state(0) is first            # cached within the update
    bank.step(np.array([math.pi + 0.1]), np.array([1.0]))
    assert bank.state(0).present_position == pytest.approx(math.pi + 0.1)


# -- the table's bounds, and the integral term (mutants that survived the tests above) --
@pytest.mark.parametrize("line, value, ok", [
    ("gear_ratio = 258.5", "gear_ratio = 0.5", False),            # a reduction: at least 1
    ("gear_ratio = 258.5", "gear_ratio = 1.0", True),
    ("supply_voltage = 11.1", "supply_voltage = 0.5", True),      # any positive voltage
    ("supply_voltage = 11.1", "supply_voltage = 0", False),
    ("thermal_time_constant = 300.0", "thermal_time_constant = 0.5", True),
    ("thermal_time_constant = 300.0", "thermal_time_constant = 0", False),
])
def test_the_models_tables_bounds_are_the_physical_ones(tmp_path, line, value, ok):
    text = (load_servo_models.__globals__["_DATA"]).read_text()
    assert line in text
    bad = tmp_path / "m.toml"
    bad.write_text(text.replace(line, value, 1))
    field = value.split(" =")[0]
    if ok:
        load_servo_models(bad)
    else:
        with pytest.raises(SpecError, match=field):
            load_servo_models(bad)


def test_the_integral_term_removes_the_p_only_error_and_resets_on_torque_off(tmp_path,
                                                                            quiet_xc330):
    """Holding the arm horizontal against gravity with Position I Gain: the P-only error
    (above) is integrated away (e-manual: the I term removes steady-state error), a new command
    in the same mode does not reset it, and a torque-off clears what was integrated, so the arm sags again at the next torque-on."""
    rig = Rig(tmp_path, quiet_xc330, axis="0 1 0")
    try:
        gains = ServoGains(position_p=800, position_d=0, position_i=2000)
        rig.command(**ON, goal_position=math.pi, gains=gains)
        rig.step(int(round(0.05 / DT)))
        early = abs(rig.angle())
        rig.step(int(round(3.0 / DT)))
        late = abs(rig.angle())
        assert early > 0.003 and late < 0.25 * early, (early, late)
        for k in range(50):     # a new command every 10 ms (P gain 800/801) keeps the integral
            rig.command(**ON, goal_position=math.pi,
                        gains=dataclasses.replace(gains, position_p=800 + k % 2))
            rig.step(5)
        assert abs(rig.angle()) < 0.25 * early
        rig.command(torque_enabled=False, goal_position=math.pi, gains=gains)
        rig.step(1)
        rig.command(**ON, goal_position=math.pi, gains=gains)
        rig.step(int(round(0.05 / DT)))
        assert abs(rig.angle()) > 0.5 * early      # nothing integrated is carried over
    finally:
        rig.close()


def test_a_time_based_profile_of_0_s_is_a_step(tmp_path, quiet_xc330):
    # e-manual: Profile Velocity 0 is "infinite" in the time-based profile too: the
    # trajectory jumps to the goal at once, with no profile in Moving Status
    rig = Rig(tmp_path, quiet_xc330)
    try:
        rig.step(5)
        goal = rig.state().present_position + 0.5
        rig.command(**ON, goal_position=goal, time_based_profile=True,
                    profile_velocity=0.0, profile_acceleration=0.0)
        rig.step(1)
        st = rig.state()
        assert st.position_trajectory == goal
        assert not st.moving_status & (MovingStatus.PROFILE_ONGOING | (3 << 4))
    finally:
        rig.close()


def test_a_new_goal_mid_profile_continues_from_the_moving_reference(tmp_path, quiet_xc330):
    # e-manual (Profile Velocity): a new Goal Position during a profile re-plans from the
    # current trajectory, so the reference's speed carries on instead of restarting at 0
    rig = Rig(tmp_path, quiet_xc330)
    try:
        rig.step(5)
        start = rig.state().present_position
        rig.command(**ON, goal_position=start + 1.0, profile_velocity=2.0,
                    profile_acceleration=8.0)
        rig.step(int(round(0.3 / DT)))                 # cruising at 2 rad/s by now
        before = rig.state()
        assert before.velocity_trajectory == pytest.approx(2.0, rel=1e-6)
        rig.command(**ON, goal_position=start + 2.0, profile_velocity=2.0,
                    profile_acceleration=8.0)
        rig.step(1)
        after = rig.state()
        assert after.velocity_trajectory == pytest.approx(2.0, rel=1e-6)
        assert after.position_trajectory == pytest.approx(before.position_trajectory + 2.0 * DT,
                                                          rel=1e-6)
    finally:
        rig.close()
