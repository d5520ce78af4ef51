"""The blocks' material: the contact compliance of XPS foam under a robot's foot.

The lab's stepfield blocks are extruded polystyrene insulating sheathing (ASTM C578
Type X, e.g. FOAMULAR 150: compressive resistance 15 psi = 104 kPa at yield or 10 %
strain). Under a 1 cm sphere foot carrying a stance foot's share of the robot's weight
(about 2.6 N for the 1.56 kg, 12-legged MER), an elastic (Hertz) contact would press at
about 1 MPa, ten times the yield: the foam crushes, and the foot sinks until the cap's
area carries the load at the yield stress. A sphere of radius R pressed a depth d into
a fully yielded half-space carries F = 2 pi R d sigma_y, a linear spring of stiffness
k = 2 pi R sigma_y (3.3 kN/m, 0.8 mm deep under 2.6 N). The crushed foam does not spring
back, so the contact is damped critically for the mass it carries, c = 2 sqrt(k m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

XPS_YIELD = 104e3  # Pa, ASTM C578 Type X minimum compressive resistance (15 psi)


@dataclass(frozen=True)
class FoamContact:
    """A compliant contact: stiffness (N/m per contact point) and damping (N s/m)."""

    stiffness: float
    damping: float

    def sink(self, load: float) -> float:
        """Static indentation (m) under ``load`` (N)."""
        return load / self.stiffness


def foam_contact(foot_radius: float, carried_mass: float,
                 yield_stress: float = XPS_YIELD) -> FoamContact:
    """The contact of a sphere foot on crushable foam, critically damped.

    Args:
        foot_radius: the foot sphere's radius, m.
        carried_mass: the mass one foot carries in stance, kg (the robot's mass over
            its stance feet).
        yield_stress: the foam's compressive resistance at yield, Pa.

    Raises:
        ValueError: a non-positive argument.
    """
    if not (foot_radius > 0 and carried_mass > 0 and yield_stress > 0):
        raise ValueError("foot radius, carried mass and yield stress must be positive")
    k = 2.0 * math.pi * foot_radius * yield_stress
    return FoamContact(k, 2.0 * math.sqrt(k * carried_mass))
