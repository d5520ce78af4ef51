"""The robot spec: geometry, joint -> servo map, foot -> hub bit, mocap markers (TOML).

Public API::

    spec = load_robot("mer_n6_point")        # canonical name, or a path to a .toml
    spec = default_robot_spec(n_pairs=6, foot="point")
    spec.joint_names()        # ("yaw_0", ..., "pitch_0", ..., "shoulder_0_L", ..., "lift_0_L", ...)
    spec.servo("yaw_0")       # ServoEntry(joint, id, model, direction, zero)
    spec.joint_of_id(41)      # "shoulder_0_L"
    spec.foot_names(); spec.hub_bit("foot_0_L"); spec.hub_id; spec.baud
    spec.body_length; spec.leg_length; spec.geometry.rest_base_height
    spec.markers              # tuple[Marker]; joint markers + the "head" rigid body
    spec.to_toml()            # the same text the canonical files hold

The file format is documented in ``urdf/README.md``. Every field is read through
``SpecReader`` so a bad value names its field. ``[servos]``, ``[feet]`` and ``[mocap] markers``
may be left out, in which case the default ID map (docs/contracts.md) and the default
marker layout for the robot's geometry are used.

Joint angle <-> servo position: ``raw = zero + direction * angle * 4096 / (2*pi)``
(``ServoEntry.raw_from_angle`` / ``angle_from_raw``), for the 4096-count X-series.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path

from firmware_bridge.errors import SpecError
from firmware_bridge.specfile import SpecReader

from .catalog import KNOWN_MODELS, MARKER_DIAMETER
from .geometry import SIDE_SIGN, SIDES, Body, Foot, Legs, Limits, RobotGeometry

FOOT_TYPES = ("point", "cleg")
BAUD_RATES = (9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000, 4500000)
BODY_MODEL = "XL430-W250-T"
LEG_MODEL = "XC330-M288-T"
DEFAULT_HUB_ID = 200
DEFAULT_BAUD = 1000000
COUNTS_PER_REV = 4096
# Head rigid body: 4 markers, pairwise distances >= 6 mm apart (Motive needs an
# asymmetric pattern to identify it); xy in module_0's frame, dz above marker_z.
HEAD_PATTERN = ((0.032, 0.000, 0.0), (-0.008, -0.007, 0.0), (-0.030, -0.020, 0.0),
                (-0.014, 0.005, 0.012))


@dataclass(frozen=True)
class ServoEntry:
    """One joint's servo.

    Attributes:
        joint: URDF joint name.
        id: bus ID, 0..252.
        model: ROBOTIS model name (one of ``catalog.KNOWN_MODELS``).
        direction: +1 or -1; -1 when the servo turns opposite to the URDF joint axis.
        zero: raw present position (counts) at joint angle 0.
    """

    joint: str
    id: int
    model: str
    direction: int = 1
    zero: int = 2048

    def raw_from_angle(self, angle: float) -> float:
        """Raw position (counts, unrounded) for a URDF joint angle in rad."""
        return self.zero + self.direction * angle * COUNTS_PER_REV / (2 * math.pi)

    def angle_from_raw(self, raw: float) -> float:
        """URDF joint angle in rad for a raw position in counts."""
        return (raw - self.zero) * self.direction * 2 * math.pi / COUNTS_PER_REV


@dataclass(frozen=True)
class FootEntry:
    """A foot's binary contact sensor: bit ``hub_bit`` of the contact hub's state."""

    foot: str
    hub_bit: int


@dataclass(frozen=True)
class Marker:
    """A reflective mocap marker.

    Attributes:
        name: joint name for joint markers, "head_<j>" for the head rigid body.
        link: URDF link the marker is fixed to.
        offset: (x, y, z) of the marker centre in that link's frame, m.
        diameter: m.
        rigid_body: name of the Motive rigid body it belongs to ("" for none).
    """

    name: str
    link: str
    offset: tuple[float, float, float]
    diameter: float = MARKER_DIAMETER
    rigid_body: str = ""


def joint_names(n_pairs: int) -> tuple[str, ...]:
    """All actuated joints in the stable order: yaws, pitches, shoulders, lifts."""
    k = range(n_pairs - 1)
    legs = [(i, s) for i in range(n_pairs) for s in SIDES]
    return (tuple(f"yaw_{j}" for j in k) + tuple(f"pitch_{j}" for j in k)
            + tuple(f"shoulder_{i}_{s}" for i, s in legs)
            + tuple(f"lift_{i}_{s}" for i, s in legs))


def foot_names(n_pairs: int) -> tuple[str, ...]:
    return tuple(f"foot_{i}_{s}" for i in range(n_pairs) for s in SIDES)


def link_names(n_pairs: int) -> tuple[str, ...]:
    """All URDF links: modules, yaw links, hips, feet, and the legs' rods."""
    legs = [(i, s) for i in range(n_pairs) for s in SIDES]
    return (tuple(f"module_{i}" for i in range(n_pairs))
            + tuple(f"yaw_link_{k}" for k in range(n_pairs - 1))
            + tuple(f"hip_{i}_{s}" for i, s in legs) + foot_names(n_pairs)
            + tuple(f"leg_{i}_{s}" for i, s in legs))


