"""The generator and the canonical URDFs: byte identity, pybullet, yourdfpy, signs, posture."""

import math

import numpy as np
import pybullet as pb
import pytest
import yourdfpy

from bench.paths import urdf_dir
from bench.robot import canonical_names, default_robot_spec, load_robot, urdf_file, urdf_text
from bench.robot.catalog import BRACKET_MASS, SERVOS
from bench.robot.canonical import canonical_spec


@pytest.fixture
def client():
    cid = pb.connect(pb.DIRECT)
    yield cid
    pb.disconnect(cid)


def _load(cid, spec, base_z=None):
    z = spec.geometry.rest_base_height if base_z is None else base_z
    body = pb.loadURDF(str(urdf_file(spec)), [0, 0, z], physicsClientId=cid)
    joints = {}
    for j in range(pb.getNumJoints(body, physicsClientId=cid)):
        info = pb.getJointInfo(body, j, physicsClientId=cid)
        joints[info[1].decode()] = (j, info)
    return body, joints


@pytest.mark.parametrize("name", canonical_names())
def test_canonical_files_are_the_generator_output(name):
    spec = canonical_spec(name)
    assert (urdf_dir() / f"{name}.urdf").read_text() == urdf_text(spec)
    assert (urdf_dir() / f"{name}.toml").read_text() == spec.to_toml()
    assert load_robot(name) == spec


@pytest.mark.parametrize("name", canonical_names())
def test_loads_in_pybullet_and_yourdfpy_alike(name, client):
    spec = load_robot(name)
    n = spec.n_pairs
    body, everything = _load(client, spec)
    joints = {k: v for k, v in everything.items() if v[1][2] == pb.JOINT_REVOLUTE}
    assert len(joints) == 2 * (n - 1) + 4 * n  # N = 6: 34
    assert set(joints) == set(spec.joint_names())
    # the legs' rods are fixed to their feet
    assert set(everything) - set(joints) == {f"leg_mount_{i}_{s}" for i in range(n)
                                             for s in "LR"}
    urdf = yourdfpy.URDF.load(str(urdf_dir() / f"{name}.urdf"), build_scene_graph=False,
                              load_meshes=False, build_collision_scene_graph=False)
    assert set(urdf.joint_map) == set(everything)
    for jname, (_, info) in joints.items():
        lim = urdf.joint_map[jname].limit
        assert (info[8], info[9], info[10], info[11]) == pytest.approx(
            (lim.lower, lim.upper, lim.effort, lim.velocity), rel=1e-6)
        servo = SERVOS[spec.servo(jname).model]
        assert lim.effort == pytest.approx(servo.stall_torque, rel=1e-5)
        assert lim.velocity == pytest.approx(servo.no_load_speed, rel=1e-5)
    assert {lk.name for lk in urdf.robot.links} == set(spec.link_names())


def test_output_is_deterministic_and_has_no_negative_zero():
    a = urdf_text(default_robot_spec(7, "cleg"))
    assert a == urdf_text(default_robot_spec(7, "cleg"))
    assert '"-0 ' not in a and " -0 " not in a and ' -0"' not in a


def test_masses_come_from_the_servo_catalogue(client):
    spec = load_robot("mer_n6_point")
    body, joints = _load(client, spec)
    hip = joints["shoulder_2_L"][0]
    m, _, inertia = pb.getDynamicsInfo(body, hip, physicsClientId=client)[:3]
    assert m == pytest.approx(SERVOS["XC330-M288-T"].mass + BRACKET_MASS, rel=1e-5)
    yaw_link = joints["yaw_1"][0]
    m = pb.getDynamicsInfo(body, yaw_link, physicsClientId=client)[0]
    assert m == pytest.approx(SERVOS["XL430-W250-T"].mass + BRACKET_MASS, rel=1e-5)
    urdf = yourdfpy.URDF.load(str(urdf_file(spec)), build_scene_graph=False, load_meshes=False,
                              build_collision_scene_graph=False)
    for link in urdf.robot.links:
        i = np.array(link.inertial.inertia)
        ev = np.linalg.eigvalsh(i)
        assert ev.min() > 0, link.name
        # principal moments of a real body obey the triangle inequality
        assert ev[0] + ev[1] >= ev[2] * (1 - 1e-6), link.name


def _foot_xyz(cid, body, joints, side_i, side):
    # foot_i_s is the child link of lift_i_s; its contact point is the sphere bottom
    j = joints[f"lift_{side_i}_{side}"][0]
    lo, hi = pb.getAABB(body, j, physicsClientId=cid)
    return np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])


