"""Unit tests of free_control.rotation (no ROS)."""
import math

import pytest

from free_control.rotation import (
    RotationEstimator,
    from_actuated,
    handedness_from_winding,
    plant_sign,
    to_actuated,
    twist_angle,
    winding_sign,
    wrap_angle,
)


def qaxis(axis, angle):
    n = math.sqrt(sum(a * a for a in axis))
    s = math.sin(angle / 2) / n
    return (math.cos(angle / 2), axis[0] * s, axis[1] * s, axis[2] * s)


def qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


@pytest.mark.parametrize('phi', [0.0, 0.3, -1.2, 3.0, -3.1])
def test_twist_of_pure_axis_rotation(phi):
    # the simulator's IMU convention: q = (cos(phi/2), 0, 0, sin(phi/2))
    assert twist_angle((math.cos(phi / 2), 0, 0, math.sin(phi / 2))) == pytest.approx(phi)


def test_twist_wraps_and_sign_of_q_irrelevant():
    q = qaxis((0, 0, 1), 4.0)                           # 4 rad -> 4 - 2 pi
    assert twist_angle(q) == pytest.approx(4.0 - 2 * math.pi)
    assert twist_angle(tuple(-c for c in q)) == pytest.approx(4.0 - 2 * math.pi)
    assert twist_angle(tuple(3 * c for c in qaxis((0, 0, 1), 0.5))) == pytest.approx(0.5)


@pytest.mark.parametrize('swing_axis,swing', [((1, 0, 0), math.radians(20)),
                                             ((1, 1, 0), math.radians(60)),
                                             ((0, 1, 0), math.radians(1e-4))])
def test_twist_with_swing(swing_axis, swing):
    tw = math.radians(60)
    qs, qt = qaxis(swing_axis, swing), qaxis((0, 0, 1), tw)
    assert twist_angle(qmul(qs, qt)) == pytest.approx(tw, abs=1e-12)
    assert twist_angle(qmul(qt, qs)) == pytest.approx(tw, abs=1e-12)
    # a naive yaw-from-z-component formula would be off by the swing
    assert abs(2 * math.asin(qmul(qs, qt)[3]) - tw) > 1e-3 or swing < 1e-3


def test_twist_about_other_axis():
    q = qaxis((1, 0, 0), 0.7)
    assert twist_angle(q, axis=(2, 0, 0)) == pytest.approx(0.7)
    assert twist_angle(q, axis=(-1, 0, 0)) == pytest.approx(-0.7)
    assert twist_angle(q) == pytest.approx(0.0)


@pytest.mark.parametrize('q,axis', [
    ((0.0, 1.0, 0.0, 0.0), (0, 0, 1)),                 # half turn about x: twist undefined
    ((0, 0, 0, 0), (0, 0, 1)), ((1, 0, 0, math.nan), (0, 0, 1)), ((1, 0, 0), (0, 0, 1)),
    ((1, 0, 0, 0), (0, 0, 0)), (None, (0, 0, 1)),
])
def test_twist_bad_input(q, axis):
    with pytest.raises(ValueError):
        twist_angle(q, axis)


def test_wrap_angle():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


def test_estimator_unwraps_across_pi_both_ways():
    est = RotationEstimator()
    t, phi = 0.0, 0.0
    est.update(t, qaxis((0, 0, 1), phi))
    for _ in range(40):                                  # 0 -> 12 rad (~ 2 turns)
        phi += 0.3
        t += 0.01
        out, rate = est.update(t, qaxis((0, 0, 1), phi))
        assert rate == pytest.approx(30.0)
    assert out == pytest.approx(phi)
    for _ in range(80):                                  # and back to -12 rad
        phi -= 0.3
        t += 0.01
        out, rate = est.update(t, qaxis((0, 0, 1), phi))
    assert out == pytest.approx(phi) and phi < -11.0
    assert rate == pytest.approx(-30.0)


def test_estimator_zero_capture_and_sign():
    est = RotationEstimator(handedness_sign=-1)
    est.update(0.0, qaxis((0, 0, 1), 1.0))
    assert est.phi == 0.0
    est.update(0.1, qaxis((0, 0, 1), 1.2))
    assert est.phi == pytest.approx(-0.2)
    assert est.phi_dot == pytest.approx(-2.0)
    est.capture_zero()
    assert est.phi == 0.0
    est.update(0.2, qaxis((0, 0, 1), 1.3))
    assert est.phi == pytest.approx(-0.1)


def test_estimator_without_auto_zero_and_capture_pending():
    est = RotationEstimator(capture_on_first_sample=False)
    est.update(0.0, qaxis((0, 0, 1), 0.5))
    assert est.phi == pytest.approx(0.5) and not est.zero_captured
    est2 = RotationEstimator(capture_on_first_sample=False)
    est2.capture_zero()                                  # no sample yet: at the next one
    est2.update(0.0, qaxis((0, 0, 1), 0.5))
    assert est2.phi == 0.0 and est2.zero_captured


def test_estimator_prefers_gyro():
    est = RotationEstimator()
    est.update(0.0, qaxis((0, 0, 1), 0.0), angular_velocity=(0.3, -0.2, 1.5))
    assert est.phi_dot == pytest.approx(1.5)
    est.update(0.01, qaxis((0, 0, 1), 0.1), angular_velocity=(0.0, 0.0, 2.0))
    assert est.phi_dot == pytest.approx(2.0)             # not the finite difference 10
    est.update(0.02, qaxis((0, 0, 1), 0.2))
    assert est.phi_dot == pytest.approx(10.0)


def test_estimator_rejects_bad_samples_and_keeps_state():
    est = RotationEstimator()
    est.update(1.0, qaxis((0, 0, 1), 0.2))
    est.update(1.1, qaxis((0, 0, 1), 0.4))
    snap = (est.phi, est.phi_dot, est.samples)
    for args in [(1.1, qaxis((0, 0, 1), 0.5)), (1.05, qaxis((0, 0, 1), 0.5)),
                 (math.nan, qaxis((0, 0, 1), 0.5)), (1.2, (math.nan, 0, 0, 1)),
                 (1.2, (0, 1, 0, 0))]:
        with pytest.raises(ValueError):
            est.update(*args)
        assert (est.phi, est.phi_dot, est.samples) == snap
    with pytest.raises(ValueError):
        est.update(1.2, qaxis((0, 0, 1), 0.5), angular_velocity=(0, 0, math.inf))
    with pytest.raises(ValueError):
        RotationEstimator(handedness_sign=0.5)


def test_winding_sign_and_plant_sign():
    g = math.radians(40)
    assert winding_sign(g) == 1 and winding_sign(-g) == -1
    assert handedness_from_winding(-g) == 'left' and handedness_from_winding(g) == 'right'
    assert plant_sign(winding_angle=-g) == 1             # Gamma < 0: pressure -> phi > 0
    assert plant_sign(winding_angle=g) == -1
    assert plant_sign('left') == 1 and plant_sign('RIGHT') == -1
    assert plant_sign('left', -g) == 1
    with pytest.raises(ValueError):
        plant_sign('right', -g)                           # contradiction
    with pytest.raises(ValueError):
        plant_sign('up')
    with pytest.raises(ValueError):
        plant_sign()
    with pytest.raises(ValueError):
        winding_sign(0.0)


def test_actuated_coordinate_roundtrip():
    for sign in (1, -1):
        assert from_actuated(to_actuated(0.7, sign), sign) == 0.7
    assert to_actuated(0.7, -1) == -0.7