def default_servos(n_pairs: int) -> tuple[ServoEntry, ...]:
    """The contracts.md ID map."""
    out = []
    for k in range(n_pairs - 1):
        out.append(ServoEntry(f"yaw_{k}", 1 + k, BODY_MODEL))
    for k in range(n_pairs - 1):
        out.append(ServoEntry(f"pitch_{k}", 21 + k, BODY_MODEL))
    for kind, base in (("shoulder", 41), ("lift", 61)):
        for i in range(n_pairs):
            for j, s in enumerate(SIDES):
                out.append(ServoEntry(f"{kind}_{i}_{s}", base + 2 * i + j, LEG_MODEL))
    return tuple(out)


def default_feet(n_pairs: int) -> tuple[FootEntry, ...]:
    return tuple(FootEntry(f"foot_{i}_{s}", 2 * i + j)
                 for i in range(n_pairs) for j, s in enumerate(SIDES))


def default_markers(geometry: RobotGeometry) -> tuple[Marker, ...]:
    """One marker on top of each joint's servo, plus the head rigid body.

    Every centre sits ``geometry.marker_z`` high (>= 5 mm above all collision
    geometry at rest), directly above the joint's axis.
    """
    n, z = geometry.body.pairs, geometry.marker_z
    r = lambda v: round(v, 6)  # noqa: E731 - keep the TOML short and exact
    out = [Marker(f"yaw_{k}", f"yaw_link_{k}", (0.0, 0.0, r(z))) for k in range(n - 1)]
    out += [Marker(f"pitch_{k}", f"yaw_link_{k}", (r(geometry.pitch_x), 0.0, r(z)))
            for k in range(n - 1)]
    legs = [(i, s) for i in range(n) for s in SIDES]
    out += [Marker(f"shoulder_{i}_{s}", f"hip_{i}_{s}", (0.0, 0.0, r(z))) for i, s in legs]
    out += [Marker(f"lift_{i}_{s}", f"hip_{i}_{s}",
                   (0.0, r(SIDE_SIGN[s] * geometry.legs.hip), r(z))) for i, s in legs]
    out += [Marker(f"head_{j}", "module_0", (x, y, r(z + dz)), rigid_body="head")
            for j, (x, y, dz) in enumerate(HEAD_PATTERN)]
    return tuple(out)


