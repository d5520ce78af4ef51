"""Per-step diagnostics of a trial: what touches the terrain, the servos' torque and
tracking, per-foot slip and the body's clearance over the blocks.

``DiagnosticsRecorder(world)`` samples after every physics step of the gait (the trial
calls ``sample()``); ``finish()`` returns a ``Diagnostics`` with the per-step arrays and
the summary figures docs/fidelity.md reports. Everything is read through the World's
named quantities; no pybullet here.

Slip (the paper's d1 and d2, Fig. 4C): the velocity of the foot's material point at
each terrain contact, its component in the contact plane, integrated over the steps the
foot touches the terrain; d1 is the slip towards the robot's start heading (forward),
d2 the slip backward, both per foot and per gait period, m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Diagnostics:
    """Per-step arrays (S steps) and their summaries. SI units.

    Attributes:
        t: (S,) sim time of each sample, s.
        link_names, joint_names, foot_names: the row orders below.
        normal, friction: (S, links) terrain normal force and friction force magnitude, N.
        self_normal: (S, links) normal force of contacts between the robot's own links, N.
        torque_demand, torque_motor, torque_applied: (S, joints) the servo controller's
            unlimited demand, the motor's torque after its limits, and what the engine
            applied, N.m (joint coordinate).
        torque_bound: (S, joints) the force bound handed to the engine, N.m.
        goal, angle: (S, joints) commanded goal and joint angle, rad.
        slip: (S, feet, 2) horizontal slip velocity of each foot's contact point, m/s
            (0 when not touching).
        clearance: (S, body links) lowest point of each body link over the blocks, m.
        body_links: names of the clearance columns (modules, yaw links, hips).
        period: gait period, s; t0: time of the first gait tick, s; heading: start yaw.
        weight: robot weight, N.
        dt: sample interval, s.
    """

    t: np.ndarray
    link_names: tuple[str, ...]
    joint_names: tuple[str, ...]
    foot_names: tuple[str, ...]
    body_links: tuple[str, ...]
    normal: np.ndarray
    friction: np.ndarray
    self_normal: np.ndarray
    torque_demand: np.ndarray
    torque_motor: np.ndarray
    torque_applied: np.ndarray
    torque_bound: np.ndarray
    goal: np.ndarray
    angle: np.ndarray
    slip: np.ndarray
    clearance: np.ndarray
    period: float
    t0: float
    heading: float
    weight: float
    dt: float

    # -- summaries ---------------------------------------------------------------------
    def touch_fraction(self, threshold: float = 0.05) -> dict[str, float]:
        """Per link: fraction of steps it presses on the terrain (> threshold N)."""
        return dict(zip(self.link_names, (self.normal > threshold).mean(axis=0).tolist()))

    def load_share(self) -> dict[str, float]:
        """Per link: its share of the time-integrated terrain normal force."""
        tot = self.normal.sum()
        share = self.normal.sum(axis=0) / tot if tot > 0 else np.zeros(len(self.link_names))
        return dict(zip(self.link_names, share.tolist()))

    def body_load_share(self) -> float:
        """Share of the terrain's normal force carried by anything but the feet."""
        feet = set(self.foot_names)
        share = self.load_share()
        return float(sum(v for k, v in share.items() if k not in feet))

    def at_limit(self, margin: float = 0.02) -> dict[str, float]:
        """Per joint: fraction of steps the motor's limits cut the controller's demand
        (|motor| < (1 - margin) |demand|)."""
        cut = np.abs(self.torque_motor) < (1 - margin) * np.abs(self.torque_demand)
        cut &= np.abs(self.torque_demand) > 1e-3
        return dict(zip(self.joint_names, cut.mean(axis=0).tolist()))

    def tracking_rms(self) -> dict[str, float]:
        """Per joint: RMS of goal - angle over the gait, rad."""
        e = self.goal - self.angle
        return dict(zip(self.joint_names, np.sqrt(np.mean(e * e, axis=0)).tolist()))

    def slip_per_period(self) -> tuple[np.ndarray, np.ndarray]:
        """(d1, d2), each (periods, feet), m: forward and backward slip of each foot per
        whole gait period."""
        fwd = np.array([math.cos(self.heading), math.sin(self.heading)])
        along = self.slip @ fwd * self.dt                       # (S, feet) m per step
        k = np.floor((self.t - self.t0 - 1e-9) / self.period).astype(int)
        n = int(k.max()) + 1 if k.size else 0
        d1 = np.zeros((n, len(self.foot_names)))
        d2 = np.zeros_like(d1)
        for j in range(n):
            a = along[k == j]
            d1[j] = np.clip(a, 0, None).sum(axis=0)
            d2[j] = -np.clip(a, None, 0).sum(axis=0)
        whole = int(math.floor((self.t[-1] - self.t0 + self.dt / 2) / self.period)) if self.t.size else 0
        return d1[:whole], d2[:whole]

    def summary(self) -> dict:
        """The figures of docs/fidelity.md, as plain numbers."""
        d1, d2 = self.slip_per_period()
        at = self.at_limit()
        tr = self.tracking_rms()
        by_kind = lambda d, kind: float(np.mean([v for k, v in d.items() if k.startswith(kind)]))  # noqa: E731
        touch = self.touch_fraction()
        body_touch = [v for k, v in touch.items() if not k.startswith("foot_")]
        return {
            "body_load_share": self.body_load_share(),
            "body_links_touching_mean": float(np.sum(body_touch)),
            "head_touch_fraction": touch.get("module_0", 0.0),
            "clearance_min_m": float(self.clearance.min()) if self.clearance.size else math.nan,
            "clearance_median_m": float(np.median(self.clearance.min(axis=1))) if self.clearance.size else math.nan,
            "at_limit_lift": by_kind(at, "lift_"), "at_limit_shoulder": by_kind(at, "shoulder_"),
            "at_limit_yaw": by_kind(at, "yaw_"), "at_limit_pitch": by_kind(at, "pitch_"),
            "tracking_rms_lift": by_kind(tr, "lift_"), "tracking_rms_shoulder": by_kind(tr, "shoulder_"),
            "tracking_rms_yaw": by_kind(tr, "yaw_"),
            "d1_m": float(d1.mean()) if d1.size else math.nan,
            "d2_m": float(d2.mean()) if d2.size else math.nan,
            "self_contact_steps": float((self.self_normal > 0).any(axis=1).mean()),
        }

    def save(self, path) -> None:
        """All arrays and names in one ``.npz``."""
        np.savez_compressed(path, **{k: np.asarray(v) for k, v in self.__dict__.items()})


