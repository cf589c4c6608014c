"""Unit tests of the simulated end-cap IMU: free_sim.imu_model."""
import math

import numpy as np
import pytest

from free_sim.imu_model import MIN_VARIANCE, ImuModel, ImuNoise, ImuSample

DEG = math.pi / 180.0


def _series(imu, n, dt, phi=0.0, phi_dot=0.0, s_ddot=0.0, phi_ddot=0.0):
    return [imu.measure(phi, phi_dot, s_ddot, phi_ddot, dt) for _ in range(n)]


def _yaw(q):
    w, x, y, z = q
    return 2.0 * math.atan2(z, w)


def test_ideal_is_exact():
    imu = ImuModel('ideal')
    cases = ((0.0, 0.0, 0.0, 0.0), (0.7, -3.0, 0.25, 40.0), (-2.5, 11.0, -1.0, 0.0))
    for phi, w, sdd, pdd in cases:
        m = imu.measure(phi, w, sdd, pdd, 0.002)
        assert isinstance(m, ImuSample)
        assert m.orientation == (math.cos(phi / 2), 0.0, 0.0, math.sin(phi / 2))
        assert m.angle == phi
        assert m.angular_velocity == (0.0, 0.0, w)
        assert m.linear_acceleration == (0.0, 0.0, sdd - 9.81)
        assert m.orientation_covariance[0] == MIN_VARIANCE      # known (not "all zero")
        assert m.orientation_covariance[1] == 0.0


def test_quaternion_convention_about_free_axis():
    m = ImuModel('ideal').measure(1.2, 0.0, 0.0, 0.0, 0.01)
    w, x, y, z = m.orientation
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0, abs=1e-15)
    assert x == 0.0 and y == 0.0
    assert _yaw(m.orientation) == pytest.approx(1.2, abs=1e-15)


def test_gravity_and_lever_arm_conventions():
    hanging = ImuModel('ideal')
    assert hanging.measure(0, 0, 0, 0, 0.01).linear_acceleration[2] == pytest.approx(-9.81)
    upright = ImuModel('ideal', gravity_axis=-9.81)
    assert upright.measure(0, 0, 0.5, 0, 0.01).linear_acceleration[2] == pytest.approx(10.31)
    off = ImuModel('ideal', lever_arm=0.01)
    a = off.measure(0.0, 4.0, 0.0, 30.0, 0.01).linear_acceleration
    assert a[0] == pytest.approx(-0.01 * 16.0) and a[1] == pytest.approx(0.3)


def test_deterministic_for_seed():
    a = _series(ImuModel('bno055', seed=7), 200, 0.01, phi=0.3, phi_dot=1.0)
    b = _series(ImuModel('bno055', seed=7), 200, 0.01, phi=0.3, phi_dot=1.0)
    c = _series(ImuModel('bno055', seed=8), 200, 0.01, phi=0.3, phi_dot=1.0)
    assert a == b
    assert a != c
    imu = ImuModel('razor', seed=3)
    first = _series(imu, 50, 0.01)
    imu.reset()
    assert _series(imu, 50, 0.01) == first


def test_razor_drifts_about_two_degrees_per_second():
    imu = ImuModel('razor', seed=1)
    n, dt = 1000, 0.01                               # 10 s at the Razor's 100 Hz
    samples = _series(imu, n, dt)
    t = dt * np.arange(1, n + 1)
    yaw = np.unwrap([_yaw(m.orientation) for m in samples])
    slope = np.polyfit(t, yaw, 1)[0]
    assert slope / DEG == pytest.approx(2.0, rel=0.05)
    gz = np.array([m.angular_velocity[2] for m in samples])
    assert gz.mean() == pytest.approx(2.0 * DEG, rel=0.05)
    assert yaw[-1] / DEG > 15.0                      # a stationary FREE "rotates" ~20° in 10 s


def test_drift_ordering_vmu931_least():
    drift = {}
    for name in ('vmu931', 'bno055', 'razor'):
        imu = ImuModel(name, seed=2)
        drift[name] = abs(_yaw(_series(imu, 3000, 0.01)[-1].orientation))
    assert drift['vmu931'] < drift['bno055'] < drift['razor']
    assert drift['vmu931'] < 2.0 * DEG                # < 0.07 °/s over 30 s


def test_noise_statistics_and_covariance_match_profile():
    noise = ImuNoise.profile('bno055').replace(gyro_bias_initial=0.0, gyro_bias_random_walk=0.0)
    imu = ImuModel(noise, seed=5)
    s = _series(imu, 5000, 0.01, phi=0.5, phi_dot=2.0, s_ddot=0.1)
    gz = np.array([m.angular_velocity[2] for m in s])
    gx = np.array([m.angular_velocity[0] for m in s])
    az = np.array([m.linear_acceleration[2] for m in s])
    ang = np.array([m.angle for m in s])
    assert gz.mean() == pytest.approx(2.0, abs=4 * noise.gyro_noise / math.sqrt(5000))
    assert gz.std() == pytest.approx(noise.gyro_noise, rel=0.05)
    assert gx.std() == pytest.approx(noise.gyro_noise, rel=0.05)
    assert az.std() == pytest.approx(noise.accel_noise, rel=0.05)
    assert ang.std() == pytest.approx(noise.orientation_noise, rel=0.05)
    m = s[0]
    assert m.angular_velocity_covariance[0] == pytest.approx(noise.gyro_noise ** 2)
    assert m.angular_velocity_covariance[8] == pytest.approx(noise.gyro_noise ** 2)
    assert m.linear_acceleration_covariance[4] == pytest.approx(noise.accel_noise ** 2)
    assert m.orientation_covariance[8] == pytest.approx(noise.orientation_noise ** 2)
    assert len(m.orientation_covariance) == 9


def test_bias_random_walk_grows_like_sqrt_time():
    noise = ImuNoise(gyro_bias_random_walk=0.01)
    finals = []
    for seed in range(200):
        imu = ImuModel(noise, seed=seed)
        _series(imu, 100, 0.04)                      # 4 s
        finals.append(imu.bias)
    assert np.std(finals) == pytest.approx(0.01 * math.sqrt(4.0), rel=0.15)


def test_profiles_and_errors():
    assert set(ImuNoise.profiles()) == {'ideal', 'bno055', 'razor', 'vmu931'}
    ideal = ImuNoise.profile('ideal')
    assert (ideal.gyro_noise, ideal.accel_noise, ideal.orientation_noise,
            ideal.gyro_bias_initial, ideal.gyro_bias_random_walk) == (0, 0, 0, 0, 0)
    assert ImuNoise.profile('razor').gyro_bias_initial == pytest.approx(0.0349, abs=5e-4)
    with pytest.raises(KeyError, match='razor'):
        ImuNoise.profile('mpu6050')
    with pytest.raises(ValueError):
        ImuNoise(gyro_noise=-1.0)
    with pytest.raises(ValueError):
        ImuNoise(rate_hz=0.0)
    with pytest.raises(ValueError):
        ImuNoise(accel_noise=float('nan'))
    imu = ImuModel('ideal')
    with pytest.raises(ValueError):
        imu.measure(0.0, 0.0, 0.0, 0.0, -0.01)
    with pytest.raises(ValueError):
        imu.measure(float('nan'), 0.0, 0.0, 0.0, 0.01)
    with pytest.raises(TypeError):
        ImuModel(42)
