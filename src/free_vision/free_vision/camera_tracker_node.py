"""Camera tracker node: camera/image_raw → camera/rotation, camera/extension, camera/cap_pose.

Thin adapter around :class:`free_vision.tracker.CapTracker` (calibration loaded
from the YAML at start; a missing or bad file is a configuration error, exit code 2).
Every output carries the image's stamp.  Per frame where the cap is found:

* ``camera/rotation``  JointState ['rotation'], position φ (rad) vs the calibrated zero;
* ``camera/extension`` JointState ['extension'], position s (m) vs rest;
* ``camera/cap_pose``  PoseWithCovarianceStamped (position.z = s, orientation = φ about z,
  covariance[14] = var s, covariance[35] = var φ; x/y/roll/pitch unobserved: variance 1e6).

A frame where it is not found (ring not found, line not found, occluded, line mass off),
or whose confidence is below ``min_confidence``, publishes nothing: it is counted by
reason (diagnostics) and logged at a bounded rate.  A malformed Image (unsupported
encoding, data shorter than height·step, wrong size for the calibration) is dropped and
counted the same way.
"""
from __future__ import annotations

import math
import os
import time

import cv2
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState

from free_common import contract
from free_common.counters import DropCounter
from free_common.diagnostics import OK, WARN, DedupLogger, RateMeter, StatusPublisher
from free_common.image_msg import ImageFormatError, image_to_numpy, to_gray
from free_common.node_main import run_node
from free_common.params import ParamHelper
from free_common.qos import latest_qos
from free_vision.calibration import CalibrationError, load_calibration
from free_vision.tracker import CapTracker

UNOBSERVED = 1e6


class CameraTrackerNode(Node):
    def __init__(self, **kwargs):
        super().__init__('camera_tracker', **kwargs)
        cv2.setNumThreads(1)
        P = ParamHelper(self)
        d = P.declare
        path = d('calibration', '', 'calibration YAML (free_vision camera_calibrate)', read_only=True)
        self.min_conf = d('min_confidence', 0.0, 'frames with a lower confidence are not published',
                          lo=0.0, hi=1.0, read_only=True)
        self.frame_id = d('frame_id', 'free_base', 'frame_id of camera/cap_pose (the cap frame at rest)',
                          read_only=True)
        self.min_found = d('min_found_fraction', 0.5, 'diagnostics WARN when fewer frames of a period are '
                           'tracked', lo=0.0, hi=1.0, read_only=True)
        depth = d('queue_depth', 2, 'image queue: when the tracker falls behind it skips to the newest '
                  'frames (offline re-processing of a file: raise it so that no frame is skipped)',
                  lo=1, hi=1000, read_only=True)
        diag_period = d('diagnostics_period', 1.0, 'diagnostics period, s', lo=0.05, hi=60.0, read_only=True)
        wait = d('calibration_wait', 0.0, 'wait up to this long for the calibration file to appear at start '
                 '(SIL: the simulated camera writes it when it starts), s', lo=0.0, hi=600.0, read_only=True)
        if not path:
            raise ValueError("parameter 'calibration' (YAML path) is required")
        deadline = time.monotonic() + wait
        while wait > 0 and not os.path.exists(path) and time.monotonic() < deadline:
            time.sleep(0.05)
        try:
            self.cal = load_calibration(path)
        except CalibrationError as exc:
            raise ValueError(str(exc)) from None
        self.tracker = CapTracker(self.cal)
        self.dlog = DedupLogger(self.get_logger(), period=5.0)
        self.drops = DropCounter()
        self.rate = RateMeter()
        self.frames_period = 0
        self.found_period = 0
        self.last_result = None
        self.pub_rot = self.create_publisher(JointState, contract.CAMERA_ROTATION, contract.BENCH_QOS)
        self.pub_ext = self.create_publisher(JointState, contract.CAMERA_EXTENSION, contract.BENCH_QOS)
        self.pub_pose = self.create_publisher(PoseWithCovarianceStamped, contract.CAMERA_CAP_POSE, contract.BENCH_QOS)
        self.status_pub = StatusPublisher(self, 'camera tracker')
        self.create_subscription(Image, contract.CAMERA_IMAGE, self._on_image, latest_qos(depth))
        self.create_timer(diag_period, self._diagnostics)
        self.get_logger().info(
            f'camera tracker: {path} (tilt {math.degrees(self.cal.tilt):.2f}°, '
            f'{self.cal.meters_per_pixel * 1e3:.3f} mm/px at the cap) → '
            f'{self.resolve_topic_name(contract.CAMERA_ROTATION)}, {self.resolve_topic_name(contract.CAMERA_CAP_POSE)}')

    def _on_image(self, msg: Image):
        self.frames_period += 1
        try:
            gray = to_gray(image_to_numpy(msg), msg.encoding)
            res = self.tracker.track(gray)
        except (ImageFormatError, ValueError) as exc:
            self.drops.add('bad_image')
            self.dlog.warning(f'camera tracker: frame dropped: {exc}')
            return
        self.last_result = res
        if not res.found:
            self.dlog.warning(f'camera tracker: cap not found ({res.reason}); frame skipped')
            return
        if res.confidence < self.min_conf:
            self.drops.add('low_confidence')
            return
        self.found_period += 1
        self.rate.tick()
        stamp = msg.header.stamp
        js = JointState()
        js.header.stamp = stamp
        js.name = [contract.JOINT_ROTATION]
        js.position = [res.rotation]
        self.pub_rot.publish(js)
        je = JointState()
        je.header.stamp = stamp
        je.name = [contract.JOINT_EXTENSION]
        je.position = [res.extension]
        self.pub_ext.publish(je)
        p = PoseWithCovarianceStamped()
        p.header.stamp = stamp
        p.header.frame_id = self.frame_id
        p.pose.pose.position.z = res.extension
        p.pose.pose.orientation.w = math.cos(res.rotation / 2)
        p.pose.pose.orientation.z = math.sin(res.rotation / 2)
        cov = [0.0] * 36
        cov[0] = cov[7] = cov[21] = cov[28] = UNOBSERVED
        cov[14] = res.var_extension
        cov[35] = res.var_rotation
        p.pose.covariance = cov
        self.pub_pose.publish(p)

    def _diagnostics(self):
        rate = self.rate.sample()
        frames, found = self.frames_period, self.found_period
        self.frames_period = self.found_period = 0
        vals = {'rate_hz': rate, 'published': self.rate.total, **self.tracker.stats(),
                'dropped': self.drops.total, **{f'dropped_{k}': v for k, v in self.drops.as_dict().items()}}
        r = self.last_result
        if r is not None and r.found:
            vals.update({'rotation_deg': math.degrees(r.rotation), 'extension_mm': r.extension * 1e3,
                         'sigma_rotation_deg': math.degrees(math.sqrt(r.var_rotation)),
                         'sigma_extension_mm': math.sqrt(r.var_extension) * 1e3, 'confidence': r.confidence,
                         'processing_ms': r.seconds * 1e3})
        if frames == 0:
            level, msg = WARN, 'no images'
        elif found < self.min_found * frames:
            level, msg = WARN, f'cap found in {found} of {frames} frames'
        else:
            level, msg = OK, f'tracking {rate:.1f} Hz'
        self.status_pub.publish(level, msg, vals)


def main(args=None):
    return run_node(lambda: CameraTrackerNode(), 'camera_tracker', args)


if __name__ == '__main__':
    raise SystemExit(main())
