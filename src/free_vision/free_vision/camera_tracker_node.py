"""Camera tracker node: camera/image_raw → camera/rotation, camera/extension, camera/cap_pose.

Thin adapter around one tracker, chosen by the read-only parameter ``mode`` (an unknown
mode is a configuration error, exit code 2, naming the modes):

* ``cap`` (default): :class:`free_vision.tracker.CapTracker`, the printed cap face, with
  the calibration YAML (``calibration``; a missing or bad file is a configuration error);
* ``line`` / ``side`` / ``aruco``: the video-tracking modes of
  :mod:`free_vision.track_modes` (a line across a plain cap from below; a side view of a
  marker dot against two reference marks; an ArUco marker).  They calibrate on the first
  ``rest_frames`` frames (the FREE at rest; nothing is published meanwhile, diagnostics
  say "calibrating"; a failed calibration is logged and retried on the next frames), or
  load ``video_calibration`` (a YAML from ``./free track --save-calibration``).  What a
  mode does not measure (side: rotation; line without ``cap_distance``, aruco without
  ``focal_px``: extension) is not published.

Every output carries the image's stamp.  Per frame where the cap is found:

* ``camera/rotation``  JointState ['rotation'], position φ (rad) vs the calibrated zero;
* ``camera/extension`` JointState ['extension'], position s (m) vs rest;
* ``camera/cap_pose``  PoseWithCovarianceStamped (position.z = s, orientation = φ about z,
  covariance[14] = var s, covariance[35] = var φ; x/y/roll/pitch unobserved: variance 1e6;
  only when φ is measured; s unmeasured: z = 0 with variance 1e6);
* ``camera/quality``   JointState ['quality', 'valid'] for every frame: the tracker's quality
  value 0..1 (mode cap: its confidence) and 1/0 for a valid / flagged frame.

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
from free_vision.track_modes import (
    MODES,
    Measurement,
    TrackError,
    load_video_calibration,
    measure_frame,
)
from free_vision.tracker import CapTracker
from free_vision.trackers import make_tracker

UNOBSERVED = 1e6
NODE_MODES = ('cap',) + MODES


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
        mode = d('mode', 'cap', 'what the camera sees: cap (the printed cap face, calibration YAML), line (a '
                 'line across a plain cap, from below), side (marker dot and two reference marks, side view), '
                 'aruco (an ArUco marker on the cap)', read_only=True)
        if mode not in NODE_MODES:
            raise ValueError(f"parameter 'mode' must be one of {', '.join(NODE_MODES)}, got {mode!r}")
        self.mode = mode
        self.rest_frames = d('rest_frames', 10, 'video modes: frames at rest at start that calibrate the tracker',
                             lo=1, hi=1000, read_only=True)
        vcal = d('video_calibration', '', 'video modes: calibration YAML from ./free track --save-calibration '
                 '(instead of the rest frames)', read_only=True)
        flip = d('flip', False, 'line/aruco: negate the rotation (camera above the cap)', read_only=True)
        cap_distance = d('cap_distance', 0.0, 'line: camera to cap face, m (0: extension not measured)',
                         lo=0.0, hi=10.0, read_only=True)
        ref_distance = d('ref_distance', 0.0, 'side: distance between the reference marks, m', lo=0.0, hi=10.0,
                         read_only=True)
        s_up = d('s_up', False, 'side: +s points up the image (default down)', read_only=True)
        marker_size = d('marker_size', 0.02, 'aruco: marker side, m', lo=1e-4, hi=10.0, read_only=True)
        dictionary = d('dictionary', 'DICT_4X4_50', 'aruco: cv2.aruco dictionary', read_only=True)
        marker_id = d('marker_id', -1, 'aruco: marker id (-1: the one seen at rest)', lo=-1, hi=100000,
                      read_only=True)
        focal_px = d('focal_px', 0.0, 'aruco: focal length, px (0: extension not measured)', lo=0.0, hi=1e6,
                     read_only=True)
        opts = {'line': {'flip': flip, 'cap_distance': cap_distance or None},
                'side': {'ref_distance': ref_distance or None, 's_up': s_up},
                'aruco': {'marker_size': marker_size, 'dictionary': dictionary,
                          'marker_id': None if marker_id < 0 else marker_id, 'focal_px': focal_px or None,
                          'flip': flip}}
        self.tracker = None
        self.video = None
        self.rest = []
        self.calibrated = False
        self.calibration_error = ''
        if mode == 'cap':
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
            self.calibrated = True
        else:
            if mode == 'side' and not ref_distance and not vcal:
                raise ValueError("mode side needs 'ref_distance' (m, between the reference marks) "
                                 "or 'video_calibration'")
            try:
                self.video = make_tracker(mode, **opts[mode])
                if vcal:
                    c = load_video_calibration(vcal)
                    if c['mode'] != mode:
                        raise TrackError(f'{vcal} is a calibration for mode {c["mode"]}, not {mode}')
                    self.video.load_calibration(c)
                    self.calibrated = True
            except TrackError as exc:
                raise ValueError(str(exc)) from None
            self.video_counts = DropCounter()
            self.video_frames = 0
            self.video_valid = 0
        self.dlog = DedupLogger(self.get_logger(), period=5.0)
        self.drops = DropCounter()
        self.rate = RateMeter()
        self.frames_period = 0
        self.found_period = 0
        self.last_result = None
        self.pub_rot = self.create_publisher(JointState, contract.CAMERA_ROTATION, contract.BENCH_QOS)
        self.pub_ext = self.create_publisher(JointState, contract.CAMERA_EXTENSION, contract.BENCH_QOS)
        self.pub_pose = self.create_publisher(PoseWithCovarianceStamped, contract.CAMERA_CAP_POSE, contract.BENCH_QOS)
        # every mode says how good each frame was (cap mode: the tracker's confidence), so the
        # camera chain's topics are the same whatever the mode (the recorder records them all)
        self.pub_quality = self.create_publisher(JointState, contract.CAMERA_QUALITY, contract.BENCH_QOS)
        self.status_pub = StatusPublisher(self, 'camera tracker')
        self.create_subscription(Image, contract.CAMERA_IMAGE, self._on_image, latest_qos(depth))
        self.create_timer(diag_period, self._diagnostics)
        where = (f'{self.resolve_topic_name(contract.CAMERA_ROTATION)}, '
                 f'{self.resolve_topic_name(contract.CAMERA_CAP_POSE)}')
        if mode == 'cap':
            self.get_logger().info(
                f'camera tracker: {path} (tilt {math.degrees(self.cal.tilt):.2f}°, '
                f'{self.cal.meters_per_pixel * 1e3:.3f} mm/px at the cap) → {where}')
        else:
            how = f'calibration {vcal}' if vcal else f'calibrating on the first {self.rest_frames} frames (at rest)'
            if path:
                self.get_logger().warning(f"camera tracker: 'calibration' {path} is for mode cap, not used in "
                                          f"mode {mode} (it calibrates on its rest frames or 'video_calibration')")
            self.get_logger().info(f'camera tracker: mode {mode}, {how} → {where}')

    def _on_image(self, msg: Image):
        self.frames_period += 1
        try:
            gray = to_gray(image_to_numpy(msg), msg.encoding)
            if self.video is not None:
                self._on_video_frame(gray, msg.header.stamp)
                return
            res = self.tracker.track(gray)
        except (ImageFormatError, ValueError) as exc:
            self.drops.add('bad_image')
            self.dlog.warning(f'camera tracker: frame dropped: {exc}')
            return
        self.last_result = res
        self._publish_quality(msg.header.stamp, res.confidence if res.found else 0.0,
                              res.found and res.confidence >= self.min_conf)
        if not res.found:
            self.dlog.warning(f'camera tracker: cap not found ({res.reason}); frame skipped')
            return
        if res.confidence < self.min_conf:
            self.drops.add('low_confidence')
            return
        self._publish(msg.header.stamp, res.rotation, res.extension, res.var_rotation, res.var_extension)

    def _on_video_frame(self, gray, stamp):
        if not self.calibrated:
            self.rest.append(gray)
            if len(self.rest) < self.rest_frames:
                return
            frames, self.rest = self.rest, []
            try:
                self.video.calibrate(frames)
            except TrackError as exc:
                self.calibration_error = str(exc)
                self.dlog.error(f'camera tracker: calibration failed: {exc}; trying the next {len(frames)} frames')
                return
            self.calibrated = True
            self.calibration_error = ''
            self.get_logger().info(f'camera tracker: mode {self.mode} calibrated on {len(frames)} frames at rest')
            return
        m: Measurement = measure_frame(self.video, gray)
        self.video_frames += 1
        self.last_result = m
        self._publish_quality(stamp, m.quality, m.valid)
        if not m.valid:
            self.video_counts.add(m.reason)
            self.dlog.warning(f'camera tracker: frame flagged ({m.reason}, quality {m.quality:.2f}); not published')
            return
        self.video_valid += 1
        self._publish(stamp, m.rotation, m.extension, m.var_rotation, m.var_extension)

    def _publish_quality(self, stamp, quality: float, valid: bool):
        q = JointState()
        q.header.stamp = stamp
        q.name = ['quality', 'valid']
        q.position = [float(quality), 1.0 if valid else 0.0]
        self.pub_quality.publish(q)

    def _publish(self, stamp, rotation, extension, var_rotation, var_extension):
        self.found_period += 1
        self.rate.tick()
        has_rot, has_ext = math.isfinite(rotation), math.isfinite(extension)
        if has_rot:
            js = JointState()
            js.header.stamp = stamp
            js.name = [contract.JOINT_ROTATION]
            js.position = [rotation]
            self.pub_rot.publish(js)
        if has_ext:
            je = JointState()
            je.header.stamp = stamp
            je.name = [contract.JOINT_EXTENSION]
            je.position = [extension]
            self.pub_ext.publish(je)
        if not has_rot:
            return
        p = PoseWithCovarianceStamped()
        p.header.stamp = stamp
        p.header.frame_id = self.frame_id
        p.pose.pose.position.z = extension if has_ext else 0.0
        p.pose.pose.orientation.w = math.cos(rotation / 2)
        p.pose.pose.orientation.z = math.sin(rotation / 2)
        cov = [0.0] * 36
        cov[0] = cov[7] = cov[21] = cov[28] = UNOBSERVED
        cov[14] = var_extension if has_ext and math.isfinite(var_extension) else UNOBSERVED
        cov[35] = var_rotation if math.isfinite(var_rotation) else math.radians(0.1) ** 2
        p.pose.covariance = cov
        self.pub_pose.publish(p)

    def _diagnostics(self):
        rate = self.rate.sample()
        frames, found = self.frames_period, self.found_period
        self.frames_period = self.found_period = 0
        vals = {'rate_hz': rate, 'published': self.rate.total, 'mode': self.mode,
                'dropped': self.drops.total, **{f'dropped_{k}': v for k, v in self.drops.as_dict().items()}}
        if self.video is not None:
            vals.update({'frames': self.video_frames, 'valid': self.video_valid,
                         'flagged': self.video_counts.total,
                         **{f'flagged_{k}': v for k, v in self.video_counts.as_dict().items()}})
            r = self.last_result
            if r is not None and r.valid:
                vals['quality'] = r.quality
                if math.isfinite(r.rotation):
                    vals['rotation_deg'] = math.degrees(r.rotation)
                if math.isfinite(r.extension):
                    vals['extension_mm'] = r.extension * 1e3
            if not self.calibrated:
                level = WARN
                msg = (f'calibration failed: {self.calibration_error}' if self.calibration_error
                       else f'calibrating ({len(self.rest)} of {self.rest_frames} rest frames)')
            elif frames == 0:
                level, msg = WARN, 'no images'
            elif found < self.min_found * frames:
                level, msg = WARN, f'{found} of {frames} frames valid ({self.mode})'
            else:
                level, msg = OK, f'tracking {rate:.1f} Hz ({self.mode})'
            self.status_pub.publish(level, msg, vals)
            return
        vals.update(self.tracker.stats())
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
