"""The parametric URDF generator: ``urdf_text(spec) -> str``, byte-identical per spec.

Kinematic tree (root ``module_0``, the head)::

    module_k --yaw_k (z)--> yaw_link_k --pitch_k (y)--> module_{k+1}
    module_i --shoulder_i_s (vertical)--> hip_i_s --lift_i_s (along x)--> foot_i_s

``foot_i_s`` is the foot beyond the lift axis (a sphere, or the C-leg's arc of boxes),
so any contact of that link is a foot contact; the rod that carries it (bar and shank)
is ``leg_i_s``, fixed to the foot, with its own collision boxes, so the legs of adjacent
modules collide as solid rods and a rod on a block is not a foot contact. Axes follow docs/contracts.md: shoulder > 0 swings the foot to +x and lift > 0
raises it on both sides (left axes -z / +x, right axes +z / -x); yaw > 0 turns the next
module counter-clockwise; pitch about +y.

Masses: each servo case is a box of its catalogue mass (``catalog.SERVOS``), brackets
and electronics are point-like boxes, plates and legs are printed plastic by volume.
Inertias are the boxes' and spheres' closed forms, combined about the link's centre of
mass with the parallel-axis theorem. Joint effort is the servo's stall torque and
velocity its no-load speed at the supply voltage; the ranges come from ``Limits``.
"""

from __future__ import annotations

import math

import numpy as np

from .catalog import (BRACKET_MASS, ELECTRONICS_MASS, LEG_DENSITY, PLATE_DENSITY, SERVOS)
from .geometry import (BAR, HIP_BOX, LINK_BOX, SHANK, SIDE_SIGN, SIDES, Box, RobotGeometry,
                       Sphere)
from .spec import RobotSpec

PLATE_THICKNESS = 0.004
BRACKET_BOX = (0.010, 0.010, 0.010)

COLORS = {
    "body": (0.25, 0.45, 0.75, 1.0), "servo": (0.15, 0.15, 0.15, 1.0),
    "leg": (0.85, 0.85, 0.80, 1.0), "foot": (0.95, 0.45, 0.10, 1.0),
    "marker": (0.92, 0.92, 0.92, 1.0),
}


def _f(v: float) -> str:
    s = f"{v:.6g}"
    return "0" if s in ("-0", "0") else s


def _v(*vals: float) -> str:
    return " ".join(_f(v) for v in vals)


class _Part:
    """A solid with mass m (kg), box size or sphere radius, centre and roll about x."""

    def __init__(self, mass: float, xyz, size=None, radius=None, roll: float = 0.0):
        self.mass, self.xyz, self.size, self.radius, self.roll = mass, np.array(xyz, float), \
            size, radius, roll

    def inertia(self) -> np.ndarray:
        """Inertia about the part's own centre, link axes, kg*m^2."""
        m = self.mass
        if self.radius is not None:
            return np.eye(3) * 0.4 * m * self.radius ** 2
        x, y, z = self.size
        local = np.diag([m * (y * y + z * z), m * (x * x + z * z), m * (x * x + y * y)]) / 12
        c, s = math.cos(self.roll), math.sin(self.roll)
        rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        return rot @ local @ rot.T


def _box_part(density: float, box: Box) -> _Part:
    return _Part(density * box.size[0] * box.size[1] * box.size[2], box.xyz, box.size,
                 roll=box.roll)


def _combine(parts: list[_Part]) -> tuple[float, np.ndarray, np.ndarray]:
    """Total mass, centre of mass and inertia about it (parallel-axis theorem)."""
    m = sum(p.mass for p in parts)
    com = sum(p.mass * p.xyz for p in parts) / m
    inertia = np.zeros((3, 3))
    for p in parts:
        d = p.xyz - com
        inertia += p.inertia() + p.mass * (d @ d * np.eye(3) - np.outer(d, d))
    return m, com, inertia


