"""image_compressor node: ``camera/image_raw`` → ``camera/image_raw/compressed``
(sensor_msgs/CompressedImage, JPEG by default), decimated to ``rate`` Hz of *image time*
(the frames' stamps), for the recorder: a bag holds a few compressed frames per second,
never the raw 300 kB frames.

The raw subscription reads only the stamp of a frame that is not due (cheap); due frames
are decoded with :func:`free_common.image_msg.decode_image_cdr` (no rclpy deserialisation)
and encoded with OpenCV.  ``format`` follows image_transport ("mono8; jpeg compressed
mono8").  A malformed frame is dropped, counted and logged at a bounded rate.
All parameters are read-only (start-up configuration).
"""
from __future__ import annotations

import struct
import sys

from rclpy.node import Node
from sensor_msgs.msg import CompressedImage, Image

from free_common import contract
from free_common.image_msg import COMPRESSED_FORMATS, ImageFormatError, decode_image_cdr, numpy_to_compressed
from free_common.node_main import run_node
from free_common.params import ParamHelper
from free_common.qos import IMAGE_QOS, latest_qos

COMPRESSED_TOPIC = contract.CAMERA_IMAGE + '/compressed'
_STAMP = struct.Struct('<iI')


class ImageCompressorNode(Node):
    def __init__(self, **kwargs):
        super().__init__('image_compressor', **kwargs)
        d = ParamHelper(self).declare
        self.rate = d('rate', 5.0, 'frames per second of image time that are compressed', lo=0.01, hi=1000.0,
                      read_only=True)
        self.fmt = d('format', 'jpeg', 'compression', choices=list(COMPRESSED_FORMATS), read_only=True)
        self.quality = d('quality', 90, 'JPEG quality', lo=1, hi=100, read_only=True)
        self.next_due = None
        self.count = 0
        self.bad = 0
        self.pub = self.create_publisher(CompressedImage, COMPRESSED_TOPIC, IMAGE_QOS)
        self.create_subscription(Image, contract.CAMERA_IMAGE, self._on_image, latest_qos(2), raw=True)
        self.get_logger().info(f'image compressor: {self.resolve_topic_name(contract.CAMERA_IMAGE)} → '
                               f'{self.resolve_topic_name(COMPRESSED_TOPIC)} ({self.fmt}, {self.rate:g} Hz)')

    def _on_image(self, data: bytes):
        try:
            sec, nsec = _STAMP.unpack_from(data, 4)
        except struct.error:
            self._bad('shorter than a header')
            return
        t = sec + nsec * 1e-9
        period = 1.0 / self.rate
        if self.next_due is not None and t < self.next_due - 1e-9 and t > self.next_due - 2.0 * period:
            return                                           # not due (time going back: a new run)
        try:
            sec, nsec, frame_id, arr, _enc = decode_image_cdr(data)
            msg = numpy_to_compressed(arr, self.fmt, self.quality, frame_id=frame_id)
        except (ImageFormatError, ValueError) as exc:
            self._bad(str(exc))
            return
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
        self.next_due = t + period          # at least 1/rate apart (skipped input frames are not made up)
        self.pub.publish(msg)
        self.count += 1

    def _bad(self, why: str):
        self.bad += 1
        self.get_logger().warn(f'dropped malformed image ({self.bad} so far): {why}', throttle_duration_sec=5.0)


def main(args=None):
    return run_node(ImageCompressorNode, 'image_compressor', args)


if __name__ == '__main__':
    sys.exit(main())
