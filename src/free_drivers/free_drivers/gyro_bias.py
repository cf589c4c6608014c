"""Start-up rest calibration: gyro bias and (optionally) orientation drift rate.

The thesis (Sec. 5.1) saw ~2°/s drift of the IMU rotation angle; with the FREE at rest
for ``duration`` seconds after the first sample the driver estimates

* the gyro bias b (mean rate per axis) — subtracted from every published
  ``angular_velocity``;
* with ``drift_axis`` set, the drift rate ω_d of the device's fused orientation about that
  world axis (least-squares slope of the unwrapped twist angle) — the published
  orientation is then rotated by −ω_d·(t − t₀) about that axis.  This removes a constant
  drift only; it is off by default because the fused quaternion of the BNO055/VMU931 is
  usually better left alone.  Orientation is never integrated from the gyro here.

The window is **refused** — logged by the node, counted in ``rejections``, and the
previously accepted bias (the ``initial_bias``, zeros unless configured) kept — when the
device was not at rest.  A variance test alone does not see a steady rotation (a
constant 20 °/s has zero variance), so all of these must hold:

* every gyro axis σ ≤ ``max_std`` rad/s;
* every bias component |b| ≤ ``max_bias`` rad/s — the gyro's datasheet zero-rate offset
  with margin (BNO055 datasheet Table 0-2: ±1 °/s; MPU-9250 product spec. Table 1
  "Initial ZRO tolerance" ±5 °/s; VMU931: no datasheet figure found, 5 °/s assumed —
  a parameter).  A bias larger than that is a rotation, not an offset;
* the accelerometer is still: σ of every axis ≤ ``max_accel_std`` m/s² and the mean
  magnitude within ``gravity_tol`` of g (skipped when the device reports no accel);
* the fused orientation, when reported, turned less than ``max_bias`` × duration.

Fewer than ``min_samples`` gyro samples also refuse the window.  No samples are
published during the window.  No rclpy.
"""
from __future__ import annotations

import math
from typing import Optional

from free_common.imu_types import ImuSample, Vec3, quat_from_axis_angle, quat_multiply, twist_angle
from free_common.units import DEG, STANDARD_GRAVITY

DEFAULT_MAX_BIAS = 5.0 * DEG     # rad/s: MPU-9250 initial ZRO tolerance ±5 °/s (product spec.)


def _rotation_angle(q0, q1) -> float:
    """Angle (rad) of the rotation between two unit quaternions."""
    d = abs(sum(a * b for a, b in zip(q0, q1)))
    return 2.0 * math.acos(min(1.0, d))


def _mean_std(rows):
    n = len(rows)
    means = [sum(r[k] for r in rows) / n for k in range(3)]
    stds = [math.sqrt(sum((r[k] - means[k]) ** 2 for r in rows) / n) for k in range(3)]
    return means, stds