@dataclass(frozen=True)
class RobotSpec:
    """A complete robot: geometry, servos, feet, markers and bus settings."""

    name: str
    geometry: RobotGeometry
    servos: tuple[ServoEntry, ...]
    feet: tuple[FootEntry, ...]
    markers: tuple[Marker, ...]
    baud: int = DEFAULT_BAUD
    hub_id: int = DEFAULT_HUB_ID

    # -- named quantities ---------------------------------------------------------------
    @property
    def n_pairs(self) -> int:
        return self.geometry.body.pairs

    @property
    def body_length(self) -> float:
        """m, tip to tail at rest."""
        return self.geometry.body_length

    @property
    def leg_length(self) -> float:
        """m, the paper's l."""
        return self.geometry.legs.length

    @property
    def foot_type(self) -> str:
        return self.geometry.foot.type

    def joint_names(self) -> tuple[str, ...]:
        return joint_names(self.n_pairs)

    def foot_names(self) -> tuple[str, ...]:
        return foot_names(self.n_pairs)

    def link_names(self) -> tuple[str, ...]:
        return link_names(self.n_pairs)

    def servo(self, joint: str) -> ServoEntry:
        """The servo entry of a joint (KeyError for an unknown joint)."""
        return self._by_joint()[joint]

    def joint_of_id(self, servo_id: int) -> str:
        """The joint driven by a bus ID (KeyError for an unused ID)."""
        return self._by_id()[servo_id]

    def hub_bit(self, foot: str) -> int:
        return {f.foot: f.hub_bit for f in self.feet}[foot]

    def _by_joint(self) -> dict[str, ServoEntry]:
        return {s.joint: s for s in self.servos}

    def _by_id(self) -> dict[int, str]:
        return {s.id: s.joint for s in self.servos}

    # -- file format ---------------------------------------------------------------------
    def to_toml(self) -> str:
        """The spec as TOML text (deterministic; ``parse_robot_spec`` reads it back)."""
        g = self.geometry
        lines = ["# merbench robot spec. Format and ID map: urdf/README.md.",
                 f"name = {_q(self.name)}", ""]
        lines += _section("body", g.body)
        lines += _section("legs", g.legs)
        foot_keys = (("type", "diameter") if g.foot.type == "point" else
                     ("type", "arc_length", "radius", "width", "thickness", "segments"))
        lines += _section("foot", g.foot, foot_keys)
        lines += _section("limits", g.limits)
        lines += ["[bus]", f"baud = {self.baud}", f"hub_id = {self.hub_id}", ""]
        lines.append("[servos]  # joint = { bus ID, model, direction, raw position at angle 0 }")
        lines += [f"{s.joint} = {{ id = {s.id}, model = {_q(s.model)}, "
                  f"direction = {s.direction}, zero = {s.zero} }}" for s in self.servos]
        lines += ["", "[feet]  # foot = { bit of the contact hub's state }"]
        lines += [f"{f.foot} = {{ hub_bit = {f.hub_bit} }}" for f in self.feet]
        lines += ["", "[mocap]  # marker centre offset in the link's frame (m)",
                  "markers = ["]
        for m in self.markers:
            rb = f", rigid_body = {_q(m.rigid_body)}" if m.rigid_body else ""
            off = ", ".join(_num(v) for v in m.offset)
            lines.append(f"  {{ name = {_q(m.name)}, link = {_q(m.link)}, offset = [{off}], "
                         f"diameter = {_num(m.diameter)}{rb} }},")
        lines += ["]", ""]
        return "\n".join(lines)


def default_robot_spec(n_pairs: int = 6, foot: str = "point", name: str | None = None,
                       **geometry_overrides) -> RobotSpec:
    """The default robot for ``n_pairs`` leg pairs with point or C-legs.

    Args:
        n_pairs: leg pairs, 2..10.
        foot: "point" or "cleg".
        name: defaults to ``mer_n{n_pairs}_{foot}``.
        geometry_overrides: ``legs=Legs(...)``, ``body=...``, ``limits=...`` or a
            ``Foot`` as ``foot_shape=...``.
    """
    if not 2 <= n_pairs <= 10:
        raise SpecError(f"body.pairs: must be from 2 to 10, got {n_pairs}")
    if foot not in FOOT_TYPES:
        raise SpecError(f"foot.type: must be one of {', '.join(FOOT_TYPES)}; got {foot!r}")
    foot_shape = geometry_overrides.pop("foot_shape", Foot(type=foot))
    body = geometry_overrides.pop("body", Body())
    geometry = RobotGeometry(body=replace(body, pairs=n_pairs), foot=foot_shape,
                             **geometry_overrides)
    return RobotSpec(name or f"mer_n{n_pairs}_{foot}", geometry, default_servos(n_pairs),
                     default_feet(n_pairs), default_markers(geometry))


