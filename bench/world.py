"""The simulated world: one robot on one terrain, its servos, its feet, and the clock.

``World(robot, terrain, physics, seed, start)`` builds a PyBullet DIRECT client with the
stepfield, the robot resting on the blocks under it, a ``ServoBank`` for its servos and
``FootContacts`` for its feet. ``step()`` advances one physics step; every
``rate / servo_rate`` steps it first reads the joints, adopts changed servo commands,
runs the servo firmware and sets the motors.

The bus side plugs in through ``bind_servo`` / ``bind_contact_hub`` (the seam of
docs/contracts.md): the world polls each bound device's ``command_version`` at the servo
rate and sets its ``state_source``. A bus in another process plugs in through
``attach_seam`` (``firmware_bridge.shared_io``): the world takes changed commands from
it at the servo rate and publishes states, contacts and sim time into it. In-process
controllers may call ``set_command``.

Deterministic: the same specs, seed and command sequence give an identical trajectory
(``deterministicOverlappingPairs=1``, no saveState/restoreState, a fresh client per
world, randomness only from ``seed``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import pybullet as p

from firmware_bridge.errors import MerbenchError
from firmware_bridge.servo_io import ContactState, ServoCommand, ServoState

from .contacts import DEFAULT_THRESHOLD, FootContacts
from .engine import Engine
from .servo_model import ServoBank, load_servo_models

TWO_PI = 2.0 * math.pi
COUNTS_PER_REV = 4096
CLEARANCE = 0.0005  # m, gap left under the lowest link when placing the robot


@dataclass(frozen=True)
class PhysicsSettings:
    """How the world is stepped. Rates in Hz; ``rate`` must be an integer multiple of
    ``servo_rate`` and of ``contact_rate``. The defaults are chosen by measurement
    (docs/physics.md)."""

    rate: float = 500.0               # physics steps per second
    servo_rate: float = 500.0         # servo firmware updates per second
    contact_rate: float = 500.0       # foot-contact samples per second
    solver_iterations: int = 50
    gravity: float = 9.81             # m/s^2
    terrain_friction: float = 0.8     # Coulomb friction of the terrain
    robot_friction: float = 1.0       # of every robot link (Bullet multiplies the two)
    body_friction: float | None = None  # of the links that are not feet (None: robot_friction)
    foot_rolling_friction: float = 0.0  # rolling and spinning friction of the feet (m;
    foot_spinning_friction: float = 0.0  # Bullet's torsional terms, off by default)
    self_collision: bool = True       # the robot's links collide with each other (all
                                      # pairs but those joined by one joint)
    contact_threshold: float = DEFAULT_THRESHOLD  # N, foot switch
    terrain_method: str = "boxes"
    terrain_stiffness: float | None = None  # N/m per contact point, the blocks' material
    terrain_damping: float | None = None    # N s/m (None, None: Bullet's rigid contact)
    rotor_inertia: bool = True        # add each servo's reflected rotor inertia to its joint

    def steps_per(self, sub_rate: float, what: str) -> int:
        """Physics steps per period of ``sub_rate``; raise unless an exact integer."""
        if not (self.rate > 0 and sub_rate > 0):
            raise MerbenchError(f"physics rate and {what} must be positive")
        k = self.rate / sub_rate
        if abs(k - round(k)) > 1e-9 or round(k) < 1:
            raise MerbenchError(f"physics rate {self.rate:g} Hz is not an integer multiple "
                                f"of the {what} {sub_rate:g} Hz")
        return int(round(k))


@dataclass(frozen=True)
class StartPose:
    """Where the head module starts: x, y (m, terrain frame) and yaw (rad, 0 faces +x).
    The height is found by placing the feet on the blocks under them."""

    x: float
    y: float = 0.0
    yaw: float = 0.0


def default_start(robot, terrain) -> StartPose:
    """The head a body length plus 10 cm in from the field's start edge, centred."""
    return StartPose(x=min(robot.body_length + 0.10, terrain.length), y=0.0, yaw=0.0)


def random_start(robot, terrain, rng: np.random.Generator, ahead: float = 0.0,
                 margin: float = 0.05) -> StartPose:
    """A seeded random start with the whole robot on the field, facing +x.

    Args:
        robot: the robot spec (its body length and leg reach bound the footprint).
        terrain: the stepfield.
        rng: the random generator (seeded by the caller).
        ahead: free length (m) to keep in front of the head (e.g. 0.6 for T_D60).
        margin: distance (m) kept from every edge.

    Raises:
        MerbenchError: the field is too small for the robot plus ``ahead``.
    """
    g = robot.geometry
    half_width = g.body.module_width / 2 + robot.leg_length
    x_lo = robot.body_length + margin
    x_hi = terrain.length - margin - ahead
    y_hi = terrain.width / 2 - margin - half_width
    if x_hi < x_lo or y_hi < 0:
        raise MerbenchError(f"terrain {terrain.name!r} ({terrain.length:g} x "
                            f"{terrain.width:g} m) is too small for robot {robot.name!r} "
                            f"with {ahead:g} m ahead")
    return StartPose(x=float(rng.uniform(x_lo, x_hi)), y=float(rng.uniform(-y_hi, y_hi)))


