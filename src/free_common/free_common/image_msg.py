"""sensor_msgs/Image and sensor_msgs/CompressedImage <-> numpy (there is no cv_bridge on PyPI).

Layout of sensor_msgs/Image: ``height`` rows of ``step`` bytes each (``step`` ≥
``width * channels * bytes_per_channel``; padding at the end of a row is skipped),
multi-byte channels in the byte order given by ``is_bigendian``.  Supported encodings:
mono8, mono16, bgr8, rgb8, bgra8, rgba8, 8UC1, 8UC3, 8UC4, 16UC1, 32FC1.

:func:`encode_image_cdr` builds the serialized (CDR) message directly: rclpy's
``serialize_message`` spends ~27 ms on a 640×480 mono8 Image on the bench machine (it
copies the uint8[] element by element), this takes well under a millisecond.  Nodes
publish those bytes raw; the unit tests check them against rclpy's (de)serialization.

No rclpy import here; message classes are imported lazily only where one is built.
"""
from __future__ import annotations

import struct

import numpy as np

# encoding -> (channels, numpy dtype of one channel)
ENCODINGS = {
    'mono8': (1, np.uint8), '8UC1': (1, np.uint8),
    'mono16': (1, np.uint16), '16UC1': (1, np.uint16),
    'bgr8': (3, np.uint8), 'rgb8': (3, np.uint8), '8UC3': (3, np.uint8),
    'bgra8': (4, np.uint8), 'rgba8': (4, np.uint8), '8UC4': (4, np.uint8),
    '32FC1': (1, np.float32),
}


class ImageFormatError(ValueError):
    """An Image message whose fields do not describe its data (or an unsupported encoding)."""


def image_to_numpy(msg) -> np.ndarray:
    """Array view/copy of a sensor_msgs/Image: shape (h, w) or (h, w, c), native byte order.

    Raises :class:`ImageFormatError` for an unknown encoding, a step shorter than a row
    or data shorter than ``height * step``."""
    enc = msg.encoding
    if enc not in ENCODINGS:
        raise ImageFormatError(f'unsupported image encoding {enc!r} (supported: {", ".join(ENCODINGS)})')
    ch, dtype = ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    item = np.dtype(dtype).itemsize
    row = w * ch * item
    if h <= 0 or w <= 0:
        raise ImageFormatError(f'empty image {w}x{h}')
    if step < row:
        raise ImageFormatError(f'step {step} < width*channels*bytes = {row}')
    buf = msg.data
    if len(buf) < h * step:
        raise ImageFormatError(f'data has {len(buf)} bytes, height*step = {h * step}')
    raw = np.frombuffer(buf, dtype=np.uint8, count=h * step).reshape(h, step)[:, :row]
    if item == 1:
        return np.ascontiguousarray(raw).reshape((h, w, ch) if ch > 1 else (h, w))
    dt = np.dtype(dtype).newbyteorder('>' if msg.is_bigendian else '<')
    arr = np.ascontiguousarray(raw).view(dt).reshape((h, w, ch) if ch > 1 else (h, w))
    arr = arr.astype(np.dtype(dtype))   # native byte order
    return arr


def _encoding_for(arr: np.ndarray, encoding: str | None) -> str:
    if encoding is not None:
        if encoding not in ENCODINGS:
            raise ImageFormatError(f'unsupported image encoding {encoding!r}')
        ch, dtype = ENCODINGS[encoding]
        got = arr.shape[2] if arr.ndim == 3 else 1
        if got != ch or arr.dtype != np.dtype(dtype):
            raise ImageFormatError(f'{encoding} needs {ch} channel(s) of {np.dtype(dtype)}, '
                                   f'got {got} of {arr.dtype}')
        return encoding
    if arr.dtype == np.uint8:
        return {2: 'mono8', 3: 'bgr8'}[arr.ndim] if arr.ndim == 2 or arr.shape[2] == 3 else 'bgra8'
    if arr.dtype == np.uint16 and arr.ndim == 2:
        return 'mono16'
    if arr.dtype == np.float32 and arr.ndim == 2:
        return '32FC1'
    raise ImageFormatError(f'no encoding for an array of shape {arr.shape} and dtype {arr.dtype}')


def numpy_to_image(arr: np.ndarray, encoding: str | None = None, stamp=None, frame_id: str = '', msg=None):
    """A sensor_msgs/Image (little endian, step = row bytes) holding ``arr``."""
    if msg is None:
        from sensor_msgs.msg import Image
        msg = Image()
    arr = np.asarray(arr)
    enc = _encoding_for(arr, encoding)
    a = np.ascontiguousarray(arr.astype(arr.dtype.newbyteorder('<'), copy=False))
    msg.height, msg.width = int(a.shape[0]), int(a.shape[1])
    msg.encoding = enc
    msg.is_bigendian = 0
    msg.step = int(a.strides[0])
    msg.data = a.tobytes()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    return msg


_I = struct.Struct('<I')


def _cdr_string(out: bytearray, s: bytes) -> None:
    out += b'\x00' * ((-len(out)) % 4)
    out += _I.pack(len(s) + 1) + s + b'\x00'