# -- loading -------------------------------------------------------------------------------
def parse_robot_spec(text: str, source: str = "<robot spec>") -> RobotSpec:
    """Validate and build a RobotSpec from TOML text (SpecError names the field)."""
    return _from_reader(SpecReader.from_text(text, source=source), Path(source).stem)


def load_robot_spec(path: str | Path) -> RobotSpec:
    """Validate and build a RobotSpec from a TOML file."""
    return _from_reader(SpecReader.from_file(path), Path(path).stem)


def canonical_names() -> tuple[str, ...]:
    """Names of the canonical robots shipped in ``urdf/``."""
    return tuple(f"mer_n{n}_point" for n in range(3, 9)) + ("mer_n5_cleg", "mer_n6_cleg")


def load_robot(name_or_path: str | Path) -> RobotSpec:
    """A robot spec by canonical name (e.g. "mer_n6_point") or by path to a TOML file."""
    from bench.paths import urdf_dir

    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or len(p.parts) > 1:
        return load_robot_spec(p)
    candidate = urdf_dir() / f"{name_or_path}.toml"
    if not candidate.exists():
        raise SpecError(f"unknown robot {str(name_or_path)!r}: not a file, and not one of "
                        f"{', '.join(canonical_names())}")
    return load_robot_spec(candidate)