def test_sign_conventions(client):
    spec = load_robot("mer_n3_point")
    body, joints = _load(client, spec)
    rest = {s: _foot_xyz(client, body, joints, 1, s) for s in "LR"}
    for s in "LR":
        pb.resetJointState(body, joints[f"shoulder_1_{s}"][0], 0.3, physicsClientId=client)
        pb.resetJointState(body, joints[f"lift_1_{s}"][0], 0.3, physicsClientId=client)
    for s in "LR":
        moved = _foot_xyz(client, body, joints, 1, s)
        assert moved[0] > rest[s][0] + 0.02  # protraction: towards the head (+x)
        assert moved[2] > rest[s][2] + 0.01  # lift: up
    # yaw_0 > 0 turns module 1 counter-clockwise relative to module 0
    pb.resetJointState(body, joints["yaw_0"][0], 0.4, physicsClientId=client)
    child = joints["pitch_0"][0]
    orn = pb.getLinkState(body, child, physicsClientId=client)[5]
    assert pb.getEulerFromQuaternion(orn)[2] == pytest.approx(0.4, abs=1e-6)
    # pitch_0 > 0 rotates module 1 about +y: its rear end goes up (x<0 -> z>0)
    pb.resetJointState(body, joints["yaw_0"][0], 0.0, physicsClientId=client)
    z_before = pb.getLinkState(body, child, computeForwardKinematics=True,
                               physicsClientId=client)[0][2]
    pb.resetJointState(body, joints["pitch_0"][0], 0.3, physicsClientId=client)
    z_after = pb.getLinkState(body, child, computeForwardKinematics=True,
                              physicsClientId=client)[0][2]
    assert z_after > z_before


@pytest.mark.parametrize("name", ["mer_n6_point", "mer_n5_cleg"])
def test_rest_posture_stands_on_the_feet_and_markers_are_visible(name, client):
    spec = load_robot(name)
    body, joints = _load(client, spec)
    feet = {joints[f.replace("foot", "lift")][0] for f in spec.foot_names()}
    links = [-1] + [j for j, _ in joints.values()]
    lows = {lk: pb.getAABB(body, lk, physicsClientId=client)[0][2] for lk in links}
    tops = [pb.getAABB(body, lk, physicsClientId=client)[1][2] for lk in links]
    # AABBs carry pybullet's collision margin; a few mm is the tolerance
    rods = {j for n, (j, _) in joints.items() if n.startswith("leg_mount_")}
    for lk in feet:
        assert lows[lk] == pytest.approx(0.0, abs=0.003)
    # the legs' rods end inside their feet; everything else is the body
    assert min(lows[lk] for lk in rods) > 0.003
    assert min(v for lk, v in lows.items() if lk not in feet | rods) > 0.025
    top = max(tops)
    index = {"module_0": -1} | {info[12].decode(): j for j, info in joints.values()}
    for m in spec.markers:
        st = pb.getLinkState(body, index[m.link], physicsClientId=client) if m.link != "module_0" \
            else (None, None, None, None) + pb.getBasePositionAndOrientation(body,
                                                                            physicsClientId=client)
        pos, orn = st[4], st[5]
        world = np.array(pb.multiplyTransforms(pos, orn, m.offset, [0, 0, 0, 1])[0])
        assert world[2] >= top + 0.005 - 0.002, m.name  # AABB includes a ~2 mm margin
        hit = pb.rayTest(list(world + [0, 0, 2.0]), list(world), physicsClientId=client)[0]
        assert hit[0] == -1, m.name  # nothing of the robot between camera height and marker


def test_standing_in_simulation(client):
    spec = load_robot("mer_n6_point")
    pb.setGravity(0, 0, -9.81, physicsClientId=client)
    plane = pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_PLANE,
                                                          physicsClientId=client),
                               physicsClientId=client)
    body, joints = _load(client, spec)
    revolute = [(j, info) for j, info in joints.values() if info[2] == pb.JOINT_REVOLUTE]
    ids = [j for j, _ in revolute]
    forces = [info[10] for _, info in revolute]
    pb.setJointMotorControlArray(body, ids, pb.POSITION_CONTROL, targetPositions=[0] * len(ids),
                                 forces=forces, physicsClientId=client)
    for _ in range(240):
        pb.stepSimulation(physicsClientId=client)
    touching = {c[3] for c in pb.getContactPoints(body, plane, physicsClientId=client)}
    feet = {joints[f.replace("foot", "lift")][0] for f in spec.foot_names()}
    assert touching == feet
    z = pb.getBasePositionAndOrientation(body, physicsClientId=client)[0][2]
    assert z == pytest.approx(spec.geometry.rest_base_height, abs=0.01)
    assert math.isfinite(z)
