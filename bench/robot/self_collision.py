"""Self-collision of the robot's parts and the largest collision-free body amplitude A_SC.

The paper's definition: a posture self-collides when two adjacent feet come closer
than 1 cm (about a foot's size). Here each foot's top-view footprint is a capsule: a
disc of the foot's radius for a point foot (so the default 1 cm foot collides exactly
when the centres are closer than 1 cm), and for a C-leg the arc's radial extent
widened by half its width. Adjacent means the same side of consecutive modules.

The real robot's legs are solid rods, and its servo cases and bodies are solid too, so
a leg can also strike the next module's leg, lift-servo case or body before any two
feet meet. ``part_clearance`` checks every URDF collision shape that can meet one of a
neighbouring module (up to two modules apart) in the same top view: module box and
shoulder servo cases, lift servo case (hip), the leg's rod, the foot, the pitch servo
case (yaw link). A_SC is the largest lateral amplitude A_b for which the pinned gait
(docs/contracts.md, lift ignored: every leg at stance height, so a contact here is one
in 3-D as well) keeps every clearance >= 0 over a whole cycle, found by a coarse scan
then bisection.

    a_sc(geometry, a_leg=pi/12, phi_lb=0.0, s_n=1.0, solids=True) -> float (rad)
    min_clearance(geometry, a_b, ...) -> float (m; < 0 means self-collision)
    part_clearance(geometry, yaw, shoulder) -> (clearance (T, P) m, part names (P, 2))
"""

from __future__ import annotations

import functools
import math

import numpy as np

from .geometry import BAR_CLEAR, RobotGeometry
from .planar import _rot, gait_angles, planar_pose

DEFAULT_A_LEG = math.pi / 12
SAMPLES = 360  # phase samples per cycle


def footprint(geometry: RobotGeometry) -> tuple[float, float]:
    """(half length along the leg, radius) of one foot's top-view capsule, m."""
    f = geometry.foot
    if f.type == "point":
        return 0.0, f.diameter / 2
    return f.radius * math.sin(min(f.arc_length / f.radius / 2, math.pi / 2)), f.width / 2


def _seg_dist(a0, a1, b0, b1) -> np.ndarray:
    """Distance between 2-D segments a0-a1 and b0-b1 (arrays (..., 2)), vectorised."""
    def pt_seg(p, s0, s1):
        d = s1 - s0
        dd = np.sum(d * d, axis=-1)
        u = np.where(dd > 0, np.sum((p - s0) * d, axis=-1) / np.where(dd > 0, dd, 1), 0.0)
        u = np.clip(u, 0.0, 1.0)[..., None]
        return np.linalg.norm(p - (s0 + u * d), axis=-1)

    def cross(o, p, q):
        return ((p[..., 0] - o[..., 0]) * (q[..., 1] - o[..., 1])
                - (p[..., 1] - o[..., 1]) * (q[..., 0] - o[..., 0]))

    dist = np.minimum.reduce([pt_seg(a0, b0, b1), pt_seg(a1, b0, b1),
                              pt_seg(b0, a0, a1), pt_seg(b1, a0, a1)])
    crossing = ((cross(a0, a1, b0) * cross(a0, a1, b1) < 0)
                & (cross(b0, b1, a0) * cross(b0, b1, a1) < 0))
    return np.where(crossing, 0.0, dist)


def adjacent_clearance(geometry: RobotGeometry, yaw, shoulder) -> np.ndarray:
    """Clearance between same-side feet of modules i and i+1, m.

    Args:
        yaw: (T, N-1), shoulder: (T, N, 2) joint angles, rad.

    Returns:
        (T, N-1, 2) clearances [side 0 = L, 1 = R]; < 0 is a self-collision.
    """
    _, headings, feet = planar_pose(geometry, yaw, shoulder)
    half, radius = footprint(geometry)
    shoulder = np.asarray(shoulder, float).reshape(feet.shape[:3])
    ang = headings[..., None] + np.stack([shoulder[..., 0], -shoulder[..., 1]], axis=-1)
    # radial (along-leg) unit vector of each foot: left (sin, cos), right (sin, -cos)
    radial = np.stack([-np.sin(ang), np.cos(ang)], axis=-1) * np.array([1, -1])[:, None]
    p0, p1 = feet - half * radial, feet + half * radial
    d = _seg_dist(p0[:, :-1], p1[:, :-1], p0[:, 1:], p1[:, 1:])
    return d - 2 * radius


