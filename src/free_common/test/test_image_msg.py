"""sensor_msgs/Image and CompressedImage <-> numpy against the real message layout (rclpy)."""
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CompressedImage, Image

from free_common.image_msg import (
    ImageFormatError,
    compressed_to_numpy,
    encode_image_cdr,
    image_to_numpy,
    numpy_to_compressed,
    numpy_to_image,
    to_gray,
)

RNG = np.random.default_rng(1)
ARRAYS = {
    'mono8': RNG.integers(0, 256, (7, 5), dtype=np.uint8),
    'bgr8': RNG.integers(0, 256, (4, 6, 3), dtype=np.uint8),
    'mono16': RNG.integers(0, 65536, (3, 5), dtype=np.uint16),
    '32FC1': RNG.normal(size=(3, 4)).astype(np.float32),
}


@pytest.mark.parametrize('enc', sorted(ARRAYS))
def test_round_trip_through_serialized_message(enc):
    a = ARRAYS[enc]
    msg = numpy_to_image(a, enc, frame_id='cam')
    back = deserialize_message(serialize_message(msg), Image)
    assert back.encoding == enc and back.step == a.shape[1] * a.itemsize * (a.shape[2] if a.ndim == 3 else 1)
    np.testing.assert_array_equal(image_to_numpy(back), a)


@pytest.mark.parametrize('enc', sorted(ARRAYS))
@pytest.mark.parametrize('frame_id', ['', 'camera_optical', 'abc', 'abcd'])
def test_fast_cdr_encoding_matches_rclpy(enc, frame_id):
    """Same length as rclpy's serialization and rclpy reads back every field.  (Not byte for
    byte: Fast CDR leaves alignment padding bytes unwritten, so they hold stale bytes.)"""
    a = ARRAYS[enc]
    msg = numpy_to_image(a, enc, frame_id=frame_id)
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345678
    ours = encode_image_cdr(12, 345678, frame_id, a, enc)
    ref = serialize_message(msg)
    assert len(ours) == len(ref)
    assert ours[-a.nbytes:] == ref[-a.nbytes:]
    back = deserialize_message(ours, Image)
    assert (back.header.stamp.sec, back.header.stamp.nanosec, back.header.frame_id) == (12, 345678, frame_id)
    assert (back.height, back.width, back.encoding, back.is_bigendian, back.step) == \
        (msg.height, msg.width, msg.encoding, 0, msg.step)
    np.testing.assert_array_equal(image_to_numpy(back), a)


def test_padded_step_and_big_endian_16bit():
    a = np.array([[1, 2, 0x0304], [5, 0xABCD, 7]], dtype=np.uint16)
    m = Image(height=2, width=3, encoding='mono16', is_bigendian=1, step=8)   # 2 bytes of padding per row
    rows = [a[r].astype('>u2').tobytes() + b'\xee\xee' for r in range(2)]
    m.data = b''.join(rows)
    out = image_to_numpy(m)
    np.testing.assert_array_equal(out, a)
    assert out.dtype == np.uint16 and out.dtype.byteorder in ('=', '<', '|')
    m8 = Image(height=2, width=2, encoding='mono8', step=3, data=bytes([1, 2, 99, 3, 4, 99]))
    np.testing.assert_array_equal(image_to_numpy(m8), [[1, 2], [3, 4]])


def test_rgb_and_bgr_to_gray_agree():
    bgr = ARRAYS['bgr8']
    assert np.array_equal(to_gray(bgr, 'bgr8'), to_gray(bgr[..., ::-1].copy(), 'rgb8'))


@pytest.mark.parametrize('fields, why', [
    (dict(encoding='yuv422', height=2, width=2, step=4, data=bytes(8)), 'unsupported'),
    (dict(encoding='mono8', height=2, width=4, step=3, data=bytes(8)), 'step'),
    (dict(encoding='mono8', height=2, width=4, step=4, data=bytes(7)), 'data has'),
    (dict(encoding='bgr8', height=0, width=4, step=12, data=b''), 'empty'),
])
def test_malformed_images_raise_a_clear_error(fields, why):
    with pytest.raises(ImageFormatError, match=why):
        image_to_numpy(Image(**fields))


def test_compressed_png_is_lossless_and_jpeg_is_close():
    a = (np.add.outer(np.arange(40), np.arange(60)) % 256).astype(np.uint8)
    png = deserialize_message(serialize_message(numpy_to_compressed(a, 'png')), CompressedImage)
    assert png.format == 'mono8; png compressed mono8'
    np.testing.assert_array_equal(compressed_to_numpy(png), a)
    jpg = numpy_to_compressed(a, 'jpeg', quality=95)
    assert len(jpg.data) < a.size
    assert np.abs(compressed_to_numpy(jpg).astype(int) - a).mean() < 3
    with pytest.raises(ImageFormatError, match='could not decode'):
        compressed_to_numpy(CompressedImage(format='jpeg', data=b'not a jpeg'))
