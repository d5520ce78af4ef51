"""The geometric-mechanics model against answers known without it.

- no slip is possible when every stance foot moves alike (all legs in phase, a straight
  body): the body then moves exactly against the feet, 4 l sin(A_leg) a cycle, which is
  the paper's 4 l bound at A_leg = pi/2 (its non-slip model, Fig. 4C.1);
- quasi-static motion is reversible: a shape path run forward and back nets nothing
  (the scallop theorem), and the paper's gait, whose second half-cycle mirrors its first,
  neither turns nor drifts sideways to first order;
- the paper's observations: legs alone give the same stride whatever N (legs add speed
  only with body undulation), and at low amplitude the stride grows linearly with A_b;
- the force balance itself, and Stokes' theorem tying the height function to the stride.
"""

import math

import numpy as np
import pytest

from bench.geometric_mechanics import GeometricMechanics
from bench.robot import default_robot_spec, load_robot
from bench.robot import self_collision

L = 0.084


@pytest.fixture(scope="module")
def gm6():
    return GeometricMechanics(load_robot("mer_n6_point").geometry)


@pytest.mark.parametrize("a_leg", [math.pi / 12, math.pi / 4, math.pi / 2])
def test_legs_in_phase_on_a_straight_body_walk_without_slipping(a_leg):
    # S_n = N puts every module at the same leg phase; A_b = 0 keeps the body straight
    gm = GeometricMechanics(default_robot_spec(6).geometry, a_leg=a_leg, spatial_period=6)
    want = 4 * L * math.sin(a_leg)
    dx, dy, dth = gm.motion(0.0)
    assert dx == pytest.approx(want, rel=1e-5)   # the midpoint rule's error over 720 steps
    assert abs(dy) < 1e-9 and abs(dth) < 1e-9
    assert gm.stride(0.0, phases=720)[0] == pytest.approx(want, rel=1e-5)


def test_the_papers_4l_bound_is_the_no_slip_limit():
    gm = GeometricMechanics(default_robot_spec(4).geometry, a_leg=math.pi / 2, spatial_period=4)
    assert gm.motion(0.0)[0] == pytest.approx(4 * L, rel=1e-5)


def test_a_shape_path_run_forward_then_back_nets_no_motion(gm6):
    # a chord across the shape space, out and back: the legs' phase and the wave change
    # along it, yet every step back undoes one step out
    s = (np.arange(200) + 0.5) / 200
    p, q = np.array([0.1, 0.5]), np.array([0.6, -0.2])
    w = p + s[:, None] * (q - p)
    out = gm6.body_velocity(w, np.tile(q - p, (200, 1))).sum(0)
    back = gm6.body_velocity(w, np.tile(p - q, (200, 1))).sum(0)
    assert np.abs(out).max() > 1e-2                     # it does move on the way out
    np.testing.assert_allclose(out + back, 0.0, atol=1e-9)


def test_the_papers_gait_neither_turns_nor_drifts_to_first_order(gm6):
    # shape at t + pi mirrors shape at t (yaw -> -yaw, left <-> right), so the lateral
    # and turning rows of the connection integrate to zero around the circle
    a_b, n = math.pi / 6, 180
    t = 2 * np.pi * (np.arange(n) + 0.5) / n
    w = np.stack([a_b * np.sin(t), a_b * np.cos(t)], -1)
    wdot = np.stack([a_b * np.cos(t), -a_b * np.sin(t)], -1)
    a = gm6.connection(w)
    dx, dy, dth = (np.einsum("mij,mj->mi", a, wdot) * 2 * np.pi / n).sum(0)
    assert dx > 0.2 and abs(dy) < 1e-7 and abs(dth) < 1e-7
    assert dx == pytest.approx(gm6.stride(a_b, phases=n)[0], rel=1e-9)
    mx, my, mth = gm6.motion(a_b)
    assert abs(mth) < 1e-7 and mx == pytest.approx(dx, rel=0.02)


def test_legs_alone_give_the_same_stride_for_every_n_and_body_waves_add_to_it():
    legs = [GeometricMechanics(default_robot_spec(n).geometry).stride([0.0, math.pi / 6])
            for n in range(3, 9)]
    alone = np.array([s[0] for s in legs])
    assert alone.max() / alone.min() < 1.15
    assert alone.max() < 4 * L * math.sin(math.pi / 12) * 1.2   # close to the no-slip legs
    waving = np.array([s[1] for s in legs])
    assert np.all(waving > 1.8 * alone) and waving[-1] > 1.8 * waving[0]


@pytest.mark.parametrize("n", [3, 6, 8])
def test_at_low_amplitude_the_stride_grows_linearly(n):
    gm = GeometricMechanics(default_robot_spec(n).geometry)
    s0, s1, s2 = gm.stride([0.0, 0.1, 0.2])
    assert (s2 - s0) / (s1 - s0) == pytest.approx(2.0, abs=0.25)


