"""Unit tests of free_control.trajectory (no ROS)."""
import math

import numpy as np
import pytest

from free_control.trajectory import CubicTrajectory, ReferenceGenerator, cubic_segment, hermite_segment


def test_cubic_segment_boundary_conditions():
    p0, pf, tf = 0.2, -0.5, 1.5                       # Eq. 3.28
    assert cubic_segment(p0, pf, tf, 0.0) == (p0, 0.0, 0.0)
    phi, v, _ = cubic_segment(p0, pf, tf, tf)
    assert phi == pf and v == 0.0
    phi, v, _ = cubic_segment(p0, pf, tf, 1e-9)
    assert phi == pytest.approx(p0) and v == pytest.approx(0.0, abs=1e-7)
    phi, v, _ = cubic_segment(p0, pf, tf, tf - 1e-9)
    assert phi == pytest.approx(pf) and v == pytest.approx(0.0, abs=1e-7)


def test_cubic_segment_equation_3_29_corrected():
    p0, pf, tf = 0.0, math.radians(-10), 0.1          # thesis Fig. 3.10 manoeuvre
    mid = cubic_segment(p0, pf, tf, tf / 2)
    assert mid.phi == pytest.approx((p0 + pf) / 2)
    assert mid.phi_dot == pytest.approx(1.5 * (pf - p0) / tf)   # peak rate of the cubic
    assert mid.phi_ddot == pytest.approx(0.0, abs=1e-9)
    t = 0.03
    assert cubic_segment(p0, pf, tf, t).phi == pytest.approx(
        p0 + 3 * (pf - p0) * t ** 2 / tf ** 2 - 2 * (pf - p0) * t ** 3 / tf ** 3)


def test_cubic_segment_monotonic_and_derivatives_consistent():
    p0, pf, tf = 0.0, 1.0, 2.0
    ts = np.linspace(0, tf, 401)
    phis = np.array([cubic_segment(p0, pf, tf, t).phi for t in ts])
    assert np.all(np.diff(phis) > 0)
    h = 1e-6
    for t in (0.3, 1.0, 1.7):
        a, b = cubic_segment(p0, pf, tf, t - h), cubic_segment(p0, pf, tf, t + h)
        mid = cubic_segment(p0, pf, tf, t)
        assert mid.phi_dot == pytest.approx((b.phi - a.phi) / (2 * h), rel=1e-6)
        assert mid.phi_ddot == pytest.approx((b.phi_dot - a.phi_dot) / (2 * h), rel=1e-5, abs=1e-6)


