"""Planar kinematics (against pybullet's FK of the URDF) and the self-collision A_SC."""

import math
import re

import numpy as np
import pybullet as pb
import pytest

from bench.paths import urdf_dir
from bench.robot import canonical_names, default_robot_spec, load_robot, urdf_file
from bench.robot.geometry import Foot
from bench.robot.planar import gait_angles, planar_pose
from bench.robot.self_collision import a_sc, adjacent_clearance, min_clearance


def test_gait_matches_contract_formulas():
    yaw, sh = gait_angles(6, [0.7], a_b=0.5, a_leg=0.2, phi_lb=0.3)
    assert yaw[0, 2] == pytest.approx(0.5 * math.cos(0.7 - 2 * math.pi * 2 / 6))
    psi = 0.7 - 2 * math.pi * 4 / 6 + 0.3
    assert sh[0, 4, 0] == pytest.approx(0.2 * math.cos(psi))
    assert sh[0, 4, 1] == pytest.approx(0.2 * math.cos(psi + math.pi))


def test_planar_feet_agree_with_pybullet_forward_kinematics():
    spec = load_robot("mer_n5_point")
    rng = np.random.default_rng(3)
    yaw = rng.uniform(-0.8, 0.8, (1, 4))
    sh = rng.uniform(-0.5, 0.5, (1, 5, 2))
    _, _, feet = planar_pose(spec.geometry, yaw, sh)
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(urdf_file(spec)), [0, 0, 0.1], physicsClientId=cid)
        idx = {pb.getJointInfo(body, j, physicsClientId=cid)[1].decode(): j
               for j in range(pb.getNumJoints(body, physicsClientId=cid))}
        for k in range(4):
            pb.resetJointState(body, idx[f"yaw_{k}"], yaw[0, k], physicsClientId=cid)
        for i in range(5):
            for j, s in enumerate("LR"):
                pb.resetJointState(body, idx[f"shoulder_{i}_{s}"], sh[0, i, j],
                                   physicsClientId=cid)
        for i in range(5):
            for j, s in enumerate("LR"):
                lo, hi = pb.getAABB(body, idx[f"lift_{i}_{s}"], physicsClientId=cid)
                centre = (np.array(lo[:2]) + np.array(hi[:2])) / 2  # the foot sphere
                assert feet[0, i, j] == pytest.approx(centre, abs=2e-4), (i, s)
    finally:
        pb.disconnect(cid)


def test_clearance_analytic_straight_body():
    g = load_robot("mer_n6_point").geometry
    p, l_ = g.body.module_pitch, g.legs.length
    # A_b = 0 and A_leg = 0: feet stand module_pitch apart, minus the 1 cm foot
    assert min_clearance(g, 0.0, a_leg=0.0, solids=False) == pytest.approx(p - 0.010, abs=1e-12)
    # A_b = 0, t = 0: left shoulders A cos(-2 pi i/6); feet 0 and 1 are at angles
    # A and A/2 on circles of radius l whose centres lie p apart along x
    a = 0.3
    yaw, sh = gait_angles(6, [0.0], 0.0, a)
    c = adjacent_clearance(g, yaw, sh)[0, 0, 0]
    dx = p + l_ * (math.sin(a) - math.sin(a / 2))
    dy = l_ * (math.cos(a) - math.cos(a / 2))
    assert c == pytest.approx(math.hypot(dx, dy) - 0.010, abs=1e-12)


def test_a_sc_is_the_boundary():
    g = load_robot("mer_n5_cleg").geometry
    a = a_sc(g)
    assert 0 < a < g.limits.yaw
    assert min_clearance(g, a) >= 0 > min_clearance(g, a + 2e-4)


def test_a_sc_zero_when_feet_collide_standing_still():
    # 16 cm "point" feet on a 15.4 cm module pitch overlap with a straight body
    spec = default_robot_spec(4, foot_shape=Foot(type="point", diameter=0.16))
    assert min_clearance(spec.geometry, 0.0, a_leg=0.0, solids=False) == pytest.approx(
        0.154 - 0.16)
    assert a_sc(spec.geometry) == 0.0


@pytest.mark.slow  # the self-collision search of every canonical robot
def test_readme_table_matches_the_computation():
    text = (urdf_dir() / "README.md").read_text()
    for name in canonical_names():
        m = re.search(rf"\| {name} \|[^|]*\|[^|]*\| ([0-9.]+) \|", text)
        assert m, name
        # the table is for the reference firmware's gait family (phi_lb = -pi/2)
        assert float(m.group(1)) == pytest.approx(
            a_sc(load_robot(name).geometry, phi_lb=-math.pi / 2), abs=5e-4)