# -- the whole robot seen from above: solid parts of neighbouring modules ------------------
# Every collision shape of the URDF that can meet a neighbour's, projected on the ground
# as a set of segments inflated by a radius: module box, shoulder servo cases, the lift
# servo case (hip), the leg's rod, the foot, and the pitch servo case (yaw link). Lift is
# ignored (every leg at its stance height), so a contact here is one in 3-D too; a lifted
# leg can pass over a case, so the check errs on the side of collision.


def _rect(box, sign_y: float = 1.0) -> tuple[np.ndarray, float]:
    """The 4 edges of a box's top-view rectangle (4, 2, 2) in its frame, radius 0."""
    (sx, sy, _), (cx, cy, _) = box.size, box.xyz
    c = np.array([[cx - sx / 2, cy - sy / 2], [cx + sx / 2, cy - sy / 2],
                  [cx + sx / 2, cy + sy / 2], [cx - sx / 2, cy + sy / 2]])
    return np.stack([c, np.roll(c, -1, axis=0)], axis=1), 0.0


def _seg(a, b, radius: float) -> tuple[np.ndarray, float]:
    e = np.array([a, b], float)
    return np.repeat(e[None], 4, axis=0), radius


def _place(edges: np.ndarray, origin: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Edges (4, 2, 2) in a frame at ``origin`` (T, 2) turned by ``heading`` (T,) -> (T, 4, 2, 2)."""
    c, s = np.cos(heading)[:, None, None], np.sin(heading)[:, None, None]
    x, y = edges[None, ..., 0], edges[None, ..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1) + origin[:, None, None, :]


def robot_parts(geometry: RobotGeometry, yaw, shoulder):
    """Top-view solid parts of the robot at each posture.

    Returns:
        edges (T, P, 4, 2, 2) m, radii (P,) m, module (P,) the module index a part
        moves with (a yaw link: its interface k, as k + 0.5), and names (P,).
    """
    from .geometry import BAR, SIDE_SIGN, SIDES

    g = geometry
    yaw = np.atleast_2d(np.asarray(yaw, float))
    shoulder = np.asarray(shoulder, float).reshape(yaw.shape[0], -1, 2)
    centres, headings, feet = planar_pose(g, yaw, shoulder)
    half, foot_r = footprint(g)
    out, radii, module, names = [], [], [], []

    def add(edges, radius, m, name):
        out.append(edges)
        radii.append(radius)
        module.append(m)
        names.append(name)

    body = _rect(g.module_box())[0]
    for i in range(g.body.pairs):
        add(_place(body, centres[:, i], headings[:, i]), 0.0, i, f"module_{i}")
        for j, side in enumerate(SIDES):
            sg = SIDE_SIGN[side]
            add(_place(_rect(g.shoulder_servo_box(side))[0], centres[:, i], headings[:, i]),
                0.0, i, f"module_{i}")
            axis = centres[:, i] + _rot(headings[:, i], (0.0, sg * g.shoulder_y))
            turn = headings[:, i] - sg * shoulder[:, i, j]   # the leg's frame, about the axis
            add(_place(_rect(g.hip_box(side))[0], axis, turn), 0.0, i, f"hip_{i}_{side}")
            inner = g.legs.hip + BAR_CLEAR
            rod = _seg((0.0, sg * inner), (0.0, sg * g.legs.length), BAR[0] / 2)[0]
            add(_place(rod, axis, turn), BAR[0] / 2, i, f"leg_{i}_{side}")
            toe = _seg((0.0, sg * (g.legs.length - half)), (0.0, sg * (g.legs.length + half)),
                       foot_r)[0]
            add(_place(toe, axis, turn), foot_r, i, f"foot_{i}_{side}")
    link = _rect(g.yaw_link_box())[0]
    for k in range(g.body.pairs - 1):
        joint = centres[:, k] + _rot(headings[:, k], (g.yaw_x, 0.0))
        add(_place(link, joint, headings[:, k + 1]), 0.0, k + 0.5, f"yaw_link_{k}")
    return (np.stack(out, axis=1), np.array(radii), np.array(module, float),
            np.array(names))


def _pairs(module: np.ndarray, names: np.ndarray) -> np.ndarray:
    return _pairs_of(tuple(module.tolist()), tuple(names.tolist()))


@functools.lru_cache(maxsize=32)
def _pairs_of(module: tuple, names: tuple) -> np.ndarray:
    """Part pairs that can touch and that Bullet checks: parts of different modules at most
    two apart, except a yaw link with the two module bodies it joins (its joints' links)."""
    out = []
    for a in range(len(module)):
        for b in range(a + 1, len(module)):
            dm = abs(module[a] - module[b])
            if dm == 0 or dm > 2:
                continue
            link = [n for n in (names[a], names[b]) if n.startswith("yaw_link_")]
            if link and dm == 0.5:
                k = int(link[0].rsplit("_", 1)[1])
                other = names[b] if link[0] == names[a] else names[a]
                if other in (f"module_{k}", f"module_{k + 1}"):
                    continue
            out.append((a, b))
    return np.array(out, int)


def part_clearance(geometry: RobotGeometry, yaw, shoulder,
                   horizon: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
    """Surface-to-surface clearance of every pair of solid parts that can touch, m.

    Args:
        yaw: (T, N-1), shoulder: (T, N, 2) joint angles, rad.
        horizon: pairs whose bounding circles are further apart than this (m) are not
            computed exactly: their entry is that lower bound (so ``>= horizon``).

    Returns:
        clearance (T, P) (< 0: the parts overlap) and the pairs' part names (P, 2).
    """
    edges, radii, module, names = robot_parts(geometry, yaw, shoulder)
    pairs = _pairs(module, names)
    centre = edges.mean(axis=(2, 3))                                  # (T, parts, 2)
    # parts are rigid: their bounding circles have one radius at every posture
    reach = np.linalg.norm(edges[0] - centre[0, :, None, None], axis=-1).max(axis=(1, 2))
    reach = reach + radii
    a, b = pairs[:, 0], pairs[:, 1]
    d = centre[:, a] - centre[:, b]
    gap = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2) - (reach[a] + reach[b])
    out = gap.copy()
    near = np.argwhere(gap < horizon)        # only bounding circles that nearly meet
    if len(near):
        t, k = near[:, 0], near[:, 1]
        ea = edges[t, a[k]][:, :, None]      # (M, 4, 1, 2, 2)
        eb = edges[t, b[k]][:, None, :]      # (M, 1, 4, 2, 2)
        d = _seg_dist(ea[..., 0, :], ea[..., 1, :], eb[..., 0, :], eb[..., 1, :])
        out[t, k] = d.min(axis=(1, 2)) - radii[a[k]] - radii[b[k]]
    return out, names[pairs]


def min_clearance(geometry: RobotGeometry, a_b: float, a_leg: float = DEFAULT_A_LEG,
                  phi_lb: float = 0.0, s_n: float = 1.0, samples: int = SAMPLES,
                  solids: bool = True) -> float:
    """Smallest clearance over one gait cycle at body amplitude a_b, m (< 0: collision).

    The adjacent feet by the 1 cm rule and, with ``solids``, every pair of solid parts
    of neighbouring modules (``part_clearance``).
    """
    t = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    yaw, shoulder = gait_angles(geometry.body.pairs, t, a_b, a_leg, phi_lb, s_n)
    c = float(adjacent_clearance(geometry, yaw, shoulder).min())
    if solids:
        c = min(c, float(part_clearance(geometry, yaw, shoulder)[0].min()))
    return c


def a_sc(geometry: RobotGeometry, a_leg: float = DEFAULT_A_LEG, phi_lb: float = 0.0,
         s_n: float = 1.0, tol: float = 1e-4, samples: int = SAMPLES,
         solids: bool = True) -> float:
    """The largest A_b (rad) of the gait family with no self-collision over a cycle.

    Self-collision: adjacent feet closer than the 1 cm rule allows or, with ``solids``,
    any two solid parts of neighbouring modules touching (``min_clearance``). Scans A_b
    from 0 to the yaw joint limit in 0.05 rad steps at a third of ``samples`` phases,
    then bisects the first failing step to ``tol`` at ``samples`` phases. Returns 0.0 if
    even A_b = 0 collides and the yaw limit if nothing collides below it.
    """
    def ok(a: float, n: int = samples) -> bool:
        return min_clearance(geometry, a, a_leg, phi_lb, s_n, n, solids) >= 0

    top = geometry.limits.yaw
    if not ok(0.0):
        return 0.0
    lo = 0.0
    coarse = max(samples // 3, 12)
    for a in np.arange(0.05, top + 1e-12, 0.05):
        if not ok(a, coarse):
            hi = float(a)
            break
        lo = float(a)
    else:
        if ok(top):
            return top
        hi = top
    while not ok(lo) and lo > 0:     # the finer phase grid found a contact lower down
        lo, hi = max(lo - 0.05, 0.0), lo
    while hi - lo > tol:
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo
