"""How a servo moves on a bus with no world behind it (``merbench bus serve``).

There is no load and no physics, only the servo's own behaviour that a firmware can
see: with torque off the shaft stays where it is, whatever Goal Position says; with
torque on it travels to the goal at a constant speed (Profile Velocity, or the goal
distance over Profile Velocity's time with a time-based profile, or Velocity Limit when
Profile Velocity is 0), reporting Moving and a present velocity on the way and In
Position on arrival; in Velocity mode it turns at Goal Velocity. There is no
acceleration phase, no following error and no current or PWM: the PWM and Current
modes hold still. Positions are the physics' present-position coordinate (rad), as in
``ServoState``.
"""

from __future__ import annotations

import math
from typing import Callable

from ..servo_io import MovingStatus, OperatingMode, ServoCommand, ServoState

_POSITION_MODES = (OperatingMode.POSITION, OperatingMode.EXTENDED_POSITION,
                   OperatingMode.CURRENT_BASED_POSITION)
FALLBACK_SPEED = 2.0 * math.pi     # rad/s, when Profile Velocity and Velocity Limit are 0


class IdleMotion:
    """One bus-only servo's shaft.

    Args:
        clock: time in seconds.
        position: the shaft's start position (rad, present-position coordinate).

    Call ``advance(cmd)`` with the command in force *before* it changes (the motion up
    to now happened under it), and ``state(cmd, voltage)`` to read.
    """

    def __init__(self, clock: Callable[[], float], position: float = math.pi):
        self.clock = clock
        self.position = float(position)
        self.velocity = 0.0
        self._t = clock()
        self._goal: float | None = None      # goal the current travel was planned for
        self._speed = 0.0
        self._state: ServoState | None = None
        self._key: tuple | None = None
        self._key_cmd: ServoCommand | None = None

    def advance(self, cmd: ServoCommand, now: float | None = None) -> None:
        """Move the shaft from the last call to ``now`` under ``cmd``."""
        now = self.clock() if now is None else now
        dt = max(0.0, now - self._t)
        self._t = now
        self.velocity = 0.0
        if not cmd.torque_enabled:
            self._goal = None                # torque off: the shaft holds; replan on torque on
            return
        mode = cmd.operating_mode
        if mode == OperatingMode.VELOCITY:
            v = cmd.goal_velocity
            if cmd.velocity_limit > 0:
                v = max(-cmd.velocity_limit, min(cmd.velocity_limit, v))
            self.position += v * dt
            self.velocity = v
            return
        if mode not in _POSITION_MODES:
            return
        goal = cmd.goal_position
        if mode == OperatingMode.POSITION:
            goal = max(cmd.min_position, min(cmd.max_position, goal))
        if goal != self._goal:
            self._goal = goal
            self._speed = self._plan_speed(cmd, abs(goal - self.position))
        d = goal - self.position
        step = self._speed * dt
        if abs(d) <= step:
            self.position = goal
        else:
            self.position += math.copysign(step, d)
            self.velocity = math.copysign(self._speed, d)

    @staticmethod
    def _plan_speed(cmd: ServoCommand, distance: float) -> float:
        pv = cmd.profile_velocity
        if cmd.time_based_profile and pv > 0:
            return distance / pv if distance > 0 else FALLBACK_SPEED
        if pv > 0:
            return pv
        return cmd.velocity_limit if cmd.velocity_limit > 0 else FALLBACK_SPEED

    def moving(self, cmd: ServoCommand) -> bool:
        """Moving (e-manual Moving(122)): the speed is above Moving Threshold."""
        self.advance(cmd)
        return abs(self.velocity) > cmd.moving_threshold or self._travelling(cmd)

    def _travelling(self, cmd: ServoCommand) -> bool:
        return (cmd.torque_enabled and cmd.operating_mode in _POSITION_MODES
                and self._goal is not None and self.position != self._goal)

    def state(self, cmd: ServoCommand, input_voltage: float) -> ServoState:
        """The shaft as the servo reports it now; the same object while nothing changed."""
        self.advance(cmd)
        key = (self.position, self.velocity, input_voltage)
        if key == self._key and cmd is self._key_cmd and self._state is not None:
            return self._state
        travelling = self._travelling(cmd)
        status = MovingStatus(0)
        if travelling:
            status |= MovingStatus.PROFILE_ONGOING | MovingStatus.PROFILE_RECTANGULAR
        elif cmd.torque_enabled and cmd.operating_mode in _POSITION_MODES:
            status |= MovingStatus.IN_POSITION
        self._key, self._key_cmd = key, cmd
        self._state = ServoState(
            present_position=self.position, present_velocity=self.velocity,
            moving=abs(self.velocity) > cmd.moving_threshold or travelling,
            moving_status=status, input_voltage=input_voltage,
            torque_enabled=cmd.torque_enabled, position_trajectory=self.position,
            velocity_trajectory=self.velocity, reboot_count=cmd.reboot_count)
        return self._state
