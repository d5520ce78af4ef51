"""Loading stepfields into PyBullet: geometry by ray casts, contact properties, and a
box dropped on a block coming to rest on its top."""

import numpy as np
import pybullet as p
import pytest

from bench.terrain import Stepfield, load_terrain
from bench.terrain.pybullet_loader import merged_boxes, spawn_terrain
from firmware_bridge.errors import MerbenchError


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


def cast_down(cid, xs, ys):
    starts = [[x, y, 1.0] for x, y in zip(xs, ys)]
    ends = [[x, y, -1.0] for x, y in zip(xs, ys)]
    return np.array([hit[3][2] for hit in p.rayTestBatch(starts, ends, physicsClientId=cid)])


def test_merged_boxes_tile_the_grid_exactly():
    h = load_terrain("rg032").heights_m
    cover = np.zeros_like(h)
    count = np.zeros(h.shape, int)
    for r, c, nr, nc, v in merged_boxes(h):
        cover[r:r + nr, c:c + nc] = v
        count[r:r + nr, c:c + nc] += 1
    np.testing.assert_array_equal(cover, h)
    np.testing.assert_array_equal(count, (h > 0).astype(int))  # no overlap, no zero boxes
    assert len(merged_boxes(np.full((4, 3), 0.05))) == 1


@pytest.mark.parametrize("method", ["boxes", "heightfield"])
def test_tops_match_height_at_and_the_floor_is_zero(client, method):
    f = load_terrain("rg032")
    spawn_terrain(client, f, method=method)
    rng = np.random.default_rng(0)
    r, c = rng.integers(0, f.rows, 60), rng.integers(0, f.cols, 60)
    # points well inside blocks (the heightfield's ramps are one sample wide at edges)
    xs = (r + rng.uniform(0.2, 0.8, 60)) * f.block_side
    ys = -f.width / 2 + (c + rng.uniform(0.2, 0.8, 60)) * f.block_side
    np.testing.assert_allclose(cast_down(client, xs, ys), f.heights_m[r, c], atol=1e-6)
    off = cast_down(client, [-0.2, f.length + 0.2, 1.0], [0.0, 0.0, f.width / 2 + 0.3])
    np.testing.assert_allclose(off, 0.0, atol=1e-9)


def test_box_faces_are_vertical(client):
    # one 8 cm block at row 1: the top ends sharply at x = 0.1 and x = 0.2
    f = Stepfield(np.array([[0.0], [0.08], [0.0]]))
    spawn_terrain(client, f, method="boxes")
    xs = [0.1 - 1e-3, 0.1 + 1e-3, 0.2 - 1e-3, 0.2 + 1e-3]
    # (Bullet rounds box edges by a micrometre-scale margin)
    np.testing.assert_allclose(cast_down(client, xs, [0.0] * 4), [0, 0.08, 0.08, 0], atol=1e-6)


@pytest.mark.parametrize("k", [2, 4, 8])
def test_heightfield_step_is_a_one_sample_ramp_centred_on_the_edge(client, k):
    f = Stepfield(np.array([[0.0], [0.08], [0.0]]))
    spawn_terrain(client, f, method="heightfield", upsample=k)
    d = f.block_side / k
    xs = [0.1 - d / 2 - 1e-4, 0.1, 0.1 + d / 2 + 1e-4, 0.1 + d / 4]
    np.testing.assert_allclose(cast_down(client, xs, [0.0] * 4), [0, 0.04, 0.08, 0.06], atol=1e-5)


def test_friction_is_set_on_every_body(client):
    ids = spawn_terrain(client, load_terrain("rg017"), friction=0.55)
    assert len(ids) > 1
    for body in ids:
        assert p.getDynamicsInfo(body, -1, physicsClientId=client)[1] == pytest.approx(0.55)
        assert p.getBodyInfo(body, physicsClientId=client)  # exists
        assert p.getDynamicsInfo(body, -1, physicsClientId=client)[0] == 0.0  # static