class _Writer:
    def __init__(self):
        self.lines: list[str] = []

    def add(self, s: str) -> None:
        self.lines.append(s)

    def inertial(self, parts: list[_Part]) -> None:
        m, com, i = _combine(parts)
        self.add("    <inertial>")
        self.add(f'      <origin xyz="{_v(*com)}" rpy="0 0 0"/>')
        self.add(f'      <mass value="{_f(m)}"/>')
        self.add(f'      <inertia ixx="{_f(i[0, 0])}" ixy="{_f(i[0, 1])}" ixz="{_f(i[0, 2])}" '
                 f'iyy="{_f(i[1, 1])}" iyz="{_f(i[1, 2])}" izz="{_f(i[2, 2])}"/>')
        self.add("    </inertial>")

    def shape(self, kind: str, shp, color: str | None = None) -> None:
        roll = shp.roll if isinstance(shp, Box) else 0.0
        self.add(f"    <{kind}>")
        self.add(f'      <origin xyz="{_v(*shp.xyz)}" rpy="{_v(roll, 0, 0)}"/>')
        if isinstance(shp, Box):
            self.add(f'      <geometry><box size="{_v(*shp.size)}"/></geometry>')
        else:
            self.add(f'      <geometry><sphere radius="{_f(shp.radius)}"/></geometry>')
        if color:
            self.add(f'      <material name="{color}"/>')
        self.add(f"    </{kind}>")

    def joint(self, name, parent, child, xyz, axis, lower, upper, model) -> None:
        servo = SERVOS[model]
        self.add(f'  <joint name="{name}" type="revolute">')
        self.add(f'    <parent link="{parent}"/>')
        self.add(f'    <child link="{child}"/>')
        self.add(f'    <origin xyz="{_v(*xyz)}" rpy="0 0 0"/>')
        self.add(f'    <axis xyz="{_v(*axis)}"/>')
        self.add(f'    <limit lower="{_f(lower)}" upper="{_f(upper)}" '
                 f'effort="{_f(servo.stall_torque)}" velocity="{_f(servo.no_load_speed)}"/>')
        self.add("  </joint>")

    def fixed_joint(self, name, parent, child) -> None:
        self.add(f'  <joint name="{name}" type="fixed">')
        self.add(f'    <parent link="{parent}"/>')
        self.add(f'    <child link="{child}"/>')
        self.add('    <origin xyz="0 0 0" rpy="0 0 0"/>')
        self.add("  </joint>")


def _servo_box(model: str, xyz, along: str) -> tuple[_Part, Box]:
    """A servo case as a part and a visual box; ``along`` orders (W, H, D) onto x, y, z."""
    s = SERVOS[model]
    w, h, d = s.size
    size = {"HWD": (h, w, d), "WHD": (w, h, d), "DHW": (d, h, w)}[along]
    return _Part(s.mass, xyz, size), Box(size, tuple(xyz))