# -- the solid parts: leg rods, servo cases and bodies of neighbouring modules -----------

def test_part_clearance_of_the_straight_robot_is_the_hand_computed_gap():
    # Straight body, legs straight out: the closest solids are module k's lift-servo case
    # (hip box, 2.6 cm along x, 3.7-7.1 cm out from the axis) and the pitch servo case
    # behind it (yaw link box, 3.6 x 3.4 cm, from 0.45 to 4.05 cm behind the yaw axis,
    # which is 4.6 cm behind module k's centre): 3.75 cm apart along x, 2.0 cm across.
    from bench.robot.self_collision import part_clearance

    g = load_robot("mer_n6_point").geometry
    yaw, sh = gait_angles(6, [0.0], 0.0, 0.0)
    c, names = part_clearance(g, yaw, sh, horizon=1.0)
    assert c.min() == pytest.approx(math.hypot(0.0375, 0.020), abs=1e-9)
    a, b = sorted(names[c[0].argmin()])
    assert a.startswith("hip_") and b.startswith("yaw_link_")


@pytest.fixture(scope="module")
def a_sc_n6():
    """The 12-legged robot's A_SC for the firmware's gait family (rad)."""
    return a_sc(load_robot("mer_n6_point").geometry, phi_lb=-math.pi / 2, tol=2e-3)


def test_a_sc_of_the_twelve_legged_robot_is_finite_with_solid_legs(a_sc_n6):
    # the paper's 12-legged robot is limited by self-collision below its A_b*
    from bench.geometric_mechanics import GeometricMechanics

    g = load_robot("mer_n6_point").geometry
    solid = a_sc_n6
    assert a_sc(g, phi_lb=-math.pi / 2, tol=2e-3, solids=False) == g.limits.yaw
    assert math.pi / 6 < solid < g.limits.yaw - 0.2
    assert min_clearance(g, solid, phi_lb=-math.pi / 2) >= 0
    assert min_clearance(g, solid + 0.01, phi_lb=-math.pi / 2) < 0
    assert solid < GeometricMechanics(g).a_b_star()


def _worst_phase(g, a_b):
    from bench.robot.self_collision import part_clearance

    t = np.linspace(0.0, 2 * np.pi, 360, endpoint=False)
    yaw, sh = gait_angles(g.body.pairs, t, a_b, math.pi / 12, -math.pi / 2)
    c, _ = part_clearance(g, yaw, sh)
    k = int(c.min(axis=1).argmin())
    return yaw[k], sh[k], float(c[k].min())


def _pybullet_self_contacts(spec, yaw, sh) -> list[tuple[str, str, float]]:
    """Self-contacts (link names, distance m) of the URDF at a posture, lift 0."""
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(urdf_file(spec)), [0, 0, 1.0], useFixedBase=True,
                           flags=pb.URDF_USE_SELF_COLLISION
                           | pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT, physicsClientId=cid)
        idx, links = {}, {-1: "module_0"}
        for j in range(pb.getNumJoints(body, physicsClientId=cid)):
            info = pb.getJointInfo(body, j, physicsClientId=cid)
            idx[info[1].decode()] = j
            links[j] = info[12].decode()
        for k in range(len(yaw)):
            pb.resetJointState(body, idx[f"yaw_{k}"], yaw[k], physicsClientId=cid)
        for i in range(len(sh)):
            for j, s in enumerate("LR"):
                pb.resetJointState(body, idx[f"shoulder_{i}_{s}"], sh[i, j], physicsClientId=cid)
        pb.performCollisionDetection(physicsClientId=cid)
        return [(links[c[3]], links[c[4]], c[8])
                for c in pb.getContactPoints(body, body, physicsClientId=cid) if c[8] < 0]
    finally:
        pb.disconnect(cid)


def test_pybullet_enforces_the_collision_beyond_a_sc_and_none_below(a_sc_n6):
    # The URDF's own collision shapes, in Bullet, at the worst phase of the gait: legs of
    # neighbouring modules interpenetrate just beyond A_SC and nothing touches below it.
    spec = load_robot("mer_n6_point")
    g = spec.geometry
    a = a_sc_n6
    yaw, sh, c = _worst_phase(g, a + 0.08)
    assert c < -0.001
    hits = _pybullet_self_contacts(spec, yaw, sh)
    assert hits, "no contact in pybullet beyond A_SC"
    assert all(n.startswith(("leg_", "foot_", "hip_")) for h in hits for n in h[:2]), hits
    assert all(a.split("_")[1] != b.split("_")[1] for a, b, _ in hits), hits
    yaw, sh, c = _worst_phase(g, a - 0.05)
    assert c > 0
    assert _pybullet_self_contacts(spec, yaw, sh) == []
