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

The window is rejected (nothing subtracted, reason reported) if any gyro axis moves
more than ``max_std`` rad/s (1 σ) — the FREE was not at rest — or fewer than
``min_samples`` arrived.  No samples are published during the window.  No rclpy.
"""
from __future__ import annotations

import math
from typing import Optional

from .imu_types import ImuSample, Vec3, quat_from_axis_angle, quat_multiply, twist_angle


class RestCalibrator:
    def __init__(self, duration: float, max_std: float = 0.02, drift_axis: Optional[Vec3] = None,
                 min_samples: int = 10):
        self.duration = float(duration)
        self.max_std = float(max_std)
        self.drift_axis = drift_axis
        self.min_samples = int(min_samples)
        self.reset()

    def reset(self) -> None:
        self.t0: Optional[float] = None
        self.done = self.duration <= 0.0
        self.ok = False
        self.reason = 'disabled' if self.done else 'collecting'
        self.bias: Vec3 = (0.0, 0.0, 0.0)
        self.drift_rate = 0.0
        self._g: list = []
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

    def _finish(self) -> None:
        self.done = True
        n = len(self._g)
        if self.drift_axis is None and n < self.min_samples:
            self.reason = f'only {n} gyro samples in {self.duration:g} s'
            return
        if n >= self.min_samples:
            means = [sum(g[k] for g in self._g) / n for k in range(3)]
            stds = [math.sqrt(sum((g[k] - means[k]) ** 2 for g in self._g) / n) for k in range(3)]
            if max(stds) > self.max_std:
                self.reason = (f'not at rest: gyro σ {max(stds):.4f} rad/s > {self.max_std:g} — '
                               'nothing subtracted')
                return
            self.bias = tuple(means)
        if self.drift_axis is not None:
            m = len(self._tw)
            if m < self.min_samples:
                self.reason = f'only {m} orientation samples in {self.duration:g} s'
                self.bias = (0.0, 0.0, 0.0)
                return
            tm = sum(t for t, _ in self._tw) / m
            am = sum(a for _, a in self._tw) / m
            var = sum((t - tm) ** 2 for t, _ in self._tw)
            self.drift_rate = (sum((t - tm) * (a - am) for t, a in self._tw) / var) if var > 0 else 0.0
        self.ok = True
        self.reason = 'ok'
        self._g.clear()
        self._tw.clear()

    def apply(self, t: float, sample: ImuSample) -> ImuSample:
        """Subtract the bias (and the drift) from a sample after the window."""
        if not self.ok:
            return sample
        if sample.angular_velocity is not None:
            sample.angular_velocity = tuple(w - b for w, b in zip(sample.angular_velocity, self.bias))
        if self.drift_axis is not None and sample.orientation is not None and self.drift_rate:
            corr = quat_from_axis_angle(self.drift_axis, -self.drift_rate * (t - self.t0))
            sample.orientation = quat_multiply(corr, sample.orientation)
        return sample

    def status(self) -> dict:
        d = {'rest_calibration': self.reason}
        if self.ok:
            d['gyro_bias_rad_s'] = ' '.join(f'{b:.5f}' for b in self.bias)
            if self.drift_axis is not None:
                d['orientation_drift_rad_s'] = f'{self.drift_rate:.5f}'
        return d