def encode_image_cdr(sec: int, nanosec: int, frame_id: str, arr: np.ndarray, encoding: str | None = None) -> bytes:
    """Serialized sensor_msgs/Image (XCDR1 little endian, as rclpy publishes) of ``arr``."""
    arr = np.asarray(arr)
    enc = _encoding_for(arr, encoding)
    a = np.ascontiguousarray(arr.astype(arr.dtype.newbyteorder('<'), copy=False))
    out = bytearray(struct.pack('<iI', sec, nanosec))      # payload offsets start after encapsulation
    _cdr_string(out, frame_id.encode())
    out += b'\x00' * ((-len(out)) % 4)
    out += struct.pack('<II', a.shape[0], a.shape[1])
    _cdr_string(out, enc.encode())
    out += b'\x00'                                          # is_bigendian
    out += b'\x00' * ((-len(out)) % 4)
    out += _I.pack(int(a.strides[0]))
    data = a.tobytes()
    out += _I.pack(len(data))
    return b'\x00\x01\x00\x00' + bytes(out) + data


def _read_cdr_string(data, off: int) -> tuple[str, int]:
    off += (-(off - 4)) % 4
    (n,) = _I.unpack_from(data, off)
    if n == 0 or off + 4 + n > len(data):
        raise ImageFormatError('truncated string in serialized Image')
    return bytes(data[off + 4:off + 3 + n]).decode(errors='replace'), off + 4 + n


def decode_image_cdr(data) -> tuple[int, int, str, np.ndarray, str]:
    """(sec, nanosec, frame_id, array, encoding) of a serialized sensor_msgs/Image (XCDR1,
    little endian): the inverse of :func:`encode_image_cdr`, without rclpy's slow
    deserialisation.  Raises :class:`ImageFormatError` on a malformed message."""
    try:
        if len(data) < 12 or bytes(data[:2]) != b'\x00\x01':
            raise ImageFormatError('not a little-endian CDR sensor_msgs/Image')
        sec, nsec = struct.unpack_from('<iI', data, 4)
        frame_id, off = _read_cdr_string(data, 12)
        off += (-(off - 4)) % 4
        h, w = struct.unpack_from('<II', data, off)
        enc, off = _read_cdr_string(data, off + 8)
        off += 1                                            # is_bigendian
        off += (-(off - 4)) % 4
        step, n = struct.unpack_from('<II', data, off)
        off += 8
    except struct.error as exc:
        raise ImageFormatError(f'truncated serialized Image ({exc})') from None
    if enc not in ENCODINGS:
        raise ImageFormatError(f'unsupported image encoding {enc!r}')
    ch, dtype = ENCODINGS[enc]
    item = np.dtype(dtype).itemsize
    if n != h * step or off + n > len(data) or step < w * ch * item:
        raise ImageFormatError(f'Image {w}x{h} step {step}: {n} data bytes do not fit')
    buf = np.frombuffer(data, dtype=np.uint8, count=n, offset=off).reshape(h, step)[:, :w * ch * item]
    arr = buf.copy().view(np.dtype(dtype).newbyteorder('<')).reshape((h, w, ch) if ch > 1 else (h, w))
    return sec, nsec, frame_id, arr, enc


# ------------------------------------------------------------------ CompressedImage
COMPRESSED_FORMATS = ('jpeg', 'png')


def compress(arr: np.ndarray, fmt: str = 'jpeg', quality: int = 90) -> bytes:
    """JPEG or PNG bytes of a mono8 / bgr8 array (OpenCV's codecs)."""
    import cv2
    if fmt not in COMPRESSED_FORMATS:
        raise ImageFormatError(f'compressed format {fmt!r}: use one of {COMPRESSED_FORMATS}')
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == 'jpeg' else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    ok, buf = cv2.imencode('.jpg' if fmt == 'jpeg' else '.png', np.asarray(arr), params)
    if not ok:
        raise ImageFormatError(f'OpenCV could not encode a {np.asarray(arr).shape} image as {fmt}')
    return buf.tobytes()


def numpy_to_compressed(arr: np.ndarray, fmt: str = 'jpeg', quality: int = 90, stamp=None,
                        frame_id: str = '', msg=None):
    """sensor_msgs/CompressedImage; ``format`` follows image_transport ("mono8; jpeg compressed mono8")."""
    if msg is None:
        from sensor_msgs.msg import CompressedImage
        msg = CompressedImage()
    arr = np.asarray(arr)
    enc = _encoding_for(arr, None)
    msg.format = f'{enc}; {fmt} compressed {enc}'
    msg.data = compress(arr, fmt, quality)
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    return msg


def compressed_to_numpy(msg) -> np.ndarray:
    """Decoded array of a sensor_msgs/CompressedImage (grayscale if the format says mono)."""
    import cv2
    fmt = (msg.format or '').lower()
    flag = cv2.IMREAD_GRAYSCALE if fmt.startswith('mono') else cv2.IMREAD_UNCHANGED
    img = cv2.imdecode(np.frombuffer(msg.data, dtype=np.uint8), flag)
    if img is None:
        raise ImageFormatError(f'could not decode CompressedImage (format {msg.format!r}, {len(msg.data)} bytes)')
    return img


def to_gray(arr: np.ndarray, encoding: str = '') -> np.ndarray:
    """Single-channel view of an image (BGR/RGB/BGRA/RGBA → luminance)."""
    import cv2
    if arr.ndim == 2:
        return arr
    if arr.shape[2] == 3:
        return cv2.cvtColor(arr, cv2.COLOR_RGB2GRAY if encoding.startswith('rgb') else cv2.COLOR_BGR2GRAY)
    if arr.shape[2] == 4:
        return cv2.cvtColor(arr, cv2.COLOR_RGBA2GRAY if encoding.startswith('rgb') else cv2.COLOR_BGRA2GRAY)
    raise ImageFormatError(f'cannot make a grayscale image of shape {arr.shape}')