def test_cubic_segment_clamped_outside():
    assert cubic_segment(1.0, 2.0, 1.0, -3.0) == (1.0, 0.0, 0.0)
    assert cubic_segment(1.0, 2.0, 1.0, 5.0) == (2.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        cubic_segment(1.0, 2.0, 0.0, 0.5)
    with pytest.raises(ValueError):
        cubic_segment(math.nan, 2.0, 1.0, 0.5)


def test_hermite_segment_end_conditions():
    p = hermite_segment(0.1, 2.0, 1.0, -0.5, 0.8, 0.0)
    assert p.phi == pytest.approx(0.1) and p.phi_dot == pytest.approx(2.0)
    p = hermite_segment(0.1, 2.0, 1.0, -0.5, 0.8, 0.8)
    assert p.phi == pytest.approx(1.0) and p.phi_dot == pytest.approx(-0.5)


def test_trajectory_hits_each_waypoint_at_its_time():
    wps = [(1.5, math.radians(40)), (3.0, math.radians(10)), (4.5, math.radians(70))]
    tr = CubicTrajectory(wps, t0=10.0, phi0=0.0)
    assert tr.end_time == pytest.approx(14.5)
    for t_rel, phi in wps:
        s = tr.sample(10.0 + t_rel)
        assert s.phi == pytest.approx(phi)
        assert s.phi_dot == pytest.approx(0.0, abs=1e-12)
    # C1 continuity at the interior knots
    for t_rel, _ in wps[:-1]:
        a, b = tr.sample(10.0 + t_rel - 1e-7), tr.sample(10.0 + t_rel + 1e-7)
        assert a.phi == pytest.approx(b.phi, abs=1e-6)
        assert a.phi_dot == pytest.approx(b.phi_dot, abs=1e-5)
    assert tr.sample(100.0) == (math.radians(70), 0.0, 0.0)
    assert tr.is_done(14.5) and not tr.is_done(14.4)
    # the first segment is exactly Eq. 3.29
    assert tr.sample(10.75).phi == pytest.approx(cubic_segment(0.0, math.radians(40), 1.5, 0.75).phi)


def test_trajectory_with_velocities():
    tr = CubicTrajectory([(1.0, 1.0), (2.0, 2.0)], velocities=[1.5, 0.0])
    assert tr.sample(1.0).phi_dot == pytest.approx(1.5)
    with pytest.raises(ValueError):
        CubicTrajectory([(1.0, 1.0), (2.0, 2.0)], velocities=[1.5, 0.3])
    with pytest.raises(ValueError):
        CubicTrajectory([(1.0, 1.0), (2.0, 2.0)], velocities=[1.5])


@pytest.mark.parametrize('wps', [
    [], [(0.0, 1.0)], [(1.0, 1.0), (1.0, 2.0)], [(2.0, 1.0), (1.0, 2.0)], [(-1.0, 1.0)],
    [(1.0, math.nan)], [(math.inf, 1.0)], [(1.0,)], ['ab'],
])
def test_trajectory_rejects_bad_waypoints(wps):
    with pytest.raises(ValueError):
        CubicTrajectory(wps)


def test_new_goal_mid_motion_is_continuous_in_position_and_rate():
    gen = ReferenceGenerator()
    gen.set_trajectory(0.0, [(2.0, 1.0)])
    ts = 0.7
    before = gen.sample(ts)
    assert before.phi_dot > 0.1                          # really in motion
    gen.set_trajectory(ts, [(1.0, -0.5)])
    after = gen.sample(ts)
    assert after.phi == pytest.approx(before.phi, abs=1e-12)
    assert after.phi_dot == pytest.approx(before.phi_dot, abs=1e-12)
    eps = 1e-6
    assert gen.sample(ts + eps).phi == pytest.approx(before.phi + before.phi_dot * eps, abs=1e-9)
    assert gen.sample(ts + 1.0) == (-0.5, 0.0, 0.0)
    assert gen.target == -0.5 and gen.mode == 'trajectory'
    assert gen.is_done(ts + 1.0) and not gen.is_done(ts + 0.5)


def test_setpoint_is_a_step_and_hold_freezes():
    gen = ReferenceGenerator(0.1)
    assert gen.sample(0.0) == (0.1, 0.0, 0.0)
    gen.set_setpoint(1.0, 0.8)
    assert gen.sample(1.0) == (0.8, 0.0, 0.0)
    assert gen.mode == 'setpoint'
    gen.set_trajectory(2.0, [(1.0, 0.0)])
    mid = gen.sample(2.5)
    assert mid.phi == pytest.approx(0.4)
    gen.hold(2.5)
    assert gen.mode == 'hold'
    assert gen.sample(9.0) == (pytest.approx(0.4), 0.0, 0.0)


def test_generator_rejects_bad_commands_and_keeps_active_one():
    gen = ReferenceGenerator()
    gen.set_setpoint(0.0, 0.5)
    with pytest.raises(ValueError):
        gen.set_setpoint(1.0, math.nan)
    with pytest.raises(ValueError):
        gen.set_trajectory(1.0, [(1.0, 1.0), (0.5, 2.0)])
    with pytest.raises(ValueError):
        gen.set_trajectory(math.inf, [(1.0, 1.0)])
    assert gen.sample(2.0) == (0.5, 0.0, 0.0)
    assert gen.mode == 'setpoint'
