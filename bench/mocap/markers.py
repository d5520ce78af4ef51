"""Marker world positions from link poses, and the head rigid body's pose from its markers.

A marker is a point fixed in a link's frame (the URDF link frame, not the inertial frame).
The robot spec lists them, each with ``name``, ``link``, ``offset`` (m, link frame) and
``diameter`` (m); markers on the head link form the head rigid body (or those whose
optional ``rigid_body`` field names one).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np

from firmware_bridge.errors import MerbenchError

HEAD_LINK = "module_0"
HEAD_BODY = "head"


def _field(m: Any, key: str, default: Any = None) -> Any:
    if isinstance(m, dict):
        return m.get(key, default)
    return getattr(m, key, default)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors by unit quaternions, row by row.

    Args:
        q: (n, 4) quaternions x, y, z, w.
        v: (n, 3) vectors.
    """
    u, w = q[:, :3], q[:, 3:4]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a x b of (n, 3) arrays: ``np.cross``'s arithmetic, without its axis
    handling (a tenth of the time at a few rows)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    out = np.empty(a.shape)
    out[:, 0] = a1 * b2 - a2 * b1
    out[:, 1] = a2 * b0 - a0 * b2
    out[:, 2] = a0 * b1 - a1 * b0
    return out


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> quaternion x, y, z, w with w >= 0."""
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (r[j, i] + r[i, j]) / s
        q[k] = (r[k, i] + r[i, k]) / s
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def quat_to_matrix(q: Sequence[float]) -> np.ndarray:
    """Quaternion x, y, z, w -> (3, 3) rotation matrix."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def fit_rigid_body(model: np.ndarray, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares pose (Kabsch) that maps body-frame points onto measured world points.

    Args:
        model: (k, 3) marker positions in the body frame, m, k >= 3 not collinear.
        measured: (k, 3) the same markers measured in the world, m.

    Returns:
        (position (3,), quaternion x, y, z, w (4,)) of the body frame in the world.
    """
    cm, cw = model.mean(axis=0), measured.mean(axis=0)
    h = (model - cm).T @ (measured - cw)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return cw - r @ cm, matrix_to_quat(r)


@dataclass(frozen=True)
class MarkerSet:
    """The markers of one robot, in a fixed order (their identity labels).

    Attributes:
        names: (m,) marker names.
        links: (m,) link names.
        link_rows: (m,) row of each marker's link in the link-pose arrays.
        offsets: (m, 3) positions in the link frames, m.
        diameters: (m,) m.
        rigid_body: indices of the head rigid body's markers (may be empty).
        rigid_body_name: its name in the outputs.
    """

    names: tuple[str, ...]
    links: tuple[str, ...]
    link_rows: np.ndarray
    offsets: np.ndarray
    diameters: np.ndarray
    rigid_body: np.ndarray
    rigid_body_name: str = HEAD_BODY

    @classmethod
    def from_spec(cls, markers: Iterable[Any], link_names: Sequence[str],
                  head_link: str = HEAD_LINK) -> "MarkerSet":
        """Build from the robot spec's markers and the world's link order.

        Args:
            markers: items with ``name``, ``link``, ``offset`` and ``diameter`` (attributes
                or dict keys), optional ``rigid_body``.
            link_names: the row order of ``World.link_poses()``.
            head_link: markers on this link form the rigid body unless ``rigid_body`` is
                given on any marker.
        """
        rows = {n: i for i, n in enumerate(link_names)}
        names, links, idx, offs, dias, rb_tag = [], [], [], [], [], []
        for m in markers:
            name, link = _field(m, "name"), _field(m, "link")
            if link not in rows:
                raise MerbenchError(f"marker {name}: link {link!r} is not in the robot")
            names.append(str(name))
            links.append(link)
            idx.append(rows[link])
            offs.append(np.asarray(_field(m, "offset"), dtype=float).reshape(3))
            dias.append(float(_field(m, "diameter")))
            rb_tag.append(_field(m, "rigid_body"))
        if not names:
            raise MerbenchError("the robot spec lists no markers")
        if len(set(names)) != len(names):
            raise MerbenchError("marker names must be unique")
        tagged = [i for i, t in enumerate(rb_tag) if t]
        body = tagged if tagged else [i for i, lk in enumerate(links) if lk == head_link]
        rb_name = str(rb_tag[tagged[0]]) if tagged else HEAD_BODY
        if body and len(body) < 3:
            raise MerbenchError(f"rigid body {rb_name} needs at least three markers")
        return cls(tuple(names), tuple(links), np.array(idx, dtype=int), np.array(offs),
                   np.array(dias), np.array(body, dtype=int), rb_name)

    def __len__(self) -> int:
        return len(self.names)

    def world_positions(self, link_positions: np.ndarray,
                        link_quaternions: np.ndarray) -> np.ndarray:
        """(m, 3) marker positions in the world, m, from (n, 3) positions and (n, 4) xyzw."""
        p = np.asarray(link_positions, dtype=float)[self.link_rows]
        q = np.asarray(link_quaternions, dtype=float)[self.link_rows]
        return p + quat_rotate(q, self.offsets)

    @property
    def rigid_body_model(self) -> np.ndarray:
        """(k, 3) the rigid body's markers in its link frame (all on one link), m."""
        return self.offsets[self.rigid_body]

    def rigid_body_pose(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Pose of the rigid body from measured marker positions (NaN rows = missing).

        Returns:
            (position (3,), quaternion xyzw (4,)), or None when fewer than three of its
            markers were measured (Motive drops the rigid body then too).
        """
        if len(self.rigid_body) == 0:
            return None
        meas = positions[self.rigid_body]
        ok = ~np.isnan(meas).any(axis=1)
        if ok.sum() < 3:
            return None
        return fit_rigid_body(self.rigid_body_model[ok], meas[ok])
