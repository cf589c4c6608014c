"""Start-up rest calibration: gyro bias, rest check, optional drift removal."""
import math
import random

import pytest

from free_common.imu_types import ImuSample, quat_from_axis_angle, twist_angle
from free_drivers.gyro_bias import RestCalibrator


def feed(cal, bias=(0.01, -0.02, 0.03), noise=0.001, drift=0.0, n=200, dt=0.01):
    rng = random.Random(3)
    for k in range(n):
        t = k * dt
        g = tuple(b + rng.gauss(0, noise) for b in bias)
        q = quat_from_axis_angle((0, 0, 1), drift * t)
        if cal.add(t, ImuSample(orientation=q, angular_velocity=g)):
            return t
    return None


def test_bias_estimated_and_subtracted():
    cal = RestCalibrator(1.0)
    assert cal.active
    assert feed(cal) == pytest.approx(1.0)
    assert cal.ok and cal.bias == pytest.approx((0.01, -0.02, 0.03), abs=5e-4)
    s = cal.apply(2.0, ImuSample(angular_velocity=(0.01, -0.02, 0.03)))
    assert s.angular_velocity == pytest.approx((0, 0, 0), abs=5e-4)


def test_moving_during_window_is_rejected():
    cal = RestCalibrator(1.0, max_std=0.02)
    feed(cal, noise=0.2)
    assert cal.done and not cal.ok and 'not at rest' in cal.reason
    s = cal.apply(2.0, ImuSample(angular_velocity=(0.5, 0.0, 0.0)))
    assert s.angular_velocity == (0.5, 0.0, 0.0)


def test_drift_rate_estimated_and_removed():
    cal = RestCalibrator(1.0, drift_axis=(0.0, 0.0, 1.0))
    drift = math.radians(2.0)                   # the thesis's ~2°/s
    feed(cal, drift=drift)
    assert cal.ok and cal.drift_rate == pytest.approx(drift, rel=1e-6)
    t = 30.0
    s = cal.apply(t, ImuSample(orientation=quat_from_axis_angle((0, 0, 1), drift * t + 0.4)))
    assert twist_angle(s.orientation) == pytest.approx(0.4, abs=1e-9)


def test_disabled_and_too_few_samples():
    off = RestCalibrator(0.0)
    assert off.done and not off.active and off.status() == {'rest_calibration': 'disabled'}
    few = RestCalibrator(0.05)
    feed(few, n=10)
    assert not few.ok and 'only' in few.reason
