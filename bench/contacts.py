"""Foot contact sensing: the binary contact sensors on the feet, and contact quality.

A foot is in contact while the summed normal force between that foot's link and the
terrain bodies exceeds a threshold (contacts with anything else, e.g. another link of
the robot, do not count). Feet are kept in the robot spec's hub-bit order, so bit k of
``mask`` is the hub's bit k. One ``getContactPoints`` per sample serves all feet and the
penetration metric.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from firmware_bridge.servo_io import ContactState

from .engine import Engine

DEFAULT_THRESHOLD = 0.05  # N; a binary foot switch closes on a few grams-force


class FootContacts:
    """Contact state of the feet against the terrain.

    Args:
        engine: the robot's engine.
        foot_links: foot link names, indexed by hub bit (``foot_links[k]`` is bit k).
        terrain_bodies: body ids of the terrain (floor and blocks).
        threshold: normal force (N) above which a foot counts as in contact.
    """

    def __init__(self, engine: Engine, foot_links: Sequence[str],
                 terrain_bodies: Iterable[int], threshold: float = DEFAULT_THRESHOLD):
        if threshold < 0:
            raise ValueError("contact threshold must be non-negative")
        self.engine = engine
        self.foot_links = tuple(foot_links)
        self.threshold = float(threshold)
        self.n = len(self.foot_links)
        idx = engine.indices(self.foot_links)
        # link index (+1, so the base -1 maps to 0) -> foot slot, or -1
        self._slot = np.full(max(engine.link_index.values()) + 2, -1, dtype=np.int64)
        for k, i in enumerate(idx):
            self._slot[i + 1] = k
        terrain = np.array(sorted(set(terrain_bodies)), dtype=np.int64)
        self._is_terrain = np.zeros(int(terrain.max()) + 2 if terrain.size else 1, bool)
        self._is_terrain[terrain] = True
        self._slot_list = self._slot.tolist()
        self._terrain_list = self._is_terrain.tolist()
        self.forces = np.zeros(self.n)           # N, per foot, at the last sample
        self.touchdowns = [0] * self.n           # off -> on transitions per foot
        self.penetration = 0.0                    # m, deepest robot-terrain contact now
        self.max_penetration = 0.0                # m, deepest since start
        self._mask = 0
        self._state: ContactState | None = None     # state(), until the mask changes

    def sample(self) -> None:
        """Read the contacts once and update forces, mask, touchdowns, penetration."""
        forces = [0.0] * self.n
        pen = 0.0
        slot, is_terrain, n_terrain = self._slot_list, self._terrain_list, len(self._terrain_list)
        # plain Python: a few to a few dozen contacts, where numpy's call overhead dominates
        for c in self.engine.contacts():
            b = c[2]
            if b < n_terrain and is_terrain[b]:
                if -c[8] > pen:
                    pen = -c[8]
                k = slot[c[3] + 1]
                if k >= 0:
                    forces[k] += c[9]
        mask = 0
        old = self._mask
        thr = self.threshold
        for k, f in enumerate(forces):
            if f > thr:
                mask |= 1 << k
                if not old >> k & 1:
                    self.touchdowns[k] += 1
        if mask != old:
            self._state = None          # touchdowns only move with the mask
        self._mask = mask
        self.forces = np.array(forces)
        self.penetration = pen
        if pen > self.max_penetration:
            self.max_penetration = pen

    @property
    def in_contact(self) -> np.ndarray:
        """Bool per foot (hub-bit order) at the last sample."""
        return (self._mask >> np.arange(self.n)) & 1 == 1

    def state(self) -> ContactState:
        """The hub's view: contact mask (bit k = foot k) and touchdown counters."""
        if self._state is None:
            self._state = ContactState(mask=self._mask, touchdowns=tuple(self.touchdowns))
        return self._state
