"""The gait math against the paper's equations and hand-computed values."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from firmware.mer_gait.gait import LEFT, RIGHT, GaitParams, body_pitch, body_yaw, leg_phase, posture

P = GaitParams(n_pairs=6, a_body=math.pi / 6, a_pitch=math.pi / 9, a_leg=math.pi / 12,
               duty=0.5, spatial_period=1.0, phase_lb=0.0, lift_angle=0.5)


def test_lateral_wave_at_phase_zero_by_hand():
    # yaw_k = A_b cos(-2 pi k / 6): cos 0, cos 60, cos 120, cos 180, cos 240 degrees.
    a = math.pi / 6
    assert body_yaw(0.0, P) == pytest.approx([a, a / 2, -a / 2, -a, -a / 2])


def test_lateral_wave_is_the_papers_two_basis_form():
    # Eq. 1: alpha = w1 sin(2 pi S_n k/N) + w2 cos(2 pi S_n k/N), w1 = A_b sin t, w2 = A_b cos t
    p = GaitParams(n_pairs=7, a_body=0.4, spatial_period=1.5)
    k = np.arange(6)
    for t in np.linspace(0, 2 * np.pi, 17):
        w1, w2 = 0.4 * np.sin(t), 0.4 * np.cos(t)
        beta = 2 * np.pi * 1.5 * k / 7
        assert body_yaw(t, p) == pytest.approx(w1 * np.sin(beta) + w2 * np.cos(beta))


def test_lateral_wave_travels_head_to_tail():
    # Each joint peaks 2 pi S_n / N of phase after the joint ahead of it.
    t = np.linspace(0, 2 * np.pi, 3601)[:-1]
    yaws = np.array([body_yaw(x, P) for x in t])
    peak_phase = t[np.argmax(yaws, axis=0)]
    assert np.diff(peak_phase) == pytest.approx(np.full(4, 2 * np.pi / 6), abs=2e-3)


def test_vertical_wave_by_hand():
    # pitch_k = A_p cos(2 (2 pi k/6 + t)); at t = pi/4: cos(pi/2 + 2 pi k/3).
    a = math.pi / 9
    s = math.sin(2 * math.pi / 3)
    expected = [0.0, -a * s, a * s, 0.0, -a * s]
    assert body_pitch(math.pi / 4, P) == pytest.approx(expected, abs=1e-12)


def test_vertical_wave_runs_at_twice_the_gait_frequency():
    for t in np.linspace(0, 2 * np.pi, 9):
        assert body_pitch(t + np.pi, P) == pytest.approx(body_pitch(t, P))
    assert not np.allclose(body_pitch(np.pi / 2, P), body_pitch(0.0, P))


def test_contralateral_legs_in_antiphase():
    for t in np.linspace(0, 2 * np.pi, 37):
        q = posture(t, P)
        assert q.shoulder[:, RIGHT] == pytest.approx(-q.shoulder[:, LEFT])
        psi = leg_phase(t, P)
        assert psi[:, RIGHT] - psi[:, LEFT] == pytest.approx(np.full(6, np.pi))
        boundary = np.isclose(np.sin(psi[:, LEFT]), 0.0, atol=1e-9)
        assert np.all(q.stance[~boundary, LEFT] != q.stance[~boundary, RIGHT])


def test_leg_wave_travels_head_to_tail_and_phase_lb_shifts_legs_only():
    psi = leg_phase(0.3, P)
    assert np.diff(psi[:, LEFT]) == pytest.approx(np.full(5, -2 * np.pi / 6))
    shifted = GaitParams(**{**P.__dict__, "phase_lb": 0.7})
    a, b = posture(0.3, shifted), posture(1.0, P)
    assert a.shoulder == pytest.approx(b.shoulder)
    assert np.array_equal(a.stance, b.stance)
    assert a.yaw == pytest.approx(posture(0.3, P).yaw)


@pytest.mark.parametrize("duty", [0.2, 0.35, 0.5, 0.65, 0.8])
def test_stance_is_the_interval_of_width_2_pi_d_centred_on_retraction(duty):
    # sin(psi) > cos(pi d)  <=>  psi in (pi/2 - pi d, pi/2 + pi d): length 2 pi d, so the
    # stance fraction over a period is exactly d.
    p = GaitParams(n_pairs=6, duty=duty, phase_lb=0.0)
    eps = 1e-6
    for half in (np.pi * duty - eps, -(np.pi * duty - eps)):
        t = np.pi / 2 + half  # module 0, left leg: psi = t
        assert posture(t, p).stance[0, LEFT]
    for half in (np.pi * duty + eps, -(np.pi * duty + eps)):
        assert not posture(np.pi / 2 + half, p).stance[0, LEFT]


@pytest.mark.slow  # 40 drawn gaits x 1000 postures each
@given(duty=st.floats(0.05, 0.95), phase_lb=st.floats(-np.pi, np.pi))
@settings(max_examples=40, deadline=None)
def test_commanded_stance_fraction_over_a_period_equals_duty(duty, phase_lb):
    p = GaitParams(n_pairs=6, duty=duty, phase_lb=phase_lb)
    # midpoint rule on one period: each of a leg's two stance boundaries costs at most
    # one sample, hence 2/m (m = 1000 samples x 40 examples is 40 000 postures)
    m = 1000
    t = (np.arange(m) + 0.5) * 2 * np.pi / m
    stance = np.array([posture(x, p).stance for x in t])
    assert stance.mean(axis=0) == pytest.approx(np.full((6, 2), duty), abs=2.0 / m)


def test_stance_is_retraction_and_lift_follows_stance():
    dt = 1e-5
    for t in np.linspace(0.01, 2 * np.pi, 50, endpoint=False):  # off the stance/swing boundaries
        q, q2 = posture(t, P), posture(t + dt, P)
        moving_back = q2.shoulder < q.shoulder  # shoulder > 0 is protraction (toward head)
        assert np.array_equal(q.stance, moving_back)
        assert np.array_equal(q.lift, np.where(q.stance, 0.0, 0.5))


def test_touchdown_lead_sends_the_lift_down_early_and_leaves_the_stance_alone():
    lead = 0.55
    p0, p1 = GaitParams(phase_lb=-math.pi / 2), GaitParams(phase_lb=-math.pi / 2,
                                                           touchdown_lead=lead)
    ts = np.linspace(0, 2 * math.pi, 2000, endpoint=False)
    down0 = np.array([posture(t, p0).lift == 0.0 for t in ts])
    down1 = np.array([posture(t, p1).lift == 0.0 for t in ts])
    stance1 = np.array([posture(t, p1).stance for t in ts])
    assert (stance1 == down0).all()               # the stance itself is unchanged
    assert (down1 >= down0).all()                 # the lift only goes down earlier ...
    assert down1.mean() == pytest.approx(0.5 + lead / (2 * math.pi), abs=2e-3)
    psi = np.array([leg_phase(t, p1) for t in ts]) % (2 * math.pi)
    early = down1 & ~down0                        # ... in the lead before the stance starts
    before = (2 * math.pi - psi[early]) % (2 * math.pi)   # leg phase left to the stance
    assert (before <= lead + 1e-3).all()


def test_spatial_period_sets_the_wavelength_of_body_and_legs():
    # S_n = 2 on N = 6: the body and the leg waves repeat every 3 modules (the paper's
    # beta(i) = sin/cos(2 pi S_n i / N)); with S_n = 0.5 they span two body lengths.
    import numpy as np
    p = GaitParams(n_pairs=6, a_body=0.4, a_pitch=0.2, a_leg=0.3, spatial_period=2.0)
    for t in (0.0, 0.7, 2.1):
        q = posture(t, p)
        np.testing.assert_allclose(q.yaw[3:], q.yaw[:2], atol=1e-12)
        np.testing.assert_allclose(q.pitch[3:], q.pitch[:2], atol=1e-12)
        np.testing.assert_allclose(q.shoulder[3:], q.shoulder[:3], atol=1e-12)
        k = np.arange(5)
        np.testing.assert_allclose(q.yaw, 0.4 * np.cos(t - 2 * np.pi * 2 * k / 6), atol=1e-12)
    half = GaitParams(n_pairs=6, a_leg=0.3, spatial_period=0.5)
    psi = leg_phase(0.0, half)
    np.testing.assert_allclose(psi[:, 0], -np.pi * np.arange(6) / 6 + half.phase_lb)
