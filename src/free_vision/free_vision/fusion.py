"""IMU + camera rotation fusion: the IMU's rate and latency, the camera's absence of drift.

Plain Python.  The IMU reports the end cap's twist angle φ_imu(t) at its rate (100-1000
Hz) with a slowly drifting offset (gyro-bias integration: the thesis's IMUs drifted); the
camera reports φ_cam(t_c) at 30-60 Hz, tens of ms late, but drift-free.  Model::

    φ_imu(t) = φ(t) + b(t),    b(t) = b0 + ḃ·t + random walk

A two-state Kalman filter estimates x = [b, ḃ] (a small documented filter instead of a
library: the state is 2-D, time steps are irregular and come from stamps, and the
measurement needs the IMU history; filterpy/ahrs would add a dependency without removing
any of that code).  Each camera sample, stamped at exposure time t_c, is compared with
the IMU angle *interpolated at t_c* from a short history (latency compensation by stamps:
a frame that arrives 50 ms late still corrects the offset at the right instant):
z = φ_imu(t_c) − φ_cam(t_c), H = [1, 0], R = σ_cam².  A frame newer than the newest IMU
sample waits until the IMU passes it.  Innovations beyond ``gate`` σ are rejected as
outliers (counted); after ``max_rejects`` in a row the filter re-initialises on the
camera (a real step of the offset, e.g. the IMU re-zeroed itself).

Output at every IMU sample: φ = φ_imu(t) − (b + ḃ (t − t_b)), φ̇ = ω_imu − ḃ, with the
variance of that estimate.  Modes (:attr:`RotationFusion.mode`):

* ``waiting``  no camera sample yet: the offset is the IMU's first angle (the FREE is at
  rest at start, as when the controller zeroes), so the output is the zeroed IMU;
* ``fused``    a camera sample was accepted within ``camera_timeout`` (IMU stamps);
* ``imu_only`` the camera went quiet for longer: the output goes on from the IMU with the
  last offset, still extrapolated with the last drift-rate estimate, and its variance grows.

All times are stamps in seconds (sim time or wall time alike); angles in rad.
"""
from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from free_common.counters import DropCounter

WAITING, FUSED, IMU_ONLY = 'waiting', 'fused', 'imu_only'


