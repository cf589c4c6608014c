"""Common adapter of the serial IMU driver nodes (thin: the protocols are pure Python).

A reader thread owns the serial port: open (with back-off) → ``session.on_connect`` (the
device's init handshake) → ``session.poll`` → samples, each stamped with the node clock
at the sample's own ``host_time`` (the device clock mapped onto the host clock, or the
time of the request that fetched it; reception time only when the session gives none)
and published as ``sensor_msgs/Imu`` on ``imu/data`` (REP 145:
``frame_id`` parameter; covariances from parameters; −1 in element 0 of a field the
device does not report).  Unplugged → the link logs once, nothing is published, the port
is reopened with exponential back-off and the session re-initialised; partial input from
before the outage is discarded.  ``/diagnostics`` carries rate, drops per reason,
reconnects, the rest-calibration result and the device's own status (1 Hz).

Parameters common to all IMU nodes: ``port``, ``baudrate``, ``frame_id``,
``orientation_covariance`` / ``angular_velocity_covariance`` /
``linear_acceleration_covariance`` (9 values each, row-major; all zeros = "unknown" per
sensor_msgs/Imu), ``reconnect_min``/``reconnect_max`` (s), ``data_timeout`` (s without a
sample before diagnostics warn), ``reopen_after`` (s without a sample before the port is
reopened; 0 = never), ``gyro_bias_duration`` (s at rest at start-up; 0 = off),
``gyro_bias_max_std`` (rad/s), ``gyro_bias_max`` (rad/s, datasheet zero-rate offset),
``rest_accel_max_std`` (m/s²), ``gyro_bias`` (rad/s, used until a window is accepted;
a refused window keeps the previous bias; a new window runs after every reconnect),
``relative_yaw_variance`` (rad², z-z orientation covariance when the device's heading
is relative, e.g. no magnetometer; diagnostics ``heading`` says which), ``drift_axis``
('' or x|y|z: also remove a constant orientation drift about that world axis), ``diagnostics_period`` (s).
"""
from __future__ import annotations

import math
import threading
import time

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import Imu

from free_common import contract
from free_common.diagnostics import ERROR, OK, WARN, DedupLogger, RateMeter, StatusPublisher
from free_common.imu_types import axis_vector
from free_common.params import ParamHelper
from free_drivers.gyro_bias import DEFAULT_MAX_BIAS, RestCalibrator
from free_drivers.serial_link import SerialLink

UNREPORTED = [-1.0] + [0.0] * 8
# Yaw variance of a relative heading: uniform over (-π, π] → π²/3.  REP 145 leaves "no
# absolute yaw" to the covariance; the diagnostics say it in words (``heading``).
RELATIVE_YAW_VARIANCE = math.pi ** 2 / 3.0


