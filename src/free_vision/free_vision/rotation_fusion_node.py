"""Rotation fusion node: imu/data + camera/cap_pose → imu/fused (+ fusion/state) at the IMU rate.

Thin adapter around :class:`free_vision.fusion.RotationFusion`.  For every
``imu/data`` sample it publishes ``imu/fused``: the same message (same stamp, rate and
acceleration) with the orientation turned about the IMU z axis (the FREE axis) by the
estimated offset, so its twist angle is the drift-corrected rotation, and
``orientation_covariance[8]`` its variance.  A controller uses it unchanged by
remapping ``imu/data:=imu/fused``; in lockstep the simulator's wait for the command
stamped like the IMU sample is unaffected (one output per input, same stamp).
``fusion/state`` (JointState ['rotation', 'imu_offset']) carries φ, φ̇ and the offset b,
drift rate ḃ for recording.

Camera samples (``camera/cap_pose``: stamp, φ = twist of the orientation, var =
covariance[35]) correct the offset at their own stamps (latency compensated).  When
none was accepted for ``camera_timeout`` s of IMU time the node logs a warning, reports
diagnostics WARN "IMU only" and goes on publishing from the IMU alone; it logs again
when the camera is back.  Malformed messages are dropped and counted.
"""
from __future__ import annotations

import math

from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from free_common import contract
from free_common.counters import DropCounter
from free_common.diagnostics import OK, WARN, DedupLogger, RateMeter, StatusPublisher
from free_common.imu_types import quat_multiply, twist_angle
from free_common.node_main import run_node
from free_common.params import ParamHelper
from free_vision.fusion import FUSED, IMU_ONLY, WAITING, RotationFusion


def _stamp(h) -> float:
    return h.stamp.sec + h.stamp.nanosec * 1e-9


