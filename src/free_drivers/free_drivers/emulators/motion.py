"""Motion sources for the emulators: what orientation / rate / acceleration to report."""
from __future__ import annotations

import math
import threading
import time

from free_common.imu_types import quat_from_axis_angle, quat_multiply
from free_common.units import STANDARD_GRAVITY


def _rotate_inv(q, v):
    """R(q)^T · v (world vector in sensor coordinates)."""
    w, x, y, z = q
    qc = (w, -x, -y, -z)
    p = (0.0, v[0], v[1], v[2])
    r = quat_multiply(quat_multiply(qc, p), q)
    return r[1], r[2], r[3]


class Motion:
    """Rotation φ(t) about ``axis`` (default z = FREE axis): q = (cos φ/2, sin φ/2·axis)."""

    def __init__(self, axis=(0.0, 0.0, 1.0), gyro_bias=(0.0, 0.0, 0.0), drift_rate: float = 0.0):
        self.axis = tuple(axis)
        self.gyro_bias = tuple(gyro_bias)
        self.drift_rate = float(drift_rate)     # rad/s of fake orientation drift (device fusion)
        self.t0 = time.monotonic()

    def angle(self, t: float):
        """(φ, φ̇) at emulator time t (s since start)."""
        return 0.0, 0.0

    def state(self, t: float | None = None):
        """(quaternion w,x,y,z, gyro rad/s, accel m/s²) at time t (default now)."""
        if t is None:
            t = time.monotonic() - self.t0
        phi, rate = self.angle(t)
        phi_dev = phi + self.drift_rate * t
        q = quat_from_axis_angle(self.axis, phi_dev)
        gyro = tuple(rate * a + b for a, b in zip(self.axis, self.gyro_bias))
        accel = _rotate_inv(q, (0.0, 0.0, STANDARD_GRAVITY))
        return q, gyro, accel


class StaticMotion(Motion):
    def __init__(self, angle: float = 0.0, **kw):
        super().__init__(**kw)
        self.fixed = float(angle)

    def angle(self, t):
        return self.fixed, 0.0


class SineMotion(Motion):
    def __init__(self, amplitude: float = 0.5, frequency: float = 0.2, offset: float = 0.0, **kw):
        super().__init__(**kw)
        self.a, self.f, self.offset = float(amplitude), float(frequency), float(offset)

    def angle(self, t):
        w = 2 * math.pi * self.f
        return self.offset + self.a * math.sin(w * t), self.a * w * math.cos(w * t)


class FollowMotion(Motion):
    """φ, φ̇ set from outside (e.g. a FREE model driven by the measured pressure)."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self._lock = threading.Lock()
        self._phi = 0.0
        self._rate = 0.0

    def set(self, phi: float, rate: float = 0.0) -> None:
        with self._lock:
            self._phi, self._rate = float(phi), float(rate)

    def angle(self, t):
        with self._lock:
            return self._phi, self._rate


class ConstantRateMotion(Motion):
    """Steady rotation φ = φ0 + ω·t (e.g. a FREE turning while a rest window runs)."""

    def __init__(self, rate: float, angle: float = 0.0, **kw):
        super().__init__(**kw)
        self.rate, self.angle0 = float(rate), float(angle)

    def angle(self, t):
        return self.angle0 + self.rate * t, self.rate
