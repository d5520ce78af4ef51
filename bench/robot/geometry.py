"""The shape of a MER: dimensions from the robot spec, and where every part sits at rest.

All lengths in m, angles in rad. Frames at rest (all joints 0) are parallel to the
world (Z up, +x towards the head). Module ``i``'s body centre is on the height of the
shoulder and lift axes; ``RobotGeometry.rest_base_height`` is that height above flat
ground when the feet touch it. Module ``i``'s centre sits at ``x = -i * module_pitch``
in module 0's frame. The URDF link frame of ``module_0`` is its centre; that of
``module_i`` (i > 0) is the axis of ``pitch_{i-1}``, with the centre at
``(center_x(i), 0, 0)`` in it (a URDF child frame sits on its joint).

Per interface ``k`` (between module ``k`` and ``k+1``): the yaw axis is
``yaw_gap`` behind module ``k``'s body, a small ``yaw_link_k`` carries the pitch servo,
and the pitch axis is ``yaw_to_pitch`` further back. Per leg: the shoulder axis
(vertical) sits ``shoulder_y`` out from the body axis, the lift axis (along x) is
``legs.hip`` further out on ``hip_{i}_{s}``, and ``foot_{i}_{s}`` (the leg from the
lift axis on, with the foot) reaches ``legs.length`` out from the shoulder axis and
``legs.drop`` down to the ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

SIDES = ("L", "R")
SIDE_SIGN = {"L": 1.0, "R": -1.0}


@dataclass(frozen=True)
class Body:
    """Body dimensions.

    Attributes:
        pairs: number of leg pairs (modules), 2..10.
        module_pitch: distance between consecutive module centres, m.
        module_length, module_width, module_height: the module's body box, m.
    """

    pairs: int = 6
    module_pitch: float = 0.154
    module_length: float = 0.080
    module_width: float = 0.060
    module_height: float = 0.036


@dataclass(frozen=True)
class Legs:
    """Leg dimensions.

    Attributes:
        length: horizontal distance from the shoulder axis to the foot's contact point
            at rest (the paper's l), m.
        hip: distance from the shoulder axis out to the lift axis, m (< length).
        drop: height of the lift axis above the foot's lowest point at rest, m.
    """

    length: float = 0.084
    hip: float = 0.030
    drop: float = 0.055


@dataclass(frozen=True)
class Foot:
    """Foot shape.

    Attributes:
        type: "point" (a sphere) or "cleg" (an arc of box segments in the leg's
            vertical plane, its lowest point at the foot's contact point).
        diameter: point foot sphere diameter, m.
        arc_length, radius, width, thickness: C-leg arc (outer radius, along-x width,
            radial thickness), m.
        segments: number of convex boxes the arc is made of.
    """

    type: str = "point"
    diameter: float = 0.010
    arc_length: float = 0.070
    radius: float = 0.035
    width: float = 0.020
    thickness: float = 0.004
    segments: int = 8


@dataclass(frozen=True)
class Limits:
    """Mechanical joint ranges, rad (the servo gives effort and velocity)."""

    yaw: float = math.pi / 2          # symmetric, +-; adjacent modules touch beyond
    pitch: float = math.pi / 3        # symmetric, +-
    shoulder: float = math.pi / 3     # symmetric, +-; adjacent legs cross beyond
    lift_min: float = -math.pi / 6    # foot pressed below the rest posture
    lift_max: float = math.pi / 2     # leg vertical


# Fixed layout constants (m); part of the mechanical design, not of the spec.
YAW_GAP = 0.006        # module body end to yaw axis
YAW_TO_PITCH = 0.045   # yaw axis to pitch axis (the yaw link)
SHOULDER_OUT = 0.005   # module body side to shoulder axis
LINK_BOX = (0.036, 0.034, 0.0285)  # yaw link collision box: the pitch servo case
HIP_BOX = (0.026, 0.034, 0.020)    # hip collision box: the lift servo case (XC330)
BAR = (0.008, 0.006)   # leg bar cross-section (x, z): printed rod from the lift axis out
SHANK = 0.006          # shank square cross-section: the rod down to the foot
# The bar's collision starts this far out from the lift axis: its own lift servo's case
# (the hip box, 6 mm past the axis) then never touches it at any lift angle.
BAR_CLEAR = 0.016
SHOULDER_CASE = (0.020, 0.034, 0.026)  # shoulder servo case (XC330: W x H x D)
MARKER_LIFT = 0.010    # marker centre above the highest collision geometry


@dataclass(frozen=True)
class Box:
    """A collision box: size (x, y, z) and centre xyz in its link frame, roll about x."""

    size: tuple[float, float, float]
    xyz: tuple[float, float, float]
    roll: float = 0.0


@dataclass(frozen=True)
class Sphere:
    radius: float
    xyz: tuple[float, float, float]


@dataclass(frozen=True)
class RobotGeometry:
    """Dimensions plus the derived layout the URDF, the kinematics and the markers share."""

    body: Body = Body()
    legs: Legs = Legs()
    foot: Foot = Foot()
    limits: Limits = Limits()

    # -- layout -----------------------------------------------------------------------
    @property
    def shoulder_y(self) -> float:
        """Lateral offset of the shoulder axes from the body axis, m."""
        return self.body.module_width / 2 + SHOULDER_OUT

    @property
    def yaw_x(self) -> float:
        """x of the yaw axis in module k's frame (negative: behind), m."""
        return -(self.body.module_length / 2 + YAW_GAP)

    @property
    def pitch_x(self) -> float:
        """x of the pitch axis in yaw_link k's frame, m."""
        return -YAW_TO_PITCH

    @property
    def next_module_x(self) -> float:
        """x of module k+1's centre in the pitch frame of interface k, m."""
        return -(self.body.module_pitch - self.body.module_length / 2 - YAW_GAP - YAW_TO_PITCH)

    def center_x(self, i: int) -> float:
        """x of module i's body centre in module_i's URDF link frame, m."""
        return 0.0 if i == 0 else self.next_module_x

    @property
    def leg_reach(self) -> float:
        """Horizontal distance from the lift axis to the foot's contact point, m."""
        return self.legs.length - self.legs.hip

    @property
    def rest_base_height(self) -> float:
        """Height of every module frame above flat ground at rest with feet down, m.

        The lowest point of the foot's collision geometry (``legs.drop`` for a point
        foot; a C-leg's segment corners reach a fraction of a mm lower).
        """
        return -min(_extent(shp, -1) for shp in self.foot_shapes("L"))

    @property
    def body_length(self) -> float:
        """Tip-to-tail length of the body boxes at rest, m."""
        return (self.body.pairs - 1) * self.body.module_pitch + self.body.module_length

    def module_box(self) -> Box:
        b = self.body
        return Box((b.module_length, b.module_width, b.module_height), (0.0, 0.0, 0.0))

    def yaw_link_box(self) -> Box:
        return Box(LINK_BOX, (self.pitch_x / 2, 0.0, 0.0))

    def hip_box(self, side: str) -> Box:
        s = SIDE_SIGN[side]
        return Box(HIP_BOX, (0.0, s * (HIP_BOX[1] / 2 + 0.002), 0.0))

    def foot_shapes(self, side: str) -> list[Box | Sphere]:
        """Collision shapes of foot_{i}_{side} in its (lift axis) frame."""
        s = SIDE_SIGN[side]
        f = self.foot
        y0, z0 = s * self.leg_reach, -self.legs.drop
        if f.type == "point":
            r = f.diameter / 2
            return [Sphere(r, (0.0, y0, z0 + r))]
        # C-leg: arc in the y-z plane, centre R above the contact point, symmetric
        # about the lowest point; each segment a box tangent to the arc.
        span = f.arc_length / f.radius
        n = f.segments
        rc = f.radius - f.thickness / 2          # radius of the segment centres
        chord = 2 * f.radius * math.sin(span / n / 2) * 1.02  # slight overlap
        shapes: list[Box | Sphere] = []
        for j in range(n):
            phi = -span / 2 + (j + 0.5) * span / n  # 0 = straight down
            y = y0 + s * rc * math.sin(phi)
            z = z0 + f.radius - rc * math.cos(phi)
            shapes.append(Box((f.width, chord, f.thickness), (0.0, y, z), s * phi))
        return shapes

    def leg_shapes(self, side: str) -> list[Box]:
        """Collision shapes of leg_{i}_{side} (the rod: bar out, shank down to the foot)
        in the lift-axis frame, the same frame as ``foot_shapes``."""
        s = SIDE_SIGN[side]
        end = self.foot_shapes(side)[0].xyz   # the sphere's centre, or the arc's first box
        reach = abs(end[1])
        bar_len = max(reach - BAR_CLEAR, 1e-3)
        bar = Box((BAR[0], bar_len, BAR[1]), (0.0, s * (BAR_CLEAR + bar_len / 2), 0.0))
        shank_len = max(-end[2], 1e-3)
        shank = Box((SHANK, SHANK, shank_len), (0.0, end[1], -shank_len / 2))
        return [bar, shank]

    def shoulder_servo_box(self, side: str) -> Box:
        """The shoulder servo's case in the module frame (the case of an XC330, W along
        x, H along y, D vertical), its outer end on the shoulder axis."""
        s = SIDE_SIGN[side]
        return Box(SHOULDER_CASE, (0.0, s * (self.shoulder_y - SHOULDER_CASE[1] / 2), 0.0))

    def collision_top(self) -> float:
        """Highest point of any collision geometry at rest, in module-frame z, m."""
        tops = [self.module_box().size[2] / 2, LINK_BOX[2] / 2, HIP_BOX[2] / 2]
        tops += [_extent(shp, +1) for shp in self.foot_shapes("L")]
        return max(tops)

    @property
    def marker_z(self) -> float:
        """Marker centre height in module-frame z, m."""
        return self.collision_top() + MARKER_LIFT


def _extent(shape: Box | Sphere, sign: int) -> float:
    """Highest (sign=+1) or lowest (sign=-1) z of a shape in its link frame, m."""
    if isinstance(shape, Sphere):
        return shape.xyz[2] + sign * shape.radius
    half = (abs(shape.size[1] / 2 * math.sin(shape.roll))
            + abs(shape.size[2] / 2 * math.cos(shape.roll)))
    return shape.xyz[2] + sign * half
