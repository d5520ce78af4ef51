"""``servos.csv`` and ``contacts.csv`` of a real robot, rebuilt from its bus traffic.

Same files, same columns and same rates as a simulated run's (``servos``, ``contacts``),
but the values come from a ``firmware_bridge.bus_monitor.BusMonitor`` following the
tapped traffic: goals from what the firmware wrote, present position, velocity and
current from the devices' read replies (the last value each reported; an empty cell
until it has reported one), the contact mask from the hub's replies. Every row due is
written, at its own due time, with the state the traffic stamped before it had built
(``record(t)``: the rows due up to ``t``), so the rows do not depend on when the tap's
bookkeeping gets the CPU (it runs at normal priority, behind the forwarding and the
kernel's pty workers). Angles are joint
angles as in a simulated run: the register value, less Homing Offset, reversed by Drive
Mode's direction bit, less the joint's zero, times its direction (docs/contracts.md).
"""

from __future__ import annotations

import math

import numpy as np

from .base import Recorder, read_back
from .contacts import NAME as CONTACTS, RATE_HZ as CONTACTS_HZ, columns as contact_columns
from .servos import NAME as SERVOS, RATE_HZ as SERVOS_HZ, columns as servo_columns

TWO_PI = 2 * math.pi
COUNTS_PER_REV = 4096


class RebuiltServoRecorder(Recorder):
    """``servos.csv`` from the monitor, for ``robot``'s joints in robot-spec order."""

    name = SERVOS
    rate_hz = SERVOS_HZ

    def __init__(self, rd, robot, monitor):
        self.monitor = monitor
        self.joints = robot.joint_names()
        entries = [robot.servo(j) for j in self.joints]
        self.ids = [e.id for e in entries]
        self.zero = [e.zero * TWO_PI / COUNTS_PER_REV for e in entries]
        self.dir = [float(e.direction) for e in entries]
        self.log = rd.csv(SERVOS, servo_columns(self.joints))
        self.rows = RowClock(SERVOS_HZ)

    def _joint(self, k: int, name: str, raw: int | None) -> float:
        """Position register ``raw`` of servo k -> joint angle, rad (NaN for None)."""
        if raw is None:
            return math.nan
        m, i = self.monitor, self.ids[k]
        sign = -1.0 if (m.written(i, "Drive Mode") or 0) & 1 else 1.0
        homing = m.to_si(i, "Homing Offset", m.written(i, "Homing Offset") or 0)
        pos = m.to_si(i, name, raw)
        shaft = (pos - math.pi * (1 - sign) - homing) * sign
        return (shaft - self.zero[k]) * self.dir[k]

    def row(self) -> tuple[list[float], list[float], list[float], list[float]]:
        """(goal, present, velocity, current) per joint now; NaN where unknown."""
        m = self.monitor
        goal, present, vel, cur = [], [], [], []
        for k, i in enumerate(self.ids):
            goal.append(self._joint(k, "Goal Position", m.written(i, "Goal Position")))
            present.append(self._joint(k, "Present Position", m.reported(i, "Present Position")))
            sign = -1.0 if (m.written(i, "Drive Mode") or 0) & 1 else 1.0
            v = m.reported(i, "Present Velocity")
            vel.append(math.nan if v is None else m.to_si(i, "Present Velocity", v)
                       * sign * self.dir[k])
            c = m.reported(i, "Present Current") if m.has(i, "Present Current") else None
            cur.append(math.nan if c is None else m.to_si(i, "Present Current", c))
        return goal, present, vel, cur

    def record(self, t: float, wall: float = None) -> None:
        """Write the rows due up to ``t`` s (each with the monitor's state now)."""
        n = self.rows.due(t)
        if not n:
            return
        goal, present, vel, cur = self.row()
        cells = []
        for g, p, v, c in zip(goal, present, vel, cur):
            cells += [_cell(g, 5), _cell(p, 5), _cell(v, 4), _cell(c, 4)]
        for row_t in self.rows.take(n):
            self.log.write([f"{row_t:.6f}", *cells])

    def goals(self) -> tuple[np.ndarray, np.ndarray]:
        """(sample times (n,) s, the first joint's goal (n,) rad; NaN before the firmware
        wrote one) written so far (read back from the CSV: a tapped run of hours keeps
        nothing in memory)."""
        if not self.joints:
            return np.zeros(0), np.zeros(0)
        g = read_back(self.log, (f"{self.joints[0]}_goal",))[:, 0]
        return np.arange(len(g)) / SERVOS_HZ, g


class RebuiltContactRecorder(Recorder):
    """``contacts.csv`` from the hub's Contact Mask as it reported it."""

    name = CONTACTS
    rate_hz = CONTACTS_HZ

    def __init__(self, rd, robot, monitor):
        self.monitor = monitor
        self.hub = robot.hub_id
        feet = sorted(robot.feet, key=lambda f: f.hub_bit)
        self.feet = [f.foot for f in feet]
        self.bits = [f.hub_bit for f in feet]
        self.log = rd.csv(CONTACTS, contact_columns(self.feet))
        self.rows = RowClock(CONTACTS_HZ)

    def record(self, t: float, wall: float = None) -> None:
        """Write the rows due up to ``t`` s (each with the hub's mask as reported now)."""
        n = self.rows.due(t)
        if not n:
            return
        mask = self.monitor.reported(self.hub, "Contact Mask")
        if mask is None:
            cells = ["", *([""] * len(self.feet))]
        else:
            cells = [mask, *(int(bool(mask >> b & 1)) for b in self.bits)]
        for row_t in self.rows.take(n):
            self.log.write([f"{row_t:.6f}", *cells])

    def matrix(self) -> tuple[np.ndarray, np.ndarray]:
        """(sample times (n,) s, contacts (n, feet) bool) of the rows the hub reported
        (read back from the CSV)."""
        if not self.feet:
            return np.zeros(0), np.zeros((0, 0), bool)
        a = read_back(self.log, self.feet)
        m = a[~np.isnan(a).any(axis=1)] > 0.5
        return np.arange(len(m)) / CONTACTS_HZ, m


class RowClock:
    """Rows due at ``k / rate_hz`` s, k = 0, 1, ...: every one is written (unlike a
    simulated run's ``Schedule``, which drops the samples a slow caller missed)."""

    def __init__(self, rate_hz: float):
        self.rate_hz = float(rate_hz)
        self.k = 0                  # the next row's index

    def due(self, t: float) -> int:
        """How many rows are due up to ``t`` s and not yet written."""
        return max(0, math.floor(t * self.rate_hz + 1e-6) + 1 - self.k)

    def take(self, n: int) -> list[float]:
        """The next ``n`` rows' times, s (marked written)."""
        times = [(self.k + j) / self.rate_hz for j in range(n)]
        self.k += n
        return times


def _cell(v: float, digits: int) -> str:
    return "" if math.isnan(v) else f"{v:.{digits}f}"
