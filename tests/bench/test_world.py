"""The World: standing stability on rg032, determinism, feet, the bus seam, set-up checks."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from bench.robot import load_robot
from bench.terrain import load_terrain
from bench.world import CLEARANCE, PhysicsSettings, StartPose, World, random_start
from firmware_bridge.errors import MerbenchError
from firmware_bridge.servo_io import (ContactState, HardwareError, ServoCommand, ServoGains,
                                      ServoState)

HOLD = ServoCommand(torque_enabled=True, goal_pwm=1.0)   # goal pi = joint angle 0
# e-manual initial gains (Control Table of RAM Area): XL430-W250-T KPP 640 / KPD 4000,
# XC330-M288-T KPP 1100 / KPD 500
EMANUAL_GAINS = {"XL430-W250-T": ServoGains(position_p=640, position_d=4000),
                 "XC330-M288-T": ServoGains(position_p=1100, position_d=500)}


class StandInServo:
    """What firmware_bridge.devices exposes to the world (docs/contracts.md)."""

    def __init__(self):
        self.command = ServoCommand()
        self.command_version = 0
        self.state_source = None

    def write(self, **changes):
        self.command = ServoCommand(**{**self.command.__dict__, **changes})
        self.command_version += 1


class StandInHub:
    state_source = None


@pytest.fixture(scope="module")
def robot():
    return load_robot("mer_n6_point")


def hold_all(world, command=HOLD):
    for j in world.joint_names:
        world.set_command(j, command)


@pytest.mark.slow  # 10 s of sim time: the standing bound is over 10 s
def test_the_12_legged_robot_stands_still_on_rg032_for_10_s(robot):
    with World(robot, load_terrain("rg032")) as w:
        for j in w.joint_names:   # the servos' factory gains, the stiffest D term included
            w.set_command(j, ServoCommand(torque_enabled=True, goal_pwm=1.0,
                                          gains=EMANUAL_GAINS[robot.servo(j).model]))
        w.step(int(round(1.0 / w.dt)))
        head_1s = w.head_pose()[0]
        w.step(int(round(9.0 / w.dt)))
        head, quat = w.head_pose()
        q, qd = w.joint_positions(), w.joint_velocities()
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(head))
        assert w.max_penetration < 0.002                       # the bound
        assert np.linalg.norm(head - head_1s) < 0.005           # settled, not creeping
        assert np.abs(qd).max() < 0.01                          # no chatter
        assert np.abs(q).max() < 0.2                            # servos hold the rest pose
        assert all(w.servo_state(j).hardware_error == HardwareError(0) for j in w.joint_names)
        assert w.time == pytest.approx(10.0)


@pytest.mark.slow  # two Worlds on rg017: determinism needs two
def test_same_specs_seed_and_commands_give_the_same_trajectory(robot):
    field = load_terrain("rg017")

    def run():
        start = random_start(robot, field, np.random.default_rng(7))
        with World(robot, field, seed=7, start=start) as w:
            hold_all(w)
            trace = []
            for k in range(250):                 # 0.5 s, new goals every 20 ms
                if k % 10 == 0:
                    t = w.time
                    for i, j in enumerate(w.joint_names):
                        w.set_command(j, ServoCommand(torque_enabled=True, goal_pwm=1.0,
                                                      goal_position=math.pi + 0.2 * math.sin(5 * t + i)))
                w.step()
                trace.append(np.concatenate([w.joint_positions(), *w.head_pose()]))
            return np.array(trace), w.foot_forces()

    a, fa = run()
    b, fb = run()
    assert np.array_equal(a, b) and np.array_equal(fa, fb)
    assert np.ptp(a[:, 0]) > 0.05            # it really moved


def test_on_flat_ground_the_feet_carry_the_robots_weight(robot):
    with World(robot, load_terrain("flat")) as w:
        hold_all(w)
        w.step(int(round(1.0 / w.dt)))
        assert w.foot_contacts().all()
        assert w.contact_state().mask == (1 << len(w.foot_names)) - 1
        mass = sum(p.getDynamicsInfo(w.robot_body, i, physicsClientId=w.client)[0]
                   for i in [-1] + list(range(p.getNumJoints(w.robot_body, physicsClientId=w.client))))
        assert w.foot_forces().sum() == pytest.approx(mass * w.physics.gravity, rel=0.02)


def test_bound_devices_are_polled_and_fed_through_the_seam(robot):
    with World(robot, load_terrain("flat")) as w:
        devices = {j: StandInServo() for j in w.joint_names}
        hub = StandInHub()
        w.bind_servos(devices)
        w.bind_contact_hub(hub)
        for d in devices.values():
            d.write(torque_enabled=True, goal_pwm=1.0)
        w.step(250)
        dev = devices["shoulder_0_L"]
        dev.write(goal_position=math.pi + 0.3)              # rebuilds the command once
        w.step(250)
        entry = robot.servo("shoulder_0_L")
        angle = w.joint_positions()[w.joint_names.index("shoulder_0_L")]
        assert angle == pytest.approx(entry.direction * 0.3, abs=0.02)
        st = dev.state_source()
        assert isinstance(st, ServoState)
        # sampled at the last servo update, one physics step before ``angle`` was read
        assert st.present_position == pytest.approx(
            entry.raw_from_angle(angle) * 2 * math.pi / 4096, abs=1e-4)
        cs = hub.state_source()
        assert isinstance(cs, ContactState)
        bits = [bool(cs.mask >> robot.hub_bit(f) & 1) for f in w.foot_names]
        assert bits == list(w.foot_contacts())
        assert len(cs.touchdowns) == len(w.foot_names)


def test_rates_must_be_integer_multiples(robot):
    with pytest.raises(MerbenchError, match="integer multiple"):
        World(robot, load_terrain("flat"), PhysicsSettings(rate=500, servo_rate=300))


def test_start_pose_puts_the_robot_on_the_blocks_under_it(robot):
    field = load_terrain("rg032")
    start = random_start(robot, field, np.random.default_rng(3), ahead=0.6)
    assert start.x + 0.6 <= field.length and start.x - robot.body_length >= 0
    with World(robot, field, start=start) as w:
        head, _ = w.head_pose()
        assert head[:2] == pytest.approx([start.x, start.y], abs=1e-6)
        lo, hi = w.engine.aabbs(w.engine.indices(w.link_names))
        xs, ys = np.linspace(lo[:, 0], hi[:, 0], 3), np.linspace(lo[:, 1], hi[:, 1], 3)
        under = np.max(field.height_at(xs[:, None, :], ys[None, :, :]), axis=(0, 1))
        gap = lo[:, 2] - under
        assert gap.min() == pytest.approx(CLEARANCE, abs=1e-4)
        assert w.max_penetration == 0.0


def test_link_poses_name_their_rows_and_start_with_the_head(robot):
    with World(robot, load_terrain("flat"), start=StartPose(1.0, 0.1, 0.3)) as w:
        pos, quat = w.link_poses()
        assert w.link_names[0] == "module_0"
        assert set(robot.link_names()) <= set(w.link_names)
        assert pos.shape == (len(w.link_names), 3) and quat.shape == (len(w.link_names), 4)
        head, hq = w.head_pose()
        assert pos[0] == pytest.approx(head) and quat[0] == pytest.approx(hq)
        yaw = p.getEulerFromQuaternion(hq)[2]
        assert yaw == pytest.approx(0.3, abs=1e-6)


def test_a_lifted_foot_leaves_contact_and_counts_a_touchdown_when_lowered(robot):
    with World(robot, load_terrain("flat")) as w:
        hold_all(w)
        w.step(250)
        k = w.foot_names.index("foot_0_L")
        assert w.foot_contacts()[k]
        before = w.contact_state().touchdowns[k]
        lift = ServoCommand(torque_enabled=True, goal_pwm=1.0, goal_position=math.pi + 0.5)
        w.set_command("lift_0_L", lift)                  # lift > 0 lifts the foot
        w.step(250)
        assert not w.foot_contacts()[k]
        assert not w.contact_state().mask >> robot.hub_bit("foot_0_L") & 1
        # commanded a little below the rest angle: P control stops a joint coming from
        # above one friction band (~0.011 rad here) short of its goal, 0.9 mm in the air
        down = ServoCommand(torque_enabled=True, goal_pwm=1.0, goal_position=math.pi - 0.05)
        w.set_command("lift_0_L", down)
        w.step(250)
        assert w.foot_contacts()[k]
        assert w.contact_state().touchdowns[k] == before + 1


def test_servo_updates_at_a_divisor_of_the_physics_rate(robot):
    settings = PhysicsSettings(rate=1000, servo_rate=500, contact_rate=250)
    with World(robot, load_terrain("flat"), settings) as w:
        assert w.dt == 0.001 and w.bank.dt == pytest.approx(0.002)
        hold_all(w)
        w.step(1000)
        assert np.abs(w.joint_velocities()).max() < 0.01
        assert w.foot_contacts().all()


@pytest.mark.parametrize("enabled", [False, True])
def test_self_collision_of_adjacent_legs_is_enforced_when_on(enabled):
    # Shoulders at -60 and +60 degrees bring foot_0_L and foot_1_L together: each foot
    # moves l sin 60 = 7.27 cm along the body, so their centres, 15.4 cm apart at rest,
    # come 0.85 cm apart, inside the two 0.5 cm spheres.
    robot, field = load_robot("mer_n6_point"), load_terrain("flat")
    with World(robot, field, PhysicsSettings(self_collision=enabled), start=StartPose(1.0)) as w:
        q = np.zeros(len(w.joint_names))
        q[w.joint_names.index("shoulder_0_L")] = -math.pi / 3
        q[w.joint_names.index("shoulder_1_L")] = math.pi / 3
        w.engine.reset_joints(q)
        w.step(1)
        own = dict(zip(w.link_names, w.link_contacts()[2]))
    if enabled:
        assert own["foot_0_L"] > 0 and own["foot_1_L"] > 0
    else:
        assert own["foot_0_L"] == 0 and own["foot_1_L"] == 0
    assert own["foot_2_L"] == 0 and own["foot_0_R"] == 0



def test_no_self_contact_at_rest_with_self_collision_on():
    robot, field = load_robot("mer_n6_point"), load_terrain("flat")
    with World(robot, field, PhysicsSettings(self_collision=True), start=StartPose(1.0)) as w:
        w.step(5)
        assert w.link_contacts()[2].sum() == 0.0


def test_a_positive_yaw_command_turns_the_next_module_counter_clockwise(robot):
    # docs/contracts.md: yaw_k > 0 turns module k+1 counter-clockwise (seen from above)
    # relative to module k. Commanded through the servo coordinate (goal pi + 0.3) and
    # read back from the link frames, so a flipped sign anywhere between the servo and
    # the URDF joint shows in well under a second of sim time.
    from scipy.spatial.transform import Rotation

    with World(robot, load_terrain("flat"), start=StartPose(1.0, 0.0, 0.0)) as w:
        hold_all(w)
        w.set_command("yaw_0", ServoCommand(torque_enabled=True, goal_pwm=1.0,
                                            goal_position=math.pi + 0.3))
        w.step(400)
        assert w.joint_positions()[w.joint_names.index("yaw_0")] == pytest.approx(0.3, abs=0.03)
        assert w.servo_state("yaw_0").present_position == pytest.approx(math.pi + 0.3, abs=0.03)
        pos, quat = w.link_poses()
        names = w.link_names
        yaw = Rotation.from_quat(quat[[names.index("module_0"), names.index("module_1")]]) \
            .as_euler("ZYX")[:, 0]
        assert yaw[1] - yaw[0] == pytest.approx(0.3, abs=0.03)
        # module 1 trails the joint, so turning it counter-clockwise swings it to the
        # right (-y) of the head's axis
        head_frame = Rotation.from_quat(quat[0]).inv()
        behind = head_frame.apply(pos[names.index("module_1")] - pos[0])
        assert behind[0] < 0 and behind[1] < -0.01


DETERMINISM_RUN = """
import hashlib, math
import numpy as np
from bench.robot import load_robot
from bench.terrain import load_terrain
from bench.world import World, random_start
from firmware_bridge.servo_io import ServoCommand