def urdf_text(spec: RobotSpec) -> str:
    """The URDF of a robot spec (deterministic: fixed float formatting, fixed order)."""
    g: RobotGeometry = spec.geometry
    n, lim = g.body.pairs, g.limits
    model = {s.joint: s.model for s in spec.servos}
    markers: dict[str, list] = {}
    for mk in spec.markers:
        markers.setdefault(mk.link, []).append(Sphere(mk.diameter / 2, mk.offset))
    w = _Writer()
    w.add('<?xml version="1.0"?>')
    w.add(f"<!-- Generated by bench.robot.urdf_gen from the robot spec {spec.name}.toml; "
          "do not edit. -->")
    w.add(f'<robot name="{spec.name}">')
    for cname, rgba in COLORS.items():
        w.add(f'  <material name="{cname}"><color rgba="{_v(*rgba)}"/></material>')

    def link(name: str, parts: list[_Part], collisions, visuals) -> None:
        w.add(f'  <link name="{name}">')
        w.inertial(parts)
        for shp, color in visuals:
            w.shape("visual", shp, color)
        for shp in markers.get(name, []):
            w.shape("visual", shp, "marker")
        for shp in collisions:
            w.shape("collision", shp)
        w.add("  </link>")

    for i in range(n):
        cx = g.center_x(i)
        b = g.module_box()
        box = Box(b.size, (cx, 0.0, 0.0))
        plate = Box((b.size[0], b.size[1], PLATE_THICKNESS),
                    (cx, 0.0, -b.size[2] / 2 + PLATE_THICKNESS / 2))
        parts = [_box_part(PLATE_DENSITY, plate),
                 _Part(ELECTRONICS_MASS, (cx, 0.0, 0.0), BRACKET_BOX)]
        visuals = [(box, "body")]
        for s in SIDES:
            sv = SERVOS[model[f"shoulder_{i}_{s}"]]
            y = SIDE_SIGN[s] * (g.shoulder_y - sv.size[1] / 2)
            part, vis = _servo_box(sv.model, (cx, y, 0.0), "WHD")
            parts.append(part)
        if i < n - 1:  # the yaw servo's case, at the module's rear
            sv = SERVOS[model[f"yaw_{i}"]]
            part, vis = _servo_box(sv.model, (cx - b.size[0] / 2 + sv.size[1] / 2, 0.0, 0.0),
                                   "HWD")
            parts.append(part)
        if i > 0:  # the pitch servo's output frame
            parts.append(_Part(BRACKET_MASS, (cx + b.size[0] / 2, 0.0, 0.0), BRACKET_BOX))
        cases = [g.shoulder_servo_box(s) for s in SIDES]
        link(f"module_{i}", parts, [box] + cases, visuals)

    for k in range(n - 1):
        lb = g.yaw_link_box()
        part, vis = _servo_box(model[f"pitch_{k}"], lb.xyz, "HWD")
        parts = [part, _Part(BRACKET_MASS, (g.pitch_x / 4, 0.0, 0.0), BRACKET_BOX)]
        link(f"yaw_link_{k}", parts, [Box(LINK_BOX, lb.xyz)], [(vis, "servo")])

    for i in range(n):
        for s in SIDES:
            sg = SIDE_SIGN[s]
            hb = g.hip_box(s)
            part, vis = _servo_box(model[f"lift_{i}_{s}"], hb.xyz, "DHW")
            parts = [part, _Part(BRACKET_MASS, (0.0, sg * 0.004, 0.0), BRACKET_BOX)]
            link(f"hip_{i}_{s}", parts, [Box(HIP_BOX, hb.xyz)], [(vis, "servo")])

            reach = g.leg_reach
            feet = g.foot_shapes(s)
            # The shank drops to the sphere's centre, or to the C-leg arc's inner end.
            end = feet[0].xyz
            bar = Box((BAR[0], reach, BAR[1]), (0.0, sg * reach / 2, 0.0))
            shank_len = max(-end[2], 1e-3)
            shank = Box((SHANK, SHANK, shank_len), (0.0, end[1], -shank_len / 2))
            parts = [_box_part(LEG_DENSITY, bar), _box_part(LEG_DENSITY, shank)]
            link(f"leg_{i}_{s}", parts, g.leg_shapes(s), [(bar, "leg"), (shank, "leg")])
            parts = []
            for f in feet:
                if isinstance(f, Sphere):
                    parts.append(_Part(LEG_DENSITY * 4 / 3 * math.pi * f.radius ** 3, f.xyz,
                                       radius=f.radius))
                else:
                    parts.append(_box_part(LEG_DENSITY, f))
            link(f"foot_{i}_{s}", parts, feet, [(f, "foot") for f in feet])

    for k in range(n - 1):
        w.joint(f"yaw_{k}", f"module_{k}", f"yaw_link_{k}", (g.center_x(k) + g.yaw_x, 0, 0),
                (0, 0, 1), -lim.yaw, lim.yaw, model[f"yaw_{k}"])
        w.joint(f"pitch_{k}", f"yaw_link_{k}", f"module_{k + 1}", (g.pitch_x, 0, 0),
                (0, 1, 0), -lim.pitch, lim.pitch, model[f"pitch_{k}"])
    for i in range(n):
        for s in SIDES:
            sg = SIDE_SIGN[s]
            w.joint(f"shoulder_{i}_{s}", f"module_{i}", f"hip_{i}_{s}",
                    (g.center_x(i), sg * g.shoulder_y, 0), (0, 0, -sg),
                    -lim.shoulder, lim.shoulder, model[f"shoulder_{i}_{s}"])
            w.joint(f"lift_{i}_{s}", f"hip_{i}_{s}", f"foot_{i}_{s}", (0, sg * g.legs.hip, 0),
                    (sg, 0, 0), lim.lift_min, lim.lift_max, model[f"lift_{i}_{s}"])
            w.fixed_joint(f"leg_mount_{i}_{s}", f"foot_{i}_{s}", f"leg_{i}_{s}")
    w.add("</robot>")
    return "\n".join(w.lines) + "\n"
