"""Simulated end-cap IMU (thesis Sec. 5.1: SparkFun Razor, Adafruit BNO055, VMU931).

Pure Python (no rclpy).  Produces what an IMU driver publishes in sensor_msgs/Imu (REP 145).

Frame convention (documented contract with the simulator node):
* IMU z axis = FREE axis, pointing from the fixed end to the end cap (+s); φ is
  right-handed about it.  Orientation q = (w, x, y, z) = (cos(θ/2), 0, 0, sin(θ/2)) with
  θ = φ + ∫bias dt + orientation noise (a fusion filter's heading drifts with gyro bias).
* angular_velocity = (n_x, n_y, φ̇ + bias + n_z).
* linear_acceleration is specific force (what an accelerometer reads, gravity included):
  a_z = s̈ - g_axis, where g_axis is the component of gravity along +z.  The default
  g_axis = +9.81 is the hanging FREE (cap below) that matches FreeParams' default load
  F_l = +m_l·g along +s -- so at rest a_z = -9.81 m/s² (z points down).  An IMU mounted
  ``lever_arm`` off the axis also sees -lever_arm·φ̇² (x, centripetal) and lever_arm·φ̈
  (y, tangential).
* Covariances are the diagonal noise variances (row-major 3x3), floored at MIN_VARIANCE
  so that an 'ideal' IMU does not report all zeros ("covariance unknown" in sensor_msgs).

Noise profiles are ESTIMATES: white-noise levels from the typical datasheet densities
(BNO055 0.014 °/s/√Hz, 150 µg/√Hz; Razor's MPU-9250 0.01 °/s/√Hz, 300 µg/√Hz) over the
output bandwidth; drift from the thesis: the Razor drifted "2° ... per second" (Sec. 5.1),
the VMU931 "operated with minimum drift" (Sec. 5.4).  Override fields to match a rig.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple, Optional, Tuple, Union

import numpy as np

MIN_VARIANCE = 1e-12
_BLOCK = 256            # readings' worth of noise drawn per numpy call
_DEG = math.pi / 180.0


@dataclass(frozen=True)
class ImuNoise:
    """Noise and drift of one IMU (all standard deviations per output sample).

    gyro_noise             white noise of each gyro axis, rad/s
    accel_noise            white noise of each accelerometer axis, m/s²
    orientation_noise      white noise of the heading θ, rad
    gyro_bias_initial      z-gyro bias at start, rad/s (its integral drifts the heading)
    gyro_bias_random_walk  bias random walk, rad/s/√s
    rate_hz                output data rate the simulator should publish at, Hz
    """

    gyro_noise: float = 0.0
    accel_noise: float = 0.0
    orientation_noise: float = 0.0
    gyro_bias_initial: float = 0.0
    gyro_bias_random_walk: float = 0.0
    rate_hz: float = 100.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = float(getattr(self, f.name))
            object.__setattr__(self, f.name, v)
            if not math.isfinite(v):
                raise ValueError(f'ImuNoise.{f.name} must be finite, got {v!r}')
            if f.name != 'gyro_bias_initial' and v < 0.0:
                raise ValueError(f'ImuNoise.{f.name} must be >= 0, got {v!r}')
        if self.rate_hz <= 0.0:
            raise ValueError(f'ImuNoise.rate_hz must be > 0, got {self.rate_hz!r}')

    @classmethod
    def profile(cls, name: str) -> 'ImuNoise':
        """'ideal', 'bno055', 'razor' or 'vmu931' (see module docstring)."""
        if name not in IMU_PROFILES:
            raise KeyError(f'unknown IMU profile {name!r}; available: {", ".join(IMU_PROFILES)}')
        return IMU_PROFILES[name]

    @staticmethod
    def profiles():
        return list(IMU_PROFILES)

    def replace(self, **changes) -> 'ImuNoise':
        return dataclasses.replace(self, **changes)


IMU_PROFILES = {
    # exact measurements
    'ideal': ImuNoise(rate_hz=1000.0),
    # Bosch BNO055, NDOF fusion at 100 Hz: 0.014 °/s/√Hz·√50 Hz ≈ 0.1 °/s;
    # 150 µg/√Hz·√50 Hz ≈ 0.010 m/s²; heading noise ~0.1°; small drift 0.1 °/s (estimate).
    'bno055': ImuNoise(gyro_noise=0.1 * _DEG, accel_noise=0.010, orientation_noise=0.1 * _DEG,
                       gyro_bias_initial=0.1 * _DEG, gyro_bias_random_walk=1e-4, rate_hz=100.0),
    # SparkFun 9DoF Razor M0 (MPU-9250), 100 Hz default: 0.01 °/s/√Hz·√50 ≈ 0.07 °/s;
    # 300 µg/√Hz·√50 ≈ 0.021 m/s²; heading noise ~0.2°; drift 2 °/s (thesis Sec. 5.1).
    'razor': ImuNoise(gyro_noise=0.07 * _DEG, accel_noise=0.021, orientation_noise=0.2 * _DEG,
                      gyro_bias_initial=2.0 * _DEG, gyro_bias_random_walk=1e-4, rate_hz=100.0),
    # Variense VMU931: least drift of the three (thesis Sec. 5.4); 200 Hz (estimate).
    'vmu931': ImuNoise(gyro_noise=0.05 * _DEG, accel_noise=0.010, orientation_noise=0.05 * _DEG,
                       gyro_bias_initial=0.02 * _DEG, gyro_bias_random_walk=2e-5, rate_hz=200.0),
}


class ImuSample(NamedTuple):
    """One simulated IMU reading, field layout as sensor_msgs/Imu."""

    orientation: Tuple[float, float, float, float]          # (w, x, y, z)
    angular_velocity: Tuple[float, float, float]             # rad/s
    linear_acceleration: Tuple[float, float, float]          # m/s², specific force
    orientation_covariance: Tuple[float, ...]                # 9, row-major
    angular_velocity_covariance: Tuple[float, ...]
    linear_acceleration_covariance: Tuple[float, ...]
    angle: float                                             # θ = φ + drift + noise, rad


def _diag(var: float) -> Tuple[float, ...]:
    v = max(var, MIN_VARIANCE)
    return (v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, v)


class ImuModel:
    """IMU on the end cap; ``measure`` is deterministic for a given ``seed``.

    noise        ImuNoise or profile name
    seed         numpy Generator seed (None -> fresh OS entropy)
    gravity_axis component of gravity along +z (= +s), m/s²; +9.81 hanging (default)
    lever_arm    radial distance of the IMU from the FREE axis, m
    """

    def __init__(self, noise: Union[ImuNoise, str] = 'ideal', seed: Optional[int] = 0,
                 gravity_axis: float = 9.81, lever_arm: float = 0.0):
        self.noise = ImuNoise.profile(noise) if isinstance(noise, str) else noise
        if not isinstance(self.noise, ImuNoise):
            raise TypeError(f'noise must be ImuNoise or a profile name, got {noise!r}')
        self.gravity_axis = float(gravity_axis)
        self.lever_arm = float(lever_arm)
        if not (math.isfinite(self.gravity_axis) and math.isfinite(self.lever_arm)):
            raise ValueError('gravity_axis and lever_arm must be finite')
        self._seed = seed
        n = self.noise
        self.orientation_covariance = _diag(n.orientation_noise ** 2)
        self.angular_velocity_covariance = _diag(n.gyro_noise ** 2)
        self.linear_acceleration_covariance = _diag(n.accel_noise ** 2)
        self.reset()

    def reset(self, seed: Optional[int] = None) -> None:
        """Restart noise stream (same seed unless given), bias and heading drift."""
        if seed is not None:
            self._seed = seed
        self._rng = np.random.default_rng(self._seed)
        self._buf = []          # pre-drawn standard normals, consumed 8 per reading
        self._pos = 0
        self._bias = self.noise.gyro_bias_initial
        self._drift = 0.0
        self._time = 0.0

    @property
    def bias(self) -> float:
        """Current z-gyro bias, rad/s."""
        return self._bias

    @property
    def drift(self) -> float:
        """Accumulated heading drift ∫bias dt, rad."""
        return self._drift

    def measure(self, phi: float, phi_dot: float, s_ddot: float, phi_ddot: float,
                dt: float) -> ImuSample:
        """Reading for the true state; ``dt`` is the time since the previous reading (s)."""
        dt = float(dt)
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise ValueError(f'dt must be a non-negative finite time (s), got {dt!r}')
        phi, phi_dot, s_ddot, phi_ddot = float(phi), float(phi_dot), float(s_ddot), float(phi_ddot)
        if not math.isfinite(phi + phi_dot + s_ddot + phi_ddot):
            raise ValueError('IMU inputs must be finite')
        n = self.noise
        pos = self._pos
        if pos + 8 > len(self._buf):
            self._buf = self._rng.standard_normal(8 * _BLOCK).tolist()
            pos = 0
        z = self._buf[pos:pos + 8]
        self._pos = pos + 8
        # bias: trapezoidal integral of a random walk over dt
        b0 = self._bias
        self._bias = b0 + n.gyro_bias_random_walk * math.sqrt(dt) * z[0]
        self._drift += 0.5 * (b0 + self._bias) * dt
        self._time += dt
        theta = phi + self._drift + n.orientation_noise * z[1]
        half = 0.5 * theta
        gn, an = n.gyro_noise, n.accel_noise
        arm = self.lever_arm
        return ImuSample(
            orientation=(math.cos(half), 0.0, 0.0, math.sin(half)),
            angular_velocity=(gn * z[2], gn * z[3], phi_dot + self._bias + gn * z[4]),
            linear_acceleration=(-arm * phi_dot * phi_dot + an * z[5],
                                 arm * phi_ddot + an * z[6],
                                 s_ddot - self.gravity_axis + an * z[7]),
            orientation_covariance=self.orientation_covariance,
            angular_velocity_covariance=self.angular_velocity_covariance,
            linear_acceleration_covariance=self.linear_acceleration_covariance,
            angle=theta,
        )
