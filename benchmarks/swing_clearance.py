"""How high a swing lifts each robot's foot, against the steps of the stepfields.

A swing foot clears a block edge when the lowest point of its leg (foot and rod, the
URDF's collision shapes) rises above the step between the block it leaves and the block
it lands on. This prints, per lift angle, that rise for the point-leg and the C-leg
robot (the shapes rotated rigidly about the lift axis, the body held still), and the
share of neighbouring-block steps of each stepfield no higher than the C-leg's rise;
then the smallest lift that clears a given step.

    .venv/bin/python benchmarks/swing_clearance.py
"""

from __future__ import annotations

import itertools
import math
import sys

import numpy as np

from bench.robot import load_robot
from bench.robot.geometry import Box, RobotGeometry, Sphere
from bench.terrain import load_terrain

LIFTS = {"pi/6": math.pi / 6, "pi/4": math.pi / 4, "pi/3": math.pi / 3,
         "5pi/12": 5 * math.pi / 12, "pi/2": math.pi / 2}


def _lowest(shape: Box | Sphere, lift: float) -> float:
    """Lowest z (m) of a left leg's shape (lift-axis frame) after a lift of ``lift`` rad."""
    c, s = math.cos(lift), math.sin(lift)
    if isinstance(shape, Sphere):
        _, y, z = shape.xyz
        return y * s + z * c - shape.radius
    _, sy, sz = shape.size
    cr, sr = math.cos(shape.roll), math.sin(shape.roll)
    zs = []
    for b, d in itertools.product((-0.5, 0.5), repeat=2):
        y = shape.xyz[1] + b * sy * cr - d * sz * sr
        z = shape.xyz[2] + b * sy * sr + d * sz * cr
        zs.append(y * s + z * c)
    return min(zs)


def swing_rise(geometry: RobotGeometry, lift: float) -> float:
    """How far (m) a lift of ``lift`` rad raises the leg's lowest point over its stance."""
    shapes = geometry.foot_shapes("L") + geometry.leg_shapes("L")
    return min(_lowest(p, lift) for p in shapes) - min(_lowest(p, 0.0) for p in shapes)


def lift_for(geometry: RobotGeometry, rise: float) -> float:
    """The smallest lift (rad, to 0.01 deg) whose ``swing_rise`` reaches ``rise`` m; nan if none."""
    for a in np.radians(np.arange(0.0, 90.0 + 1e-9, 0.01)):
        if swing_rise(geometry, a) >= rise - 1e-9:
            return float(a)
    return math.nan


def neighbour_steps(name: str) -> np.ndarray:
    """|height difference| (m) of every pair of blocks sharing a side."""
    h = load_terrain(name).heights_m
    return np.abs(np.concatenate([np.diff(h, axis=0).ravel(), np.diff(h, axis=1).ravel()]))


def main() -> int:
    point, cleg = load_robot("mer_n6_point").geometry, load_robot("mer_n5_cleg").geometry
    steps = {t: neighbour_steps(t) for t in ("rg017", "rg032")}
    print("lift    point cm  C-leg cm  rg017 steps cleared  rg032 steps cleared")
    for name, a in LIFTS.items():
        r = swing_rise(cleg, a)
        print(f"{name:7} {100 * swing_rise(point, a):8.2f} {100 * r:9.2f} "
              f"{np.mean(steps['rg017'] <= r + 1e-9):20.2f} {np.mean(steps['rg032'] <= r + 1e-9):20.2f}")
    for t, d in steps.items():
        levels = np.unique(np.round(d, 4))
        print(f"{t}: neighbouring steps mean {100 * d.mean():.2f} cm, rms {100 * np.sqrt((d ** 2).mean()):.2f}, "
              f"max {100 * d.max():.1f}; share at or below each step height:")
        for lv in levels:
            a = lift_for(cleg, lv)
            need = "no lift" if math.isnan(a) else f"C-leg lift {math.degrees(a):.1f} deg"
            print(f"  {100 * lv:5.1f} cm  {np.mean(d <= lv + 1e-9):.2f}  {need}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