def test_the_solution_balances_the_coulomb_forces():
    # random postures and foot velocities. Where no foot sticks, the unit slip
    # directions (the forces, reversed) sum to zero, and so do their moments; where one
    # sticks, it takes the rest's net force, within the friction limit (magnitude 1)
    rng = np.random.default_rng(7)
    m, f = 300, 6
    p = rng.normal(size=(m, f, 2)) * 0.2
    u = rng.normal(size=(m, f, 2))
    stance = rng.random((m, f)) < 0.8
    stance[:, :3] = True
    xi = GeometricMechanics.solve(p, u, stance)
    vx = xi[:, :1] - xi[:, 2:] * p[..., 1] + u[..., 0]
    vy = xi[:, 1:2] + xi[:, 2:] * p[..., 0] + u[..., 1]
    speed = np.where(stance, np.hypot(vx, vy), np.inf)
    stuck = speed < 1e-6
    assert stuck.sum(1).max() <= 1 and 0 < stuck.any(1).sum() < m   # both cases occur
    slip = stance & ~stuck
    fx = np.where(slip, -vx / np.where(slip, speed, 1), 0)
    fy = np.where(slip, -vy / np.where(slip, speed, 1), 0)
    net = np.stack([fx.sum(1), fy.sum(1)], -1)
    moment = (p[..., 0] * fy - p[..., 1] * fx).sum(1)
    free = ~stuck.any(1)
    np.testing.assert_allclose(net[free], 0, atol=1e-6)
    np.testing.assert_allclose(moment[free], 0, atol=1e-6)
    j = np.argmax(stuck, axis=1)[~free]
    ps = p[~free, j]
    held = -net[~free]                                   # the sticking foot's force
    assert np.hypot(*held.T).max() <= 1 + 1e-6
    np.testing.assert_allclose(moment[~free] + ps[:, 0] * held[:, 1] - ps[:, 1] * held[:, 0],
                               0, atol=1e-6)


def test_a_foot_that_can_stick_does():
    # three feet on the body's x axis moving back at 1, 3 and -1: the body follows the
    # median (the middle foot sticks), and the other two's friction forces cancel
    p = np.array([[[0.0, 0.0], [0.1, 0.0], [-0.1, 0.0]]])
    u = np.array([[[-1.0, 0.0], [-3.0, 0.0], [1.0, 0.0]]])
    xi = GeometricMechanics.solve(p, u, np.ones((1, 3), bool))
    np.testing.assert_allclose(xi[0], [1.0, 0.0, 0.0], atol=1e-7)


@pytest.mark.slow  # a 36 x 36 grid of quasi-static force balances, and a stride curve
def test_the_height_function_integrates_to_the_stride_and_changes_sign_at_a_b_star():
    # Stokes: stride(r2) - stride(r1) is the height function over the annulus between
    # them; and A_b* is where the height function turns negative (the paper's (ii)).
    # N = 8, whose A_b* (about 1 rad) lies inside the yaw range
    gm = GeometricMechanics(load_robot("mer_n8_point").geometry)
    c, height = gm.height_grid(1.35, 36)
    w1, w2 = np.meshgrid(c, c)
    r, cell = np.hypot(w1, w2), (c[1] - c[0]) ** 2
    ring = lambda r1, r2: np.nansum(height[(r >= r1) & (r < r2)]) * cell  # noqa: E731
    s1, s2 = gm.stride([0.3, 0.9])
    assert ring(0.3, 0.9) == pytest.approx(s2 - s1, rel=0.1)
    star = gm.a_b_star()
    assert 0.8 < star < 1.2
    assert ring(star - 0.3, star) > 0.01 and ring(star, star + 0.3) < -0.01


@pytest.mark.slow  # two full predictions (stride curve, A_b*, A_SC's self-collision search)
def test_predictions_and_the_self_collision_limit(gm6):
    g = load_robot("mer_n6_cleg").geometry
    cleg = GeometricMechanics(g).predict()
    # the paper's choice of A_b: the self-collision limit where it binds (the C-legs)
    assert cleg.a_sc == self_collision.a_sc(g, math.pi / 12, -math.pi / 2, 1.0)
    assert cleg.a_b_star is not None and cleg.a_sc < cleg.a_b_star
    assert cleg.a_b_best == cleg.a_sc
    p = gm6.predict()
    # the 12-legged robot's solid legs collide below its A_b* (the paper: A_SC < A_b*
    # for N < 7), so the self-collision limit binds there too
    assert p.a_sc < p.a_b_star and p.a_b_best == p.a_sc
    k = int(np.argmax(p.strides))
    assert abs(p.amplitudes[k] - p.a_b_star) < 0.011
    assert p.stride_best == pytest.approx(float(gm6.stride(p.a_sc)[0]), rel=1e-9)
    assert p.stride_best < p.strides.max()