def _from_reader(r: SpecReader, default_name: str) -> RobotSpec:
    name = r.str("name", default=default_name)
    rb = r.table("body", default={})
    body = Body(
        pairs=rb.int("pairs", default=Body.pairs, lo=2, hi=10),
        module_pitch=rb.float("module_pitch", default=Body.module_pitch, lo=0.0, lo_open=True),
        module_length=rb.float("module_length", default=Body.module_length, lo=0.0,
                               lo_open=True),
        module_width=rb.float("module_width", default=Body.module_width, lo=0.0, lo_open=True),
        module_height=rb.float("module_height", default=Body.module_height, lo=0.0,
                               lo_open=True))
    rb.finish()
    from .geometry import YAW_GAP, YAW_TO_PITCH
    min_pitch = body.module_length + YAW_GAP + YAW_TO_PITCH
    if body.module_pitch < min_pitch:
        raise rb.fail("module_pitch", f"must be at least module_length + {YAW_GAP + YAW_TO_PITCH:g}"
                      f" = {min_pitch:g} (room for the yaw and pitch servos), "
                      f"got {body.module_pitch:g}")
    rl = r.table("legs", default={})
    length = rl.float("length", default=Legs.length, lo=0.0, lo_open=True)
    legs = Legs(length=length,
                hip=rl.float("hip", default=Legs.hip, lo=0.0, hi=length),
                drop=rl.float("drop", default=Legs.drop, lo=0.0, lo_open=True))
    rl.finish()
    if body.module_height / 2 >= legs.drop:
        raise rl.fail("drop", f"must exceed half the module height ({body.module_height / 2:g}) "
                      f"so the body clears flat ground, got {legs.drop:g}")
    rf = r.table("foot", default={})
    ftype = rf.str("type", default="point", choices=FOOT_TYPES)
    if ftype == "point":
        foot = Foot(type="point", diameter=rf.float("diameter", default=Foot.diameter, lo=0.0,
                                                    lo_open=True))
    else:
        radius = rf.float("radius", default=Foot.radius, lo=0.0, lo_open=True)
        foot = Foot(type="cleg",
                    arc_length=rf.float("arc_length", default=Foot.arc_length, lo=0.0,
                                        hi=1.5 * math.pi * radius, lo_open=True),
                    radius=radius,
                    width=rf.float("width", default=Foot.width, lo=0.0, lo_open=True),
                    thickness=rf.float("thickness", default=Foot.thickness, lo=0.0,
                                       hi=radius, lo_open=True),
                    segments=rf.int("segments", default=Foot.segments, lo=2, hi=32))
    rf.finish()
    rlim = r.table("limits", default={})
    limits = Limits(**{f.name: rlim.float(f.name, default=f.default, lo=-math.pi, hi=math.pi)
                       for f in fields(Limits)})
    rlim.finish()
    geometry = RobotGeometry(body=body, legs=legs, foot=foot, limits=limits)
    n = body.pairs

    rbus = r.table("bus", default={})
    baud = rbus.int("baud", default=DEFAULT_BAUD)
    if baud not in BAUD_RATES:
        raise rbus.fail("baud", f"must be one of {', '.join(map(str, BAUD_RATES))}; got {baud}")
    hub_id = rbus.int("hub_id", default=DEFAULT_HUB_ID, lo=0, hi=252)
    rbus.finish()

    if r.has("servos"):
        rs = r.table("servos")
        servos, used = [], {}
        for joint in joint_names(n):
            e = rs.table(joint)
            sid = e.int("id", lo=0, hi=252)
            if sid in used:
                raise e.fail("id", f"ID {sid} is already used by servos.{used[sid]}")
            used[sid] = joint
            servos.append(ServoEntry(
                joint, sid, e.str("model", choices=KNOWN_MODELS),
                direction=e.int("direction", default=1, lo=-1, hi=1),
                zero=e.int("zero", default=2048, lo=0, hi=COUNTS_PER_REV - 1)))
            if servos[-1].direction == 0:
                raise e.fail("direction", "must be 1 or -1, got 0")
            e.finish()
        rs.finish()
        if hub_id in used:
            raise rbus.fail("hub_id", f"ID {hub_id} is already used by servos.{used[hub_id]}")
    else:
        servos = list(default_servos(n))
    if r.has("feet"):
        rfe = r.table("feet")
        feet, bits = [], {}
        for fname in foot_names(n):
            e = rfe.table(fname)
            bit = e.int("hub_bit", lo=0, hi=31)
            if bit in bits:
                raise e.fail("hub_bit", f"bit {bit} is already used by feet.{bits[bit]}")
            bits[bit] = fname
            feet.append(FootEntry(fname, bit))
            e.finish()
        rfe.finish()
    else:
        feet = list(default_feet(n))
    rm = r.table("mocap", default={})
    if rm.has("markers"):
        links = set(link_names(n))
        markers, names = [], set()
        for e in rm.tables("markers"):
            mname = e.str("name")
            if mname in names:
                raise e.fail("name", f"marker {mname!r} is defined twice")
            names.add(mname)
            link = e.str("link")
            if link not in links:
                raise e.fail("link", f"no link {link!r} in a {n}-pair robot")
            off = e.list("offset")
            if len(off) != 3 or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                        and math.isfinite(v) for v in off):
                raise e.fail("offset", f"must be 3 numbers [x, y, z] in m, got {off!r}")
            markers.append(Marker(mname, link, tuple(float(v) for v in off),
                                  e.float("diameter", default=MARKER_DIAMETER, lo=0.0,
                                          lo_open=True),
                                  e.str("rigid_body", default="")))
            e.finish()
    else:
        markers = list(default_markers(geometry))
    rm.finish()
    r.finish()
    return RobotSpec(name, geometry, tuple(servos), tuple(feet), tuple(markers), baud, hub_id)


# -- TOML writing helpers -------------------------------------------------------------------
def _q(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _num(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    v = float(v)
    return repr(v + 0.0)  # repr round-trips exactly; + 0.0 turns -0.0 into 0.0


def _section(title: str, obj, keys=None) -> list[str]:
    keys = keys or [f.name for f in fields(obj)]
    out = [f"[{title}]"]
    for k in keys:
        v = getattr(obj, k)
        out.append(f"{k} = {_q(v) if isinstance(v, str) else _num(v)}")
    return out + [""]
