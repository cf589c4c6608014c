"""Camera driver node: a V4L2/USB camera, a video file or a folder of photos → sensor_msgs/Image.

Thin adapter around :mod:`free_vision.capture`.  A reader thread grabs frames and
publishes ``camera/image_raw`` (raw CDR, see :mod:`free_common.image_msg`) and
``camera/camera_info`` (from the calibration YAML when ``calibration`` is set).

Stamps: a device frame is stamped with the node clock at grab minus ``stamp_offset``
(exposure-to-read latency, s); a file / folder frame i with ``t_open + i / fps`` (the
file's own timeline, started when playback starts), published at that pace (``fps``
parameter; 0 = the file's own rate, 10 Hz for a folder).  ``wait_for_subscribers``
holds file / folder playback until that many subscribers matched, so an offline
re-processing loses no frame to discovery.

Bad input never crashes the node: a device that is missing or unplugged → one error line
per outage, diagnostics ERROR, reopened every ``reconnect_period`` s; an unreadable frame
→ skipped, counted, warned at a bounded rate; end of file / folder → one info line,
diagnostics WARN "end of input", nothing more is published (the node stays up).

All parameters are read-only (start-up configuration).
"""
from __future__ import annotations

import threading
import time

import cv2
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image

from free_common import contract
from free_common.counters import DropCounter
from free_common.diagnostics import ERROR, OK, WARN, DedupLogger, RateMeter, StatusPublisher
from free_common.image_msg import encode_image_cdr, to_gray
from free_common.node_main import run_node
from free_common.params import ParamHelper
from free_common.qos import IMAGE_QOS
from free_vision import capture
from free_vision.calibration import CalibrationError, load_calibration


def camera_info_from_calibration(cal, frame_id: str) -> CameraInfo:
    m = CameraInfo()
    m.header.frame_id = frame_id
    m.width, m.height = int(cal.image_size[0]), int(cal.image_size[1])
    d = [float(x) for x in cal.dist_coeffs]
    m.distortion_model = 'plumb_bob' if len(d) <= 5 else 'rational_polynomial'
    m.d = (d + [0.0] * 5)[:5] if len(d) <= 5 else (d + [0.0] * 8)[:8]
    k = cal.camera_matrix
    m.k = [float(x) for x in k.ravel()]
    m.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    m.p = [float(k[0, 0]), 0.0, float(k[0, 2]), 0.0, 0.0, float(k[1, 1]), float(k[1, 2]), 0.0, 0.0, 0.0, 1.0, 0.0]
    return m