@pytest.mark.parametrize("method", ["boxes", "heightfield"])
def test_a_dropped_box_rests_on_the_block_top(client, method):
    f = load_terrain("rg032")
    spawn_terrain(client, f, method=method)
    r, c = int(np.argmax(f.heights_m.max(axis=1))), 0
    c = int(np.argmax(f.heights_m[r]))
    x, y = f.block_center(r, c)
    half = 0.02
    shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=client)
    box = p.createMultiBody(0.2, shape, basePosition=[x, y, f.heights_m[r, c] + 0.1],
                            physicsClientId=client)
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    p.setPhysicsEngineParameter(fixedTimeStep=1 / 500, physicsClientId=client)
    for _ in range(750):  # 1.5 s
        p.stepSimulation(physicsClientId=client)
    pos, _ = p.getBasePositionAndOrientation(box, physicsClientId=client)
    vel, _ = p.getBaseVelocity(box, physicsClientId=client)
    assert pos[2] - half == pytest.approx(f.heights_m[r, c], abs=1e-3)  # < 1 mm penetration
    # heightfield triangles let it creep a few mm sideways; boxes hold it in place
    drift = 1e-3 if method == "boxes" else 5e-3
    assert np.hypot(pos[0] - x, pos[1] - y) < drift and np.linalg.norm(vel) < 1e-2


def test_bad_loader_arguments(client):
    f = load_terrain("flat")
    with pytest.raises(MerbenchError, match="method must be one of boxes, heightfield"):
        spawn_terrain(client, f, method="mesh")
    with pytest.raises(MerbenchError, match="upsample"):
        spawn_terrain(client, f, method="heightfield", upsample=0)


def test_flat_is_just_the_floor(client):
    assert len(spawn_terrain(client, load_terrain("flat"))) == 1


def _rest_depth(cid, stiffness, damping, mass=0.26, radius=0.005):
    """How deep a sphere foot carrying ``mass`` rests in an 8 cm block (m)."""
    f = Stepfield(np.array([[0.08]]))
    spawn_terrain(cid, f, contact_stiffness=stiffness, contact_damping=damping)
    shape = p.createCollisionShape(p.GEOM_SPHERE, radius=radius, physicsClientId=cid)
    ball = p.createMultiBody(mass, shape, basePosition=[0.05, 0.0, 0.08 + radius + 0.002],
                             physicsClientId=cid)
    p.setGravity(0, 0, -9.81, physicsClientId=cid)
    p.setPhysicsEngineParameter(fixedTimeStep=1 / 500, physicsClientId=cid)
    for _ in range(500):  # 1 s
        p.stepSimulation(physicsClientId=cid)
    z = p.getBasePositionAndOrientation(ball, physicsClientId=cid)[0][2]
    return 0.08 + radius - z


def test_a_foam_block_takes_the_indentation_of_its_material(client):
    from bench.terrain.material import XPS_YIELD, foam_contact

    foam = foam_contact(0.005, 0.26)
    # the fully yielded sphere: k = 2 pi R sigma_y, so 2.55 N sinks it 0.78 mm
    assert foam.stiffness == pytest.approx(2 * np.pi * 0.005 * 104e3)
    assert XPS_YIELD == pytest.approx(15 * 6894.76, rel=0.01)  # 15 psi
    assert foam.sink(0.26 * 9.81) == pytest.approx(0.78e-3, abs=0.01e-3)
    depth = _rest_depth(client, foam.stiffness, foam.damping)
    assert depth == pytest.approx(0.26 * 9.81 / foam.stiffness, rel=0.05)


def test_blocks_are_rigid_unless_a_material_is_given(client):
    assert abs(_rest_depth(client, None, None)) < 1e-4


def test_foam_contact_arguments(client):
    from bench.terrain.material import foam_contact

    f = load_terrain("flat")
    with pytest.raises(MerbenchError, match="both or neither"):
        spawn_terrain(client, f, contact_stiffness=1e3)
    with pytest.raises(MerbenchError, match="stiffness must be positive"):
        spawn_terrain(client, f, contact_stiffness=-1.0, contact_damping=1.0)
    with pytest.raises(ValueError):
        foam_contact(0.0, 0.26)