class SerialImuNode(Node):
    device = 'imu'
    default_port = '/dev/ttyUSB0'
    zero_rate_offset_max = DEFAULT_MAX_BIAS    # rad/s, per device (datasheet), see gyro_bias

    def __init__(self, node_name: str, **kwargs):
        super().__init__(node_name, **kwargs)
        self.params = P = ParamHelper(self)
        d = P.declare
        default_baud = self.declare_device_params(P)
        self.port = d('port', self.default_port, 'serial device (a stable udev symlink is best)', frozen=True)
        self.baudrate = d('baudrate', int(default_baud), 'baud rate', lo=300, hi=4_000_000, frozen=True)
        self.frame_id = d('frame_id', 'imu_link', 'frame_id of imu/data (REP 145)')
        self.cov = {}
        for key in ('orientation', 'angular_velocity', 'linear_acceleration'):
            v = list(d(f'{key}_covariance', [0.0] * 9,
                       f'{key} covariance, 9 values row-major (all 0: unknown); '
                       '-1 in element 0 is set automatically when the device does not report it'))
            if len(v) != 9:
                raise ValueError(f'{key}_covariance needs 9 values, got {len(v)}')
            self.cov[key] = [float(x) for x in v]
        rmin = d('reconnect_min', 0.2, 'first reconnect back-off, s', lo=0.01, hi=60.0, frozen=True)
        rmax = d('reconnect_max', 5.0, 'largest reconnect back-off, s', lo=0.01, hi=600.0, frozen=True)
        self.data_timeout = d('data_timeout', 1.0, 'no sample for this long → diagnostics WARN, s',
                              lo=0.05, hi=600.0)
        self.reopen_after = d('reopen_after', 5.0, 'no sample for this long while open → reopen the '
                              'port, s (0: never)', lo=0.0, hi=3600.0)
        bias_t = d('gyro_bias_duration', 0.0, 'rest time at start-up for the gyro-bias estimate, s '
                   '(0: off; nothing is published meanwhile)', lo=0.0, hi=120.0, frozen=True)
        bias_std = d('gyro_bias_max_std', 0.02, 'largest gyro σ accepted as "at rest", rad/s',
                     lo=1e-5, hi=1.0, frozen=True)
        bias_max = d('gyro_bias_max', float(self.zero_rate_offset_max),
                     'largest |bias| accepted, rad/s (datasheet zero-rate offset; larger = rotating)',
                     lo=1e-4, hi=1.0, frozen=True)
        acc_std = d('rest_accel_max_std', 0.2, 'largest accel σ accepted as "at rest", m/s²',
                    lo=1e-4, hi=10.0, frozen=True)
        bias0 = list(d('gyro_bias', [0.0, 0.0, 0.0], 'gyro bias subtracted until a rest window is '
                       'accepted (kept when one is refused), rad/s', frozen=True))
        if len(bias0) != 3:
            raise ValueError(f'gyro_bias needs 3 values, got {len(bias0)}')
        self.relative_yaw_variance = d('relative_yaw_variance', RELATIVE_YAW_VARIANCE,
                                       'orientation_covariance z-z element published when the '
                                       'device heading is relative (no magnetometer), rad²',
                                       lo=0.0, hi=1e6, frozen=True)
        drift = d('drift_axis', '', "also remove a constant orientation drift about this world axis "
                  "('' off, x, y, z)", choices=['', 'x', 'y', 'z'], frozen=True)
        diag_period = d('diagnostics_period', 1.0, 'diagnostics period, s', lo=0.1, hi=60.0, frozen=True)
        # live: frame_id, the covariances, data_timeout, reopen_after; the rest is frozen (read_only)
        self.add_on_set_parameters_callback(self._on_set_live)
        self.dlog = DedupLogger(self.get_logger())
        self.session = self.make_session(P)
        self.link = SerialLink(self.port, self.baudrate, backoff_min=rmin, backoff_max=max(rmin, rmax),
                               logger=self.dlog)
        self.calib = RestCalibrator(bias_t, bias_std, axis_vector(drift) if drift else None,
                                    max_bias=bias_max, max_accel_std=acc_std,
                                    initial_bias=tuple(float(b) for b in bias0))
        self.pub = self.create_publisher(Imu, contract.IMU, contract.BENCH_QOS)
        self.create_extra_publishers()
        self.status_pub = StatusPublisher(self, self.device)
        self.rate = RateMeter()
        self.init_failures = 0
        self.poll_errors = 0
        self.last_init_error = ''
        self._last_sample = None
        self._connected_at = None
        self._healthy = False
        self._stale_logged = False
        self._stop = threading.Event()
        self.create_timer(diag_period, self._publish_diagnostics)
        self._thread = threading.Thread(target=self._loop, name=f'{self.device}-reader', daemon=True)
        self._thread.start()
        self.get_logger().info(f'{self.device} driver on {self.port} @ {self.baudrate} baud → '
                               f'{self.resolve_topic_name(contract.IMU)} (frame {self.frame_id!r})'
                               + (f'; gyro bias from {bias_t:g} s at rest' if bias_t > 0 else ''))

    _COV_PARAMS = {f'{k}_covariance': k for k in ('orientation', 'angular_velocity', 'linear_acceleration')}

    def _on_set_live(self, params):
        """Apply the live parameters (the reader thread picks them up with its next sample)."""
        cov = {}
        for p in params:
            if p.name in self._COV_PARAMS:
                if len(p.value) != 9:
                    return SetParametersResult(successful=False,
                                               reason=f'{p.name} needs 9 values, got {len(p.value)}')
                cov[self._COV_PARAMS[p.name]] = [float(x) for x in p.value]
        for p in params:
            if p.name == 'frame_id':
                self.frame_id = str(p.value)
            elif p.name == 'data_timeout':
                self.data_timeout = float(p.value)
            elif p.name == 'reopen_after':
                self.reopen_after = float(p.value)
        self.cov = dict(self.cov, **cov)
        return SetParametersResult(successful=True)

    # ---- subclass hooks
    def declare_device_params(self, P) -> int:
        """Declare device parameters; return the default baud rate."""
        return 115200

    def make_session(self, P):
        raise NotImplementedError

    def create_extra_publishers(self):
        pass

    def publish_extras(self, sample, stamp_msg):
        pass

    # ---- reader thread
    def _loop(self):
        while not self._stop.is_set():
            try:
                self._step()
            except Exception as exc:  # noqa: BLE001 - a driver bug must not kill the node
                self.poll_errors += 1
                self.dlog.error(f'{self.device} driver error: {type(exc).__name__}: {exc}')
                self._stop.wait(0.05)
        self.link.close()

    def _step(self):
        if not self.link.connected:
            if not self.link.try_open():
                self._stop.wait(min(0.05, max(0.005, self.link.seconds_until_attempt())))
                return
            try:
                self.session.on_connect(self.link)
            except Exception as exc:  # noqa: BLE001 - device did not come up: back off, retry
                self.init_failures += 1
                self.last_init_error = f'{type(exc).__name__}: {exc}'
                if self.link.connected:
                    self.dlog.error(f'{self.device} on {self.port} did not initialise: {exc} '
                                    '(retrying with back-off)')
                    self.link.fail(str(exc), log=False)
                return
            self._connected_at = time.monotonic()
            if self.link.reconnects and self.calib.duration > 0:
                self.calib.reset()       # new rest window; a refused one keeps the old bias
            self._healthy = False
            self._stale_logged = False
        samples = self.session.poll(self.link)
        tm = time.monotonic()
        again = getattr(self.session, 'needs_reconnect', None)
        reason = again() if again is not None else ''
        if reason:
            self.dlog.warning(f'{self.device}: {reason}')
            self.link.fail(reason, log=False)
            return
        if not samples:
            self._check_stale(tm)
            return
        now_ns = self.get_clock().now().nanoseconds
        if not self._healthy:
            self._healthy = True
            self.link.mark_healthy()
        self._last_sample = tm
        self._stale_logged = False
        for s in samples:
            # the session's host time of the sample (device clock mapped to the host, or
            # the request time); reception time only when the session has none
            t_s = s.host_time if s.host_time is not None else tm
            stamp = Time(nanoseconds=now_ns - int(round((tm - t_s) * 1e9))).to_msg()
            if self.calib.active:
                if self.calib.add(t_s, s):
                    lvl = 'info' if self.calib.ok else 'warning'
                    getattr(self.get_logger(), lvl)(f'rest calibration: {self.calib.status()}')
                continue
            s = self.calib.apply(t_s, s)
            self.pub.publish(self._to_msg(s, stamp))
            self.publish_extras(s, stamp)
            self.rate.tick()

    def _check_stale(self, tm):
        if not self.link.connected:
            return
        ref = self._last_sample if (self._healthy and self._last_sample is not None) else self._connected_at
        since = tm - (ref if ref is not None else tm)
        if since > self.data_timeout and not self._stale_logged:
            self._stale_logged = True
            hint = getattr(self.session, 'silence_hint', None)
            hint = hint() if hint is not None else ''
            self.get_logger().warning(f'{self.device}: no valid sample for {since:.1f} s on {self.port}'
                                      + (f' ({hint})' if hint else ''))
        if self.reopen_after > 0 and since > self.reopen_after:
            self.link.fail(f'no valid sample for {since:.1f} s')

    def _to_msg(self, s, stamp) -> Imu:
        m = Imu()
        m.header.stamp = stamp
        m.header.frame_id = self.frame_id
        if s.orientation is not None:
            w, x, y, z = s.orientation
            m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z = \
                float(w), float(x), float(y), float(z)
            cov = self.cov['orientation']
            if getattr(self.session, 'relative_heading', False):
                cov = list(cov)
                cov[8] = max(cov[8], self.relative_yaw_variance)
            m.orientation_covariance = cov
        else:
            m.orientation_covariance = UNREPORTED
        if s.angular_velocity is not None:
            m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = \
                (float(c) for c in s.angular_velocity)
            m.angular_velocity_covariance = self.cov['angular_velocity']
        else:
            m.angular_velocity_covariance = UNREPORTED
        if s.linear_acceleration is not None:
            m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = \
                (float(c) for c in s.linear_acceleration)
            m.linear_acceleration_covariance = self.cov['linear_acceleration']
        else:
            m.linear_acceleration_covariance = UNREPORTED
        return m

    # ---- diagnostics
    def _publish_diagnostics(self):
        rate = self.rate.sample()
        drops = self.session.drops.as_dict()
        now = time.monotonic()
        vals = {'port': self.port, 'rate_hz': rate, 'published': self.rate.total,
                'drops_total': sum(drops.values())}
        vals.update({f'drops_{k}': v for k, v in drops.items()})
        vals.update(self.link.stats())
        vals.update({'init_failures': self.init_failures, 'last_init_error': self.last_init_error,
                     'driver_errors': self.poll_errors})
        vals.update(self.calib.status())
        heading = getattr(self.session, 'heading_reference', None)
        if heading:
            vals['heading'] = heading
        try:
            vals.update(self.session.status())
        except Exception as exc:  # noqa: BLE001
            vals['status_error'] = str(exc)
        if not self.link.connected:
            level, msg = ERROR, f'disconnected ({self.link.last_error or "not opened yet"})'
        elif self.calib.active:
            level, msg = WARN, 'rest calibration: keep the FREE still'
        elif self._last_sample is None or now - self._last_sample > self.data_timeout:
            level, msg = WARN, 'no data'
        elif self.calib.done and self.calib.duration > 0 and not self.calib.ok:
            level, msg = WARN, f'streaming; rest calibration rejected ({self.calib.reason})'
        else:
            level, msg = OK, f'streaming {rate:.0f} Hz'
        self.status_pub.publish(level, msg, vals, self.port)

    def stop(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.link.close()