class CameraNode(Node):
    def __init__(self, **kwargs):
        super().__init__('camera', **kwargs)
        P = ParamHelper(self)
        d = P.declare
        self.kind = d('source', 'device', "'device' (V4L2/USB), 'file' (video) or 'folder' (photos)",
                      choices=['device', 'file', 'folder'], read_only=True)
        device = d('device', '0', 'camera index or /dev/video* path (source device)', read_only=True)
        path = d('path', '', 'video file or photo folder (source file/folder)', read_only=True)
        pattern = d('pattern', '', "glob of the photos in the folder ('' = common image suffixes)", read_only=True)
        loop = d('loop', False, 'restart a file / folder at its end', read_only=True)
        width = d('width', 640, 'requested width, px (device)', lo=16, hi=8192, read_only=True)
        height = d('height', 480, 'requested height, px (device)', lo=16, hi=8192, read_only=True)
        self.fps = d('fps', 0.0, 'device: requested frame rate; file/folder: playback rate '
                     '(0 = the file\'s own, 10 Hz for a folder), Hz', lo=0.0, hi=1000.0, read_only=True)
        exposure = d('exposure', -1.0, 'manual exposure in the backend\'s units (V4L2: 100 µs); -1 = auto',
                     lo=-1.0, hi=1e6, read_only=True)
        self.frame_id = d('frame_id', 'camera_optical', 'frame_id of the images', read_only=True)
        self.encoding = d('encoding', 'mono8', 'published encoding', choices=['mono8', 'bgr8'], read_only=True)
        calib = d('calibration', '', 'calibration YAML for camera_info (\'\' = none published)', read_only=True)
        self.stamp_offset = d('stamp_offset', 0.0, 'device: s subtracted from the grab time (exposure '
                              'to read latency)', lo=0.0, hi=1.0, read_only=True)
        self.reconnect_period = d('reconnect_period', 1.0, 'reopen a missing device every, s', lo=0.05,
                                  hi=60.0, read_only=True)
        self.wait_subs = d('wait_for_subscribers', 0, 'file/folder: start playback once this many image '
                           'subscribers matched', lo=0, hi=100, read_only=True)
        self.data_timeout = d('data_timeout', 1.0, 'no frame for this long → diagnostics WARN, s', lo=0.05,
                              hi=600.0, read_only=True)
        diag_period = d('diagnostics_period', 1.0, 'diagnostics period, s', lo=0.05, hi=60.0, read_only=True)
        self.source = capture.make_source(self.kind, device=device, path=path, width=width, height=height,
                                          fps=self.fps, exposure=exposure, loop=loop, pattern=pattern)
        self.info_msg = None
        if calib:
            try:
                self.info_msg = camera_info_from_calibration(load_calibration(calib), self.frame_id)
            except CalibrationError as exc:
                raise ValueError(str(exc)) from None
        self.dlog = DedupLogger(self.get_logger(), period=5.0)
        self.pub = self.create_publisher(Image, contract.CAMERA_IMAGE, IMAGE_QOS)
        self.info_pub = self.create_publisher(CameraInfo, contract.CAMERA_INFO, IMAGE_QOS)
        self.status_pub = StatusPublisher(self, 'camera')
        self.rate = RateMeter()
        self.drops = DropCounter()
        self.state = 'starting'
        self.last_error = ''
        self.open_failures = 0
        self.reconnects = 0
        self._last_frame = None
        self._stop = threading.Event()
        self.create_timer(diag_period, self._diagnostics)
        self._thread = threading.Thread(target=self._loop, name='camera-reader', daemon=True)
        self._thread.start()
        self.get_logger().info(f'camera: {self.source.describe()} → {self.resolve_topic_name(contract.CAMERA_IMAGE)}'
                               f' ({self.encoding})')

    # ------------------------------------------------------------------ reader
    def _open(self) -> bool:
        if self.source.open():
            if self.state == 'disconnected':
                self.reconnects += 1
                self.get_logger().info(f'camera: {self.source.describe()} is back')
            self.state = 'streaming'
            return True
        self.open_failures += 1
        self.last_error = self.source.last_error
        if self.state != 'disconnected':
            self.get_logger().error(f'camera: {self.last_error}; retrying every {self.reconnect_period:g} s')
        self.state = 'disconnected'
        return False

    def _loop(self):
        while not self._stop.is_set():
            try:
                if not self._run_once():
                    return
            except Exception as exc:  # noqa: BLE001 - a driver bug must not kill the node
                self.drops.add('driver_error')
                self.dlog.error(f'camera driver error: {type(exc).__name__}: {exc}')
                self._stop.wait(0.1)

    def _run_once(self) -> bool:
        if not self._open():
            self._stop.wait(self.reconnect_period)
            return True
        live = self.source.live
        if not live:
            while self.wait_subs and self.pub.get_subscription_count() < self.wait_subs:
                if self._stop.wait(0.05):
                    return False
            fps = self.fps or getattr(self.source, 'fps', 0.0) or 10.0
            period = 1.0 / fps
            t0_ns = self.get_clock().now().nanoseconds
            t0 = time.monotonic()
        i = 0
        while not self._stop.is_set():
            frame, status = self.source.read()
            if status == capture.DISCONNECTED:
                self.last_error = self.source.last_error
                self.get_logger().error(f'camera: {self.last_error}; retrying every {self.reconnect_period:g} s')
                self.state = 'disconnected'
                self._stop.wait(self.reconnect_period)
                return True
            if status == capture.END:
                self.state = 'end_of_input'
                self.last_error = self.source.last_error
                self.get_logger().info(f'camera: {self.last_error}; no more frames')
                return False
            if not live:
                due = t0 + i * period
                wait = due - time.monotonic()
                if wait > 0 and self._stop.wait(wait):
                    return False
                ns = t0_ns + int(round(i * period * 1e9))
            else:
                ns = self.get_clock().now().nanoseconds - int(self.stamp_offset * 1e9)
            i += 1
            if status == capture.UNREADABLE:
                self.drops.add('unreadable_frame')
                self.dlog.warning(f'camera: {self.source.last_error} (skipped)')
                continue
            self._publish(frame, ns)
        return False

    def _publish(self, frame, ns: int):
        if self.encoding == 'mono8':
            img = to_gray(frame)
        else:
            img = frame[..., :3] if frame.ndim == 3 else cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
        sec, nsec = divmod(ns, 1_000_000_000)
        self.pub.publish(encode_image_cdr(sec, nsec, self.frame_id, img, self.encoding))
        if self.info_msg is not None:
            self.info_msg.header.stamp.sec, self.info_msg.header.stamp.nanosec = int(sec), int(nsec)
            self.info_pub.publish(self.info_msg)
        self.rate.tick()
        self._last_frame = time.monotonic()

    # ------------------------------------------------------------------ diagnostics
    def _diagnostics(self):
        rate = self.rate.sample()
        now = time.monotonic()
        vals = {'source': self.source.describe(), 'state': self.state, 'rate_hz': rate,
                'published': self.rate.total, 'dropped': self.drops.total, 'open_failures': self.open_failures,
                'reconnects': self.reconnects, 'last_error': self.last_error}
        vals.update({f'dropped_{k}': v for k, v in self.drops.as_dict().items()})
        vals.update({f'applied_{k}': v for k, v in getattr(self.source, 'applied', {}).items()})
        if self.state == 'disconnected':
            level, msg = ERROR, f'no camera ({self.last_error})'
        elif self.state == 'end_of_input':
            level, msg = WARN, 'end of input: no more frames'
        elif self._last_frame is None or now - self._last_frame > self.data_timeout:
            level, msg = WARN, 'no frames'
        else:
            level, msg = OK, f'streaming {rate:.1f} Hz'
        self.status_pub.publish(level, msg, vals, self.source.describe())

    def stop(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=3.0)
        self.source.close()


def main(args=None):
    return run_node(lambda: CameraNode(), 'camera', args)


if __name__ == '__main__':
    raise SystemExit(main())