class World:
    """A robot on a terrain in PyBullet, with servo physics and foot sensing.

    Args:
        robot: a ``bench.robot.RobotSpec``.
        terrain: a ``bench.terrain.Stepfield``.
        physics: step rates and contact settings.
        seed: the only source of randomness (``self.rng``).
        start: head pose on the field; None for ``default_start``.
        servo_models: motor models by name (default: ``bench/data/servo_models.toml``).

    Raises:
        MerbenchError: rates that are not integer multiples, an unknown servo model.
    """

    def __init__(self, robot, terrain, physics: PhysicsSettings = PhysicsSettings(),
                 seed: int = 0, start: StartPose | None = None,
                 servo_models: Mapping[str, Any] | None = None):
        from bench.robot import urdf_file
        from bench.terrain import spawn_terrain

        self.robot, self.terrain, self.physics, self.seed = robot, terrain, physics, seed
        self.rng = np.random.default_rng(seed)
        self.dt = 1.0 / physics.rate
        self._servo_every = physics.steps_per(physics.servo_rate, "servo rate")
        self._contact_every = physics.steps_per(physics.contact_rate, "contact rate")
        models = servo_models if servo_models is not None else load_servo_models()
        self.joint_names = tuple(robot.joint_names())
        entries = [robot.servo(j) for j in self.joint_names]
        unknown = [e.model for e in entries if e.model not in models]
        if unknown:
            raise MerbenchError(f"no motor model for servo model {unknown[0]!r} "
                                f"(known: {', '.join(sorted(models))})")
        self._dir = np.array([float(e.direction) for e in entries])
        self._zero = np.array([e.zero * TWO_PI / COUNTS_PER_REV for e in entries])
        self.servo_ids = tuple(e.id for e in entries)

        c = self.client = p.connect(p.DIRECT)
        try:
            p.setPhysicsEngineParameter(fixedTimeStep=self.dt,
                                        numSolverIterations=physics.solver_iterations,
                                        deterministicOverlappingPairs=1, physicsClientId=c)
            p.setGravity(0, 0, -physics.gravity, physicsClientId=c)
            self.terrain_bodies = tuple(spawn_terrain(
                c, terrain, friction=physics.terrain_friction, method=physics.terrain_method,
                contact_stiffness=physics.terrain_stiffness,
                contact_damping=physics.terrain_damping))
            flags = p.URDF_USE_INERTIA_FROM_FILE
            if physics.self_collision:
                # every pair of links not joined by one joint (Bullet decides this at
                # load time; a collision filter cannot switch it on afterwards)
                flags |= p.URDF_USE_SELF_COLLISION | p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
            self.robot_body = p.loadURDF(str(urdf_file(robot)), flags=flags, physicsClientId=c)
            self.engine = Engine(c, self.robot_body, self.joint_names)
            feet = {f.foot for f in robot.feet}
            body_mu = (physics.robot_friction if physics.body_friction is None
                       else physics.body_friction)
            for name, i in self.engine.link_index.items():
                if name in feet:
                    p.changeDynamics(self.robot_body, i, lateralFriction=physics.robot_friction,
                                     rollingFriction=physics.foot_rolling_friction,
                                     spinningFriction=physics.foot_spinning_friction,
                                     physicsClientId=c)
                else:
                    p.changeDynamics(self.robot_body, i, lateralFriction=body_mu,
                                     physicsClientId=c)
            # a robot at rest must not fall asleep: motor commands do not wake it
            p.changeDynamics(self.robot_body, -1,
                             activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING,
                             physicsClientId=c)
            self.engine.disable_default_motors()
            self.link_names = tuple(sorted(self.engine.link_index,
                                           key=self.engine.link_index.__getitem__))
            self._link_idx = self.engine.indices(self.link_names)
            self.start = start if start is not None else default_start(robot, terrain)
            self._place(self.start)
            if physics.rotor_inertia:   # at the rest posture the place step left
                self.engine.add_axis_inertia([models[e.model].reflected_inertia
                                              for e in entries])
            self.bank = ServoBank([models[e.model] for e in entries],
                                  self.dt * self._servo_every)
            feet = sorted(robot.feet, key=lambda f: f.hub_bit)
            self.foot_names = tuple(f.foot for f in feet)
            self.contacts = FootContacts(self.engine, self.foot_names, self.terrain_bodies,
                                         physics.contact_threshold)
        except BaseException:
            p.disconnect(c)
            raise
        self._steps = 0
        self._devices: list[tuple[int, Any]] = []
        self._versions: dict[int, int] = {}
        self._hub = None
        self._seam = None
        self._q, self._qd = self.engine.joint_states()
        self.contacts.sample()

    # -- set-up -------------------------------------------------------------------------
    def _place(self, start: StartPose) -> None:
        """Rest posture at the start pose, lowered until the lowest link clears the
        blocks under it by ``CLEARANCE``."""
        e = self.engine
        e.reset_joints([0.0] * len(self.joint_names))
        quat = p.getQuaternionFromEuler([0, 0, start.yaw])
        z0 = 0.5
        e.reset_base([start.x, start.y, z0], quat)
        lo, hi = e.aabbs(self._link_idx)
        # terrain height under each link: the highest block under a 3 x 3 grid of its
        # footprint (blocks are 10 cm, links a few cm, so this finds every block touched)
        fx = np.linspace(lo[:, 0], hi[:, 0], 3)
        fy = np.linspace(lo[:, 1], hi[:, 1], 3)
        under = np.max(self.terrain.height_at(fx[:, None, :], fy[None, :, :]), axis=(0, 1))
        z = z0 + float(np.max(under - lo[:, 2])) + CLEARANCE
        e.reset_base([start.x, start.y, z], quat)

    def bind_servo(self, joint: str, device: Any) -> None:
        """Attach a bus servo device to a joint: poll its command, feed its state."""
        i = self.joint_names.index(joint)
        self._devices = [(k, d) for k, d in self._devices if k != i] + [(i, device)]
        self._versions[i] = -1
        device.state_source = self.bank.state_source(i)

    def bind_servos(self, devices: Mapping[str, Any]) -> None:
        """``bind_servo`` for each ``joint -> device``."""
        for joint, dev in devices.items():
            self.bind_servo(joint, dev)

    def bind_contact_hub(self, hub: Any) -> None:
        """Attach the bus's contact hub device: its ``state_source`` reads the feet."""
        self._hub = hub
        hub.state_source = self.contacts.state

    def attach_seam(self, seam: Any) -> None:
        """Exchange servo I/O with a bus in another process through ``seam`` (a
        ``SharedSeam`` whose slot k is joint ``joint_names[k]``): the current states,
        contacts and time are published at once, then after every update."""
        if seam.slots != len(self.joint_names):
            raise ValueError(f"the seam has {seam.slots} slots; the robot has "
                             f"{len(self.joint_names)} servos")
        self._seam = seam
        seam.publish_states(self.bank.state_columns())
        seam.publish_contacts(self.contacts.state())
        seam.time = self.time

    def set_command(self, joint: str, command: ServoCommand) -> None:
        """Command a servo directly (in-process controllers, tests)."""
        self.bank.set_command(self.joint_names.index(joint), command)

    # -- stepping -----------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps."""
        for _ in range(n):
            if self._steps % self._servo_every == 0:
                self._servo_update()
            p.stepSimulation(physicsClientId=self.client)
            self._steps += 1
            if self._steps % self._contact_every == 0:
                self.contacts.sample()
                if self._seam is not None:
                    self._seam.publish_contacts(self.contacts.state())
            if self._seam is not None:
                self._seam.time = self._steps * self.dt

    def _servo_update(self) -> None:
        q, qd = self._q, self._qd = self.engine.joint_states()
        versions = self._versions
        for i, dev in self._devices:
            v = dev.command_version
            if v != versions[i]:
                versions[i] = v
                self.bank.set_command(i, dev.command)
        seam = self._seam
        if seam is not None:
            for i, cmd in seam.changed_commands():
                self.bank.set_command(i, cmd)
        target, force = self.bank.step(self._zero + self._dir * q, self._dir * qd)
        self._force = force
        self.engine.drive(self._dir * target, force)
        if seam is not None:
            seam.publish_states(self.bank.state_columns())

    @property
    def time(self) -> float:
        """Simulated time since the world was built, s."""
        return self._steps * self.dt

    @property
    def steps(self) -> int:
        return self._steps

    def clock(self) -> float:
        """Sim time in s: the ``clock()`` callable the bus engine takes."""
        return self._steps * self.dt

    # -- named quantities ---------------------------------------------------------------
    def joint_positions(self) -> np.ndarray:
        """URDF joint angles (rad), in ``joint_names`` order."""
        return self.engine.joint_states()[0]

    def joint_velocities(self) -> np.ndarray:
        """URDF joint speeds (rad/s), in ``joint_names`` order."""
        return self.engine.joint_states()[1]

    def servo_state(self, joint: str) -> ServoState:
        """What that joint's servo reports (present-position coordinate)."""
        return self.bank.state(self.joint_names.index(joint))

    def head_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The head module's link frame: position (3,) m and quaternion xyzw (4,)."""
        pos, orn = self.engine.base_pose()
        return np.array(pos), np.array(orn)

    def link_poses(self, rows=None) -> tuple[np.ndarray, np.ndarray]:
        """Link frames, rows in ``link_names`` order (base first): positions (n, 3) m
        and quaternions xyzw (n, 4); only the rows ``rows`` (indices into
        ``link_names``) when given."""
        idx = self._link_idx if rows is None else [self._link_idx[r] for r in rows]
        return self.engine.link_poses(idx)

    def servo_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per servo, ``joint_names`` order: goal and present position (URDF joint angle,
        rad), present velocity (rad/s) and current (A), for the run's servo log."""
        b = self.bank
        # present-position coordinate -> shaft (undo Drive Mode and Homing Offset) -> joint
        goal = (b.to_shaft(b.goal_positions()) - self._zero) * self._dir
        present = (b.to_shaft(b.present_positions()) - self._zero) * self._dir
        speed = b.present_velocities() * b.sign * self._dir
        return goal, present, speed, b.present_currents()

    def weight(self) -> float:
        """The robot's weight, N."""
        return self.engine.total_mass() * self.physics.gravity

    def joint_torques(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per joint (``joint_names`` order, N.m, joint coordinate): the servo
        controller's demand with no limit, what the motor gives after its PWM and
        current limits, the force bound handed to the engine this step, and the torque
        the engine applied in the last step."""
        demand, motor = self.bank.torques()
        s = self.bank.sign * self._dir
        force = getattr(self, "_force", np.zeros(len(self.joint_names)))
        return s * demand, s * motor, force.copy(), self.engine.applied_torques()

    def link_contacts(self):
        """This step's contacts, rows in ``link_names`` order: terrain normal force (N),
        terrain friction force magnitude (N), normal force of contacts with the robot's
        own links (N), and the terrain contact points as (link row, position (3,) m,
        normal (3,) pointing into the robot, normal force N)."""
        if not hasattr(self, "_row_of"):
            rows = {i: k for k, i in enumerate(self._link_idx)}
            self._row_of = np.array([rows[i] for i in sorted(rows)])   # index+1 -> row
            terrain = set(self.terrain_bodies)
            self._is_terrain_list = [b in terrain for b in range(max(terrain) + 1)]
        n = len(self._link_idx)
        normal, friction, own, points = self.engine.contact_forces(n, self._is_terrain_list)
        r = self._row_of
        out_n, out_f, out_o = np.empty(n), np.empty(n), np.empty(n)
        out_n[r], out_f[r], out_o[r] = normal, friction, own
        return out_n, out_f, out_o, [(int(r[row]), pos, nrm, f) for row, pos, nrm, f in points]

    def link_velocities(self, links: tuple[str, ...]):
        """Centre of mass (n, 3) m, linear (n, 3) m/s and angular (n, 3) rad/s velocity
        of the named links."""
        return self.engine.link_velocities(self.engine.indices(links))

    def clearance(self, links: tuple[str, ...]) -> np.ndarray:
        """Height (m) of each named link's lowest point over the highest block under
        its footprint (negative: below a block's top, i.e. beside or against it)."""
        lo, hi = self.engine.aabbs(self.engine.indices(links))
        fx = np.linspace(lo[:, 0], hi[:, 0], 3)
        fy = np.linspace(lo[:, 1], hi[:, 1], 3)
        under = np.max(self.terrain.height_at(fx[:, None, :], fy[None, :, :]), axis=(0, 1))
        return lo[:, 2] - under

    def foot_contacts(self) -> np.ndarray:
        """Bool per foot, hub-bit order (``foot_names``), at the last contact sample."""
        return self.contacts.in_contact.copy()

    def foot_forces(self) -> np.ndarray:
        """Foot-terrain normal force per foot (N), hub-bit order."""
        return self.contacts.forces.copy()

    def contact_state(self) -> ContactState:
        return self.contacts.state()

    @property
    def penetration(self) -> float:
        """Deepest robot-terrain penetration at the last contact sample, m."""
        return self.contacts.penetration

    @property
    def max_penetration(self) -> float:
        """Deepest robot-terrain penetration at any contact sample so far, m."""
        return self.contacts.max_penetration

    # -- life cycle ---------------------------------------------------------------------
    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