class RotationFusionNode(Node):
    def __init__(self, **kwargs):
        super().__init__('rotation_fusion', **kwargs)
        P = ParamHelper(self)
        d = P.declare
        timeout = d('camera_timeout', 0.5, 'no accepted camera sample for this long (IMU stamps) → '
                    'IMU only, s', lo=0.01, hi=60.0, read_only=True)
        history = d('history', 2.0, 'IMU history kept for latency compensation, s', lo=0.1, hi=60.0,
                    read_only=True)
        q_b = d('offset_noise', 1e-3, 'random walk of the IMU offset, rad/√s', lo=0.0, hi=1.0, read_only=True)
        q_r = d('drift_rate_noise', 1e-4, 'random walk of the drift rate, rad/s/√s', lo=0.0, hi=1.0,
                read_only=True)
        gate = d('gate', 6.0, 'camera innovations beyond this many σ are outliers', lo=1.0, hi=1000.0,
                 read_only=True)
        diag_period = d('diagnostics_period', 1.0, 'diagnostics period, s', lo=0.05, hi=60.0, read_only=True)
        self.fusion = RotationFusion(camera_timeout=timeout, history=history, offset_noise=q_b,
                                     drift_rate_noise=q_r, gate=gate)
        self.dlog = DedupLogger(self.get_logger(), period=5.0)
        self.drops = DropCounter()
        self.rate = RateMeter()
        self.cam_rate = RateMeter()
        self.mode = WAITING
        self.last = None
        self.pub = self.create_publisher(Imu, contract.IMU_FUSED, contract.BENCH_QOS)
        self.pub_state = self.create_publisher(JointState, contract.FUSION_STATE, contract.BENCH_QOS)
        self.status_pub = StatusPublisher(self, 'rotation fusion')
        self.sub_imu = self.create_subscription(Imu, contract.IMU, self._on_imu, contract.BENCH_QOS)
        self.sub_cam = self.create_subscription(PoseWithCovarianceStamped, contract.CAMERA_CAP_POSE,
                                                self._on_camera, contract.BENCH_QOS)
        self.create_timer(diag_period, self._diagnostics)
        self.get_logger().info(f'rotation fusion: {self.resolve_topic_name(contract.IMU)} + '
                               f'{self.resolve_topic_name(contract.CAMERA_CAP_POSE)} → '
                               f'{self.resolve_topic_name(contract.IMU_FUSED)} (camera timeout {timeout:g} s)')

    def _on_camera(self, msg: PoseWithCovarianceStamped):
        o = msg.pose.pose.orientation
        try:
            phi = twist_angle((o.w, o.x, o.y, o.z))
            var = float(msg.pose.covariance[35])
        except (ValueError, IndexError) as exc:
            self.drops.add('bad_camera')
            self.dlog.warning(f'rotation fusion: camera sample dropped: {exc}')
            return
        self.cam_rate.tick()
        why = self.fusion.add_camera(_stamp(msg.header), phi, var)
        if why not in ('', 'pending'):
            self.dlog.warning(f'rotation fusion: camera sample rejected ({why})')

    def _on_imu(self, msg: Imu):
        o = msg.orientation
        q = (o.w, o.x, o.y, o.z)
        n = math.sqrt(sum(c * c for c in q))
        if not math.isfinite(n) or n < 0.5 or msg.orientation_covariance[0] == -1.0:
            self.drops.add('bad_imu')
            self.dlog.warning('rotation fusion: imu/data without a valid orientation dropped')
            return
        q = tuple(c / n for c in q)
        omega = msg.angular_velocity.z if msg.angular_velocity_covariance[0] != -1.0 else math.nan
        f = self.fusion.add_imu(_stamp(msg.header), twist_angle(q), omega)
        self._mode_change(f)
        self.last = f
        b = f.offset
        corr = (math.cos(-b / 2), 0.0, 0.0, math.sin(-b / 2))
        w, x, y, z = quat_multiply(corr, q)
        msg.orientation.w, msg.orientation.x, msg.orientation.y, msg.orientation.z = w, x, y, z
        cov = list(msg.orientation_covariance)
        cov[8] = max(f.variance, 1e-12)
        msg.orientation_covariance = cov
        self.pub.publish(msg)
        js = JointState()
        js.header = msg.header
        js.name = [contract.JOINT_ROTATION, contract.JOINT_IMU_OFFSET]
        js.position = [f.rotation, f.offset]
        js.velocity = [f.velocity, f.drift_rate]
        self.pub_state.publish(js)
        self.rate.tick()

    def _mode_change(self, f):
        if f.mode == self.mode:
            return
        st = self.fusion.status()
        if f.mode == IMU_ONLY:
            self.get_logger().warning(
                f'rotation fusion: no camera sample for > {self.fusion.camera_timeout:g} s: rotation from the '
                f'IMU only (offset held at {st["offset_deg"]:.3f}°, drift {st["drift_rate_deg_per_min"]:.3f}°/min '
                'extrapolated)')
        elif f.mode == FUSED:
            self.get_logger().info('rotation fusion: camera samples again: drift corrected')
        self.mode = f.mode

    def _diagnostics(self):
        rate = self.rate.sample()
        # matched publishers: 'camera_publishers' 0 = no tracker matched (wiring, not drift)
        vals = {'rate_hz': rate, 'camera_rate_hz': self.cam_rate.sample(), 'published': self.rate.total,
                'imu_publishers': self.sub_imu.get_publisher_count(),
                'camera_publishers': self.sub_cam.get_publisher_count(),
                **self.fusion.status(), 'dropped': self.drops.total,
                **{f'dropped_{k}': v for k, v in self.drops.as_dict().items()}}
        if self.last is not None:
            vals['rotation_deg'] = math.degrees(self.last.rotation)
            vals['sigma_deg'] = math.degrees(math.sqrt(max(self.last.variance, 0.0)))
        if self.mode == FUSED:
            level, msg = OK, 'fused (camera corrects the IMU drift)'
        elif self.mode == IMU_ONLY:
            level, msg = WARN, 'IMU only: camera silent, drift uncorrected'
        else:
            level, msg = WARN, 'waiting for the camera (zeroed IMU)'
        if rate == 0.0:
            level, msg = WARN, 'no imu/data'
        self.status_pub.publish(level, msg, vals)


def main(args=None):
    return run_node(lambda: RotationFusionNode(), 'rotation_fusion', args)


if __name__ == '__main__':
    raise SystemExit(main())
