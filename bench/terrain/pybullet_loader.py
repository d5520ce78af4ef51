"""Put a stepfield into a PyBullet world (the only terrain module that imports pybullet).

Two methods, compared in ``benchmarks/terrain_contact.py`` (figures in
``terrains/README.md``):

- ``"boxes"`` (default): blocks of equal height are merged greedily into rectangles,
  and the rectangles become static box shapes, grouped at most 16 to a body (PyBullet's
  compound-shape limit) and one height per body. Faces are exactly vertical.
- ``"heightfield"``: one ``GEOM_HEIGHTFIELD`` sampled ``upsample`` times per block side
  at sample centres. Cells are prisms, so each step becomes a ramp one sample
  (``block_side / upsample``) wide, centred on the true edge.

Both add an infinite floor plane at z = 0 (the floor around the field) first, and set
the same contact properties on every body they create.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from firmware_bridge.errors import MerbenchError

from .stepfield import Stepfield

METHODS = ("boxes", "heightfield")
DEFAULT_METHOD = "boxes"
# Lateral friction of the XPS foam blocks against the robot's feet: an assumption (no
# measured value for the lab's feet); dry plastic/rubber on foam is commonly 0.6-1.0.
DEFAULT_FRICTION = 0.8
_COMPOUND_MAX = 16  # MAX_COMPOUND_COLLISION_SHAPES in pybullet's shared-memory API


def merged_boxes(heights: np.ndarray) -> list[tuple[int, int, int, int, float]]:
    """Cover the non-zero blocks with rectangles of equal height.

    Greedy: from each uncovered block (row-major), grow along columns, then along rows
    while the whole span matches.

    Returns:
        ``(row0, col0, n_rows, n_cols, height)`` per rectangle, in grid units and m.
    """
    h = np.asarray(heights)
    done = h <= 0
    out = []
    rows, cols = h.shape
    for r in range(rows):
        for c in range(cols):
            if done[r, c]:
                continue
            v = h[r, c]
            nc = 1
            while c + nc < cols and not done[r, c + nc] and h[r, c + nc] == v:
                nc += 1
            nr = 1
            while r + nr < rows and all(not done[r + nr, c + k] and h[r + nr, c + k] == v
                                        for k in range(nc)):
                nr += 1
            done[r:r + nr, c:c + nc] = True
            out.append((r, c, nr, nc, float(v)))
    return out


def _colour(height: float, top: float) -> list[float]:
    # sand (low) to brown (high), for the GUI and TinyRenderer pictures
    t = 0.0 if top <= 0 else min(1.0, height / top)
    return [0.85 - 0.45 * t, 0.75 - 0.45 * t, 0.55 - 0.35 * t, 1.0]


def _set_contact(cid: int, body: int, friction: float, restitution: float,
                 stiffness: float | None, damping: float | None) -> None:
    p.changeDynamics(body, -1, lateralFriction=friction, restitution=restitution,
                     physicsClientId=cid)
    if stiffness is not None:
        # Bullet puts a body with its own stiffness in series with the other's (rigid
        # robot links: effectively this one) and turns it into the contact's ERP/CFM
        p.changeDynamics(body, -1, contactStiffness=stiffness, contactDamping=damping,
                         physicsClientId=cid)


def spawn_terrain(client_id: int, stepfield: Stepfield, *, friction: float = DEFAULT_FRICTION,
                  method: str = DEFAULT_METHOD, upsample: int = 4, restitution: float = 0.0,
                  floor: bool = True, visual: bool = True,
                  contact_stiffness: float | None = None,
                  contact_damping: float | None = None) -> list[int]:
    """Create the floor and the stepfield as static bodies in a PyBullet client.

    Args:
        client_id: the PyBullet physics client.
        stepfield: the field; placed in the world frame of ``bench.terrain.stepfield``.
        friction: lateral (Coulomb) friction coefficient of the floor and blocks.
        method: ``"boxes"`` or ``"heightfield"``.
        upsample: heightfield samples per block side (heightfield only; >= 1).
        restitution: coefficient of restitution of the terrain bodies.
        floor: add the z = 0 floor plane (body id first in the result).
        visual: give the blocks visual shapes (boxes only; no effect on contact).
        contact_stiffness, contact_damping: a compliant contact (N/m per contact point,
            N s/m) for the blocks' material; None for Bullet's rigid contact. Both or
            neither; the floor plane stays rigid (the lab floor is not foam).

    Returns:
        Body unique ids: the floor plane (if any) first, then the field's bodies.

    Raises:
        MerbenchError: unknown method, or a non-positive friction, upsample, stiffness
            or a negative damping.
    """
    if method not in METHODS:
        raise MerbenchError(f"terrain method must be one of {', '.join(METHODS)}, got {method!r}")
    if not friction >= 0:
        raise MerbenchError(f"terrain friction must be non-negative, got {friction!r}")
    if int(upsample) != upsample or upsample < 1:
        raise MerbenchError(f"heightfield upsample must be a positive integer, got {upsample!r}")
    if (contact_stiffness is None) != (contact_damping is None):
        raise MerbenchError("terrain contact stiffness and damping go together: give both or neither")
    if contact_stiffness is not None and not (contact_stiffness > 0 and contact_damping >= 0):
        raise MerbenchError(f"terrain contact stiffness must be positive and damping "
                            f"non-negative, got {contact_stiffness!r} N/m, {contact_damping!r} N s/m")
    ids: list[int] = []
    if floor:
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client_id)
        ids.append(p.createMultiBody(0, plane, physicsClientId=client_id))
    if method == "boxes":
        ids += _spawn_boxes(client_id, stepfield, visual)
    else:
        ids += _spawn_heightfield(client_id, stepfield, int(upsample))
    first_block = 1 if floor else 0
    for k, body in enumerate(ids):
        soft = k >= first_block
        _set_contact(client_id, body, friction, restitution,
                     contact_stiffness if soft else None, contact_damping if soft else None)
    return ids


def _spawn_boxes(cid: int, field: Stepfield, visual: bool) -> list[int]:
    s = field.block_side
    y0 = -field.width / 2
    by_height: dict[float, list[tuple[list[float], list[float]]]] = {}
    for r, c, nr, nc, h in merged_boxes(field.heights_m):
        centre = [(r + nr / 2) * s, y0 + (c + nc / 2) * s, h / 2]
        half = [nr * s / 2, nc * s / 2, h / 2]
        by_height.setdefault(h, []).append((centre, half))
    ids = []
    top = field.max_height
    for h in sorted(by_height):
        boxes = by_height[h]
        for i in range(0, len(boxes), _COMPOUND_MAX):
            chunk = boxes[i:i + _COMPOUND_MAX]
            centres = [b[0] for b in chunk]
            halves = [b[1] for b in chunk]
            n = len(chunk)
            col = p.createCollisionShapeArray([p.GEOM_BOX] * n, halfExtents=halves,
                                              collisionFramePositions=centres,
                                              physicsClientId=cid)
            vis = -1
            if visual:
                vis = p.createVisualShapeArray([p.GEOM_BOX] * n, halfExtents=halves,
                                               visualFramePositions=centres,
                                               physicsClientId=cid)
            body = p.createMultiBody(0, col, vis, physicsClientId=cid)
            if visual:
                p.changeVisualShape(body, -1, rgbaColor=_colour(h, top), physicsClientId=cid)
            ids.append(body)
    return ids


def heightfield_samples(field: Stepfield, upsample: int) -> np.ndarray:
    """Heightfield samples, m, shape ``(rows*k + 2, cols*k + 2)`` (k = ``upsample``).

    Sample ``(i, j)`` sits at ``x = (i - 0.5) * d``, ``y = -width/2 + (j - 0.5) * d``
    with ``d = block_side / k``: a ring of floor-level (0) samples around the field and
    ``k x k`` samples per block at sub-cell centres.
    """
    inner = np.kron(field.heights_m, np.ones((upsample, upsample)))
    return np.pad(inner, 1)


def _spawn_heightfield(cid: int, field: Stepfield, upsample: int) -> list[int]:
    grid = heightfield_samples(field, upsample)
    nx, ny = grid.shape
    d = field.block_side / upsample
    # Bullet indexes data[i + j * numRows] with i along local x: "rows" run along x.
    data = grid.T.ravel().tolist()
    shape = p.createCollisionShape(p.GEOM_HEIGHTFIELD, meshScale=[d, d, 1.0],
                                   heightfieldData=data, numHeightfieldRows=nx,
                                   numHeightfieldColumns=ny, physicsClientId=cid)
    # Bullet centres the shape on its AABB: x/y on the sample grid, z on (min+max)/2.
    zc = (grid.min() + grid.max()) / 2
    body = p.createMultiBody(0, shape, basePosition=[field.length / 2, 0.0, zc],
                             physicsClientId=cid)
    return [body]
