"""Replays a run's ``truth.csv`` into a fresh PyBullet scene (robot and terrain).

The scene offers what the mocap paths need from a World: ``client``, ``link_names`` and
``link_poses()`` (URDF link frames), so the fast and the image path run on it unchanged.

``truth.csv`` is read by its recorder's reader (``bench.run.recorders.truth``, which
gives its columns).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as p

from firmware_bridge.errors import MerbenchError

from ..run.recorders.truth import HEAD_COLUMNS, read_truth  # noqa: F401 (truth.csv's schema)


def read_meta(run_dir: str | Path) -> dict[str, Any]:
    path = Path(run_dir) / "meta.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise MerbenchError(f"{run_dir}: no meta.json (not a run directory?)") from None
    except (OSError, ValueError) as e:
        raise MerbenchError(f"{path}: unreadable: {e}") from None


def meta_name(meta: dict[str, Any], key: str) -> str | None:
    """A robot or terrain name from meta.json (a string, or a table with name/spec/path)."""
    v = meta.get(key)
    if isinstance(v, dict):
        v = v.get("spec") or v.get("path") or v.get("name")
    return str(v) if v else None


class ReplayScene:
    """A robot (and terrain) in its own DIRECT pybullet client, posed from truth rows.

    Args:
        urdf: path of the robot's URDF.
        joint_names: the truth file's joint order (robot-spec joint order).
        field: a ``bench.terrain.Stepfield`` to spawn, or None for a bare floor.
    """

    def __init__(self, urdf: str | Path, joint_names, field=None):
        self.client = p.connect(p.DIRECT)
        if field is not None:
            from bench.terrain import spawn_terrain
            spawn_terrain(self.client, field)
        else:
            plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=self.client)
            p.createMultiBody(0, plane, physicsClientId=self.client)
        self.robot_body = p.loadURDF(str(urdf), useFixedBase=False,
                                     physicsClientId=self.client)
        cid, body = self.client, self.robot_body
        self.link_names = [p.getBodyInfo(body, physicsClientId=cid)[0].decode()]
        by_name = {}
        for j in range(p.getNumJoints(body, physicsClientId=cid)):
            info = p.getJointInfo(body, j, physicsClientId=cid)
            self.link_names.append(info[12].decode())
            by_name[info[1].decode()] = j
        unknown = [n for n in joint_names if n not in by_name]
        if unknown:
            raise MerbenchError(f"truth joints not in the URDF: {', '.join(unknown)}")
        self._joints = [by_name[n] for n in joint_names]
        self._inertial = p.getDynamicsInfo(body, -1, physicsClientId=cid)[3:5]
        self._inertial_inv = p.invertTransform(*self._inertial)

    def set_pose(self, head_position, head_quaternion, joint_angles) -> None:
        """Pose the robot: base link frame (m, xyzw) and joint angles (rad, truth order)."""
        cid, body = self.client, self.robot_body
        com = p.multiplyTransforms(list(head_position), list(head_quaternion),
                                   *self._inertial)
        p.resetBasePositionAndOrientation(body, *com, physicsClientId=cid)
        for j, a in zip(self._joints, joint_angles):
            p.resetJointState(body, j, float(a), physicsClientId=cid)

    def link_poses(self, rows=None) -> tuple[np.ndarray, np.ndarray]:
        """(positions (n, 3) m, quaternions xyzw (n, 4)) of the URDF link frames (only
        the rows ``rows``, indices into ``link_names``, when given)."""
        cid, body = self.client, self.robot_body
        base = p.multiplyTransforms(*p.getBasePositionAndOrientation(body, physicsClientId=cid),
                                    *self._inertial_inv)
        states = p.getLinkStates(body, list(range(len(self.link_names) - 1)),
                                 computeForwardKinematics=True, physicsClientId=cid)
        pos = np.array([base[0]] + [s[4] for s in states])
        quat = np.array([base[1]] + [s[5] for s in states])
        return (pos, quat) if rows is None else (pos[rows], quat[rows])

    def close(self) -> None:
        p.disconnect(self.client)