@dataclass
class FusedSample:
    stamp: float
    rotation: float        # rad
    velocity: float        # rad/s (nan if the IMU reports no rate)
    variance: float        # rad²
    offset: float          # current offset estimate b, rad
    drift_rate: float      # ḃ, rad/s
    mode: str


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class RotationFusion:
    def __init__(self, camera_timeout: float = 0.5, history: float = 2.0,
                 offset_noise: float = 1e-3, drift_rate_noise: float = 1e-4,
                 initial_drift_rate_sigma: float = math.radians(5.0) / 60.0,
                 gate: float = 6.0, max_rejects: int = 15, imu_variance: float = 0.0):
        if camera_timeout <= 0 or history <= 0:
            raise ValueError('camera_timeout and history must be > 0')
        self.camera_timeout = float(camera_timeout)
        self.history = float(history)
        self.q_b = float(offset_noise) ** 2          # rad²/s
        self.q_r = float(drift_rate_noise) ** 2      # (rad/s)²/s
        self.r0 = float(initial_drift_rate_sigma) ** 2
        self.gate = float(gate)
        self.max_rejects = int(max_rejects)
        self.imu_variance = float(imu_variance)
        self._t: deque = deque()        # IMU stamps
        self._phi: deque = deque()      # unwrapped IMU angles
        self._last_raw = None
        self._turns = 0.0
        self.x = np.zeros(2)
        self.P = np.diag([1.0, self.r0])
        self.t_b = None                 # stamp of the filter state
        self.last_camera = None         # stamp of the last accepted camera sample
        self.initialised = False        # offset from a camera sample
        self.mode = WAITING
        self.counts = DropCounter()     # rejected camera samples by reason
        self.accepted = 0
        self.rejects_in_row = 0
        self.reinitialisations = 0
        self._pending: list = []

    # ------------------------------------------------------------ IMU
    def _unwrap(self, phi: float) -> float:
        if self._last_raw is not None:
            d = phi - self._last_raw
            if d > math.pi:
                self._turns -= 2 * math.pi
            elif d < -math.pi:
                self._turns += 2 * math.pi
        self._last_raw = phi
        return phi + self._turns

    def imu_angle_at(self, t: float):
        """IMU angle (unwrapped) interpolated at stamp t, or None outside the history."""
        if not self._t or t < self._t[0] or t > self._t[-1]:
            return None
        i = bisect.bisect_left(self._t, t)
        if self._t[i] == t or i == 0:
            return self._phi[i]
        t0, t1 = self._t[i - 1], self._t[i]
        a = (t - t0) / (t1 - t0)
        return self._phi[i - 1] + a * (self._phi[i] - self._phi[i - 1])

    def add_imu(self, t: float, phi_imu: float, omega: float = math.nan) -> FusedSample:
        """One IMU sample (stamp s, twist angle rad, rate rad/s) → the fused rotation at t."""
        phi = self._unwrap(float(phi_imu))
        if self._t and t <= self._t[-1]:
            self.counts.add('imu_out_of_order')
        else:
            self._t.append(t)
            self._phi.append(phi)
            while self._t and self._t[0] < t - self.history:
                self._t.popleft()
                self._phi.popleft()
        if self.t_b is None:                 # waiting: zeroed IMU
            self.x[:] = (phi, 0.0)
            self.t_b = t
        if self._pending:
            ready = [p for p in self._pending if p[0] <= t]
            self._pending = [p for p in self._pending if p[0] > t]
            for tc, pc, vc in ready:
                self._update(tc, pc, vc)
        self._update_mode(t)
        dt = t - self.t_b
        b = self.x[0] + self.x[1] * dt
        var = (self.P[0, 0] + 2 * dt * self.P[0, 1] + dt * dt * self.P[1, 1]
               + self.q_b * abs(dt) + self.imu_variance)
        vel = omega - self.x[1] if math.isfinite(omega) else math.nan
        return FusedSample(t, _wrap(phi - b), vel, var, float(b), float(self.x[1]), self.mode)

    def _update_mode(self, t):
        if self.last_camera is None:
            self.mode = WAITING
        elif t - self.last_camera > self.camera_timeout:
            self.mode = IMU_ONLY
        else:
            self.mode = FUSED

    # ------------------------------------------------------------ camera
    def add_camera(self, t: float, phi_cam: float, variance: float) -> str:
        """One camera sample (exposure stamp, rotation, variance).  Returns '' if used
        now, 'pending' if it waits for the IMU to reach t, else the rejection reason."""
        if not (math.isfinite(phi_cam) and math.isfinite(variance) and variance > 0):
            self.counts.add('invalid')
            return 'invalid'
        if not self._t:
            self.counts.add('no_imu')
            return 'no_imu'
        if t > self._t[-1]:
            if len(self._pending) > 100:
                self._pending.pop(0)
                self.counts.add('pending_overflow')
            self._pending.append((t, phi_cam, variance))
            return 'pending'
        return self._update(t, phi_cam, variance)

    def _update(self, t, phi_cam, var) -> str:
        imu = self.imu_angle_at(t)
        if imu is None:
            self.counts.add('older_than_imu_history')
            return 'older_than_imu_history'
        z0 = imu - phi_cam
        if not self.initialised:
            self._init(t, z0, var)
            return ''
        dt = max(0.0, t - self.t_b)      # an older frame than the state: update in place
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = self.q_r * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]]) + np.diag([self.q_b * dt, 0.0])
        x = F @ self.x
        P = F @ self.P @ F.T + Q
        # the offset is an angle: bring z next to the prediction
        z = x[0] + _wrap(z0 - x[0])
        S = P[0, 0] + var
        y = z - x[0]
        if abs(y) > self.gate * math.sqrt(S):
            self.rejects_in_row += 1
            self.counts.add('outlier')
            if self.rejects_in_row >= self.max_rejects:
                self.reinitialisations += 1
                self._init(t, z0, var)
                return ''
            return 'outlier'
        K = P[:, 0] / S
        self.x = x + K * y
        self.P = P - np.outer(K, P[0, :])
        self.t_b = max(self.t_b, t)
        self.rejects_in_row = 0
        self.last_camera = t if self.last_camera is None else max(self.last_camera, t)
        self.accepted += 1
        return ''

    def _init(self, t, z, var):
        self.x = np.array([z, 0.0])
        self.P = np.diag([var, self.r0])
        self.t_b = t
        self.initialised = True
        self.rejects_in_row = 0
        self.last_camera = t
        self.accepted += 1

    def status(self) -> dict:
        return {'mode': self.mode, 'camera_accepted': self.accepted, 'camera_rejected': self.counts.total,
                **{f'camera_rejected_{k}': v for k, v in self.counts.as_dict().items()},
                'offset_deg': math.degrees(self.x[0]) if self.initialised else 0.0,
                'drift_rate_deg_per_min': math.degrees(self.x[1]) * 60.0,
                'offset_sigma_deg': math.degrees(math.sqrt(max(self.P[0, 0], 0.0))),
                'reinitialisations': self.reinitialisations,
                'last_camera_stamp': self.last_camera if self.last_camera is not None else -1.0}