def trace_digest():
    robot, field = load_robot("mer_n6_point"), load_terrain("rg017")
    start = random_start(robot, field, np.random.default_rng(7))
    h = hashlib.sha256()
    with World(robot, field, seed=7, start=start) as w:
        for k in range(250):
            if k % 10 == 0:
                t = w.time
                for i, j in enumerate(w.joint_names):
                    w.set_command(j, ServoCommand(torque_enabled=True, goal_pwm=1.0,
                                  goal_position=math.pi + 0.2 * math.sin(5 * t + i)))
            w.step()
            h.update(np.concatenate([w.joint_positions(), *w.head_pose()]).tobytes())
        h.update(w.foot_forces().tobytes())
    return h.hexdigest()
"""


@pytest.mark.slow  # a second interpreter loads pybullet and the robot anew
def test_the_same_run_in_another_process_gives_the_same_bits():
    # Determinism across processes (a fresh interpreter, another hash seed, pybullet
    # loaded anew), not only twice within one: what a rerun of a recorded run relies on.
    import os
    import subprocess
    import sys

    scope: dict = {}
    exec(DETERMINISM_RUN, scope)
    here = scope["trace_digest"]()
    out = subprocess.run([sys.executable, "-c", DETERMINISM_RUN + "\nprint(trace_digest())"],
                         capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONHASHSEED": "12345"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == here