class DiagnosticsRecorder:
    """Samples a World after each physics step; see the module docstring."""

    def __init__(self, world, every: int = 1):
        if every < 1:
            raise ValueError("diagnostics_every must be at least 1")
        self.w = world
        self.every = every
        self.feet = world.foot_names
        # the body: modules, yaw links, hips (not the feet, nor the legs' rods above them)
        self.body_links = tuple(n for n in world.link_names
                                if not n.startswith(("foot_", "leg_")))
        self._foot_row = {world.link_names.index(f): k for k, f in enumerate(self.feet)}
        self.rows: dict[str, list] = {k: [] for k in (
            "t", "normal", "friction", "self_normal", "demand", "motor", "bound", "applied",
            "goal", "angle", "slip", "clearance")}
        self.t0 = None

    def sample(self) -> None:
        w, r = self.w, self.rows
        if self.t0 is None:          # the first sample is the first step of the gait
            self.t0 = w.time - self.every * w.dt
        r["t"].append(w.time)
        normal, friction, own, points = w.link_contacts()
        r["normal"].append(normal)
        r["friction"].append(friction)
        r["self_normal"].append(own)
        demand, motor, bound, applied = w.joint_torques()
        r["demand"].append(demand)
        r["motor"].append(motor)
        r["bound"].append(bound)
        r["applied"].append(applied)
        goal, _, _, _ = w.servo_table()
        r["goal"].append(goal)
        r["angle"].append(w.joint_positions())
        slip = np.zeros((len(self.feet), 2))
        touching = [(self._foot_row[row], pos, nrm) for row, pos, nrm, f in points
                    if row in self._foot_row and f > 0]
        if touching:
            com, lin, ang = w.link_velocities(tuple(self.feet[k] for k, _, _ in touching))
            for j, (k, pos, nrm) in enumerate(touching):
                v = lin[j] + np.cross(ang[j], np.asarray(pos) - com[j])
                n = np.asarray(nrm)
                vt = v - np.dot(v, n) * n
                slip[k] = vt[:2]        # a foot touching at several points: the last one
        r["slip"].append(slip)
        r["clearance"].append(w.clearance(self.body_links))

    def finish(self, cfg, robot) -> Diagnostics:
        r = self.rows
        a = {k: np.asarray(v, float) for k, v in r.items()}
        w = self.w
        return Diagnostics(
            t=a["t"], link_names=w.link_names, joint_names=w.joint_names, foot_names=self.feet,
            body_links=self.body_links, normal=a["normal"], friction=a["friction"],
            self_normal=a["self_normal"], torque_demand=a["demand"], torque_motor=a["motor"],
            torque_applied=a["applied"], torque_bound=a["bound"], goal=a["goal"],
            angle=a["angle"], slip=a["slip"], clearance=a["clearance"], period=cfg.period_s,
            t0=self.t0 if self.t0 is not None else w.time, heading=w.start.yaw,
            weight=w.weight(), dt=self.every * w.dt)