class RestCalibrator:
    def __init__(self, duration: float, max_std: float = 0.02, drift_axis: Optional[Vec3] = None,
                 min_samples: int = 10, max_bias: float = DEFAULT_MAX_BIAS,
                 max_accel_std: float = 0.2, gravity_tol: float = 1.0,
                 initial_bias: Vec3 = (0.0, 0.0, 0.0)):
        self.duration = float(duration)
        self.max_std = float(max_std)
        self.drift_axis = drift_axis
        self.min_samples = int(min_samples)
        self.max_bias = float(max_bias)
        self.max_accel_std = float(max_accel_std)
        self.gravity_tol = float(gravity_tol)
        self.initial_bias: Vec3 = tuple(float(b) for b in initial_bias)  # type: ignore[assignment]
        self.bias: Vec3 = self.initial_bias
        self.rejections = 0
        self.accepted = 0
        self.reset()

    def reset(self) -> None:
        """Start a new window (start-up, or after a reconnect); the accepted bias is kept."""
        self.t0: Optional[float] = None
        self.done = self.duration <= 0.0
        self.ok = False
        self.reason = 'disabled' if self.done else 'collecting'
        self.drift_rate = 0.0
        self._g: list = []
        self._a: list = []
        self._q0 = None
        self._q1 = None
        self._tw: list = []
        self._last_tw = None
        self._unwrap = 0.0

    @property
    def active(self) -> bool:
        return not self.done

    def add(self, t: float, sample: ImuSample) -> bool:
        """Feed a sample during the window; returns True when the window just closed."""
        if self.done:
            return False
        if self.t0 is None:
            self.t0 = t
        if sample.angular_velocity is not None:
            self._g.append(sample.angular_velocity)
        if sample.linear_acceleration is not None:
            self._a.append(sample.linear_acceleration)
        if sample.orientation is not None:
            if self._q0 is None:
                self._q0 = sample.orientation
            self._q1 = sample.orientation
        if self.drift_axis is not None and sample.orientation is not None:
            a = twist_angle(sample.orientation, self.drift_axis)
            if self._last_tw is not None:
                d = a - self._last_tw
                if d > math.pi:
                    self._unwrap -= 2 * math.pi
                elif d < -math.pi:
                    self._unwrap += 2 * math.pi
            self._last_tw = a
            self._tw.append((t - self.t0, a + self._unwrap))
        if t - self.t0 >= self.duration:
            self._finish()
            return True
        return False

    def _refuse(self, reason: str) -> None:
        self.rejections += 1
        self.reason = reason + ' — previous bias kept'
        self._g.clear()
        self._a.clear()
        self._tw.clear()

    def _finish(self) -> None:
        self.done = True
        n = len(self._g)
        span = self.duration
        if self.drift_axis is None and n < self.min_samples:
            self._refuse(f'only {n} gyro samples in {self.duration:g} s')
            return
        bias = self.bias
        if n >= self.min_samples:
            means, stds = _mean_std(self._g)
            if max(stds) > self.max_std:
                self._refuse(f'not at rest: gyro σ {max(stds):.4f} rad/s > {self.max_std:g}')
                return
            big = max(abs(m) for m in means)
            if big > self.max_bias:
                self._refuse(f'not at rest: steady gyro rate {big:.4f} rad/s ({big / DEG:.1f} °/s) > '
                             f'zero-rate-offset bound {self.max_bias:.4f} rad/s')
                return
            bias = tuple(means)
        if len(self._a) >= self.min_samples:
            ameans, astds = _mean_std(self._a)
            if max(astds) > self.max_accel_std:
                self._refuse(f'not at rest: accel σ {max(astds):.3f} m/s² > {self.max_accel_std:g}')
                return
            g = math.sqrt(sum(m * m for m in ameans))
            if abs(g - STANDARD_GRAVITY) > self.gravity_tol:
                self._refuse(f'not at rest: mean |accel| {g:.2f} m/s² is not g ± {self.gravity_tol:g}')
                return
        if self._q0 is not None and self.drift_axis is None:
            turned = _rotation_angle(self._q0, self._q1)
            if turned > self.max_bias * span + 1e-3:
                self._refuse(f'not at rest: orientation turned {turned / DEG:.1f}° in {span:g} s')
                return
        if self.drift_axis is not None:
            m = len(self._tw)
            if m < self.min_samples:
                self._refuse(f'only {m} orientation samples in {self.duration:g} s')
                return
            tm = sum(t for t, _ in self._tw) / m
            am = sum(a for _, a in self._tw) / m
            var = sum((t - tm) ** 2 for t, _ in self._tw)
            self.drift_rate = (sum((t - tm) * (a - am) for t, a in self._tw) / var) if var > 0 else 0.0
        self.bias = bias
        self.ok = True
        self.accepted += 1
        self.reason = 'ok'
        self._g.clear()
        self._a.clear()
        self._tw.clear()

    def apply(self, t: float, sample: ImuSample) -> ImuSample:
        """Subtract the accepted bias (and the drift) from a sample after the window."""
        if sample.angular_velocity is not None and any(self.bias):
            sample.angular_velocity = tuple(w - b for w, b in zip(sample.angular_velocity, self.bias))
        if self.ok and self.drift_axis is not None and sample.orientation is not None and self.drift_rate:
            corr = quat_from_axis_angle(self.drift_axis, -self.drift_rate * (t - self.t0))
            sample.orientation = quat_multiply(corr, sample.orientation)
        return sample

    def status(self) -> dict:
        d = {'rest_calibration': self.reason}
        if self.duration > 0:
            d['rest_calibration_rejections'] = self.rejections
        if self.ok or any(self.bias):
            d['gyro_bias_rad_s'] = ' '.join(f'{b:.5f}' for b in self.bias)
        if self.ok:
            if self.drift_axis is not None:
                d['orientation_drift_rad_s'] = f'{self.drift_rate:.5f}'
        return d
