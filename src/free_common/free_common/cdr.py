"""Hand-rolled CDR (XCDR1, little endian) for the bench's hot-path messages.

rclpy's message classes cost 40-90 µs per Imu to build, serialize or deserialize on the
bench machine; packing the same bytes with ``struct`` costs a few µs.  The simulator
and controller publish and subscribe *raw* on their kHz paths with these functions; the
unit tests check them byte for byte against ``rclpy.serialization``.  Layouts follow the
ROS 2 IDL of sensor_msgs/FluidPressure, Imu, JointState and rosgraph_msgs/Clock.

Alignment in CDR is relative to the start of the payload (after the 4-byte
encapsulation header ``00 01 00 00``).
"""
from __future__ import annotations

import struct

ENCAPSULATION = b'\x00\x01\x00\x00'
_I = struct.Struct('<I')
_STAMP = struct.Struct('<iI')
_D = struct.Struct('<d')


class CdrError(ValueError):
    """Malformed or truncated CDR payload."""


def _pad(n: int, align: int) -> int:
    return (-n) % align


def _header(sec: int, nanosec: int, frame_id: bytes) -> bytes:
    """std_msgs/Header: stamp then frame_id (uint32 length incl. NUL, bytes, NUL)."""
    return _STAMP.pack(sec, nanosec) + _I.pack(len(frame_id) + 1) + frame_id + b'\x00'


def _aligned(body: bytes, align: int) -> bytes:
    return body + b'\x00' * _pad(len(body), align)


def encode_clock(sec: int, nanosec: int) -> bytes:
    return ENCAPSULATION + _STAMP.pack(sec, nanosec)


def encode_fluid_pressure(sec: int, nanosec: int, frame_id: bytes, pressure: float, variance: float = 0.0) -> bytes:
    head = _aligned(_header(sec, nanosec, frame_id), 8)
    return ENCAPSULATION + head + struct.pack('<dd', pressure, variance)


_IMU_BODY = struct.Struct('<4d9d3d9d3d9d')


def encode_imu(sec: int, nanosec: int, frame_id: bytes, q_xyzw, orientation_cov, gyro, gyro_cov,
               accel, accel_cov) -> bytes:
    head = _aligned(_header(sec, nanosec, frame_id), 8)
    return ENCAPSULATION + head + _IMU_BODY.pack(*q_xyzw, *orientation_cov, *gyro, *gyro_cov,
                                                 *accel, *accel_cov)


class JointStateEncoder:
    """Encoder for JointState messages with a fixed list of joint names.

    The names part is packed once; each ``encode`` is one ``struct`` pack of the stamp and
    the arrays into the constant parts (one compiled layout per set of array lengths).
    """

    def __init__(self, frame_id: bytes, names):
        self.frame_id = frame_id
        self.names = list(names)
        names_part = _I.pack(len(self.names))
        for n in self.names:
            b = n.encode()
            names_part = _aligned(names_part, 4) + _I.pack(len(b) + 1) + b + b'\x00'
        self._names_part = names_part
        # everything after the stamp is fixed up to the first array
        self._fixed = _I.pack(len(frame_id) + 1) + frame_id + b'\x00'
        self._layouts = {}   # (len(position), len(velocity), len(effort)) -> (Struct, constant parts)

    def _layout(self, key) -> tuple:
        """The whole message for these array lengths as one Struct: the constant bytes
        (encapsulation, frame_id, names, lengths, padding) as ``s`` fields, then stamp and
        the doubles; one ``pack`` per message (the hot path encodes three per period)."""
        fmt, consts = ['<4siI'], []
        n = 8 + len(self._fixed)                     # payload offset
        const = self._fixed + b'\x00' * _pad(n, 4) + self._names_part
        n += _pad(n, 4) + len(self._names_part)
        for length in key:
            const += b'\x00' * _pad(n, 4) + _I.pack(length)
            n += _pad(n, 4) + 4
            if length:
                const += b'\x00' * _pad(n, 8)
                n += _pad(n, 8)
            fmt.append(f'{len(const)}s')
            consts.append(const)
            const = b''
            fmt.append(f'{length}d')
            n += 8 * length
        return struct.Struct(''.join(fmt)), tuple(consts)

    def encode(self, sec: int, nanosec: int, position=(), velocity=(), effort=()) -> bytes:
        key = (len(position), len(velocity), len(effort))
        entry = self._layouts.get(key)
        if entry is None:
            entry = self._layouts[key] = self._layout(key)
        st, (c0, c1, c2) = entry
        return st.pack(ENCAPSULATION, sec, nanosec, c0, *position, c1, *velocity, c2, *effort)


# --------------------------------------------------------------------- decoding
def _after_header(buf: bytes) -> tuple[int, int, int]:
    """(sec, nanosec, offset in payload just after frame_id)."""
    if len(buf) < 16 or buf[1] != 1:
        raise CdrError('not a little-endian CDR message with a header')
    sec, nsec = _STAMP.unpack_from(buf, 4)
    (n,) = _I.unpack_from(buf, 12)
    end = 8 + 4 + n  # payload offset after the string
    if 4 + end > len(buf):
        raise CdrError('truncated frame_id')
    return sec, nsec, end


def decode_stamp(buf: bytes) -> tuple[int, int]:
    """header.stamp of any message that starts with a std_msgs/Header."""
    if len(buf) < 12:
        raise CdrError('truncated header')
    return _STAMP.unpack_from(buf, 4)


def decode_fluid_pressure(buf: bytes) -> tuple[int, int, float]:
    """(sec, nanosec, fluid_pressure)."""
    sec, nsec, off = _after_header(buf)
    off += _pad(off, 8)
    if 4 + off + 16 > len(buf):   # fluid_pressure and variance: a shorter payload is truncated
        raise CdrError('truncated FluidPressure')
    return sec, nsec, _D.unpack_from(buf, 4 + off)[0]


_IMU_HEAD = struct.Struct('<4d')
_V3 = struct.Struct('<3d')


def decode_imu(buf: bytes):
    """(sec, nanosec, (qw, qx, qy, qz), (gx, gy, gz)) — the fields the controller uses."""
    sec, nsec, off = _after_header(buf)
    off += _pad(off, 8)
    base = 4 + off
    if base + _IMU_BODY.size > len(buf):
        raise CdrError('truncated Imu')
    qx, qy, qz, qw = _IMU_HEAD.unpack_from(buf, base)
    gyro = _V3.unpack_from(buf, base + 13 * 8)
    return sec, nsec, (qw, qx, qy, qz), gyro


_U32 = struct.Struct('<I')


def _skip_strings(buf, off: int) -> int:
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    for _ in range(n):
        (k,) = _U32.unpack_from(buf, off)
        off += 4 + k
        off += (-off) % 4
    return off


def _doubles(buf, off: int):
    off += (-off) % 4
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    off += (-off) % 8
    end = off + 8 * n
    if end > len(buf):
        raise CdrError('truncated JointState array')
    return struct.unpack_from(f'<{n}d', buf, off), end


def decode_joint_state(raw: bytes):
    """(stamp_s, position tuple, velocity tuple) of a serialized sensor_msgs/JointState."""
    if len(raw) < 16 or raw[1] != 1:
        raise CdrError('not a little-endian CDR JointState')
    sec, nsec = decode_stamp(raw)
    buf = memoryview(raw)[4:]       # CDR alignment counts from after the 4-byte encapsulation
    try:
        (flen,) = _U32.unpack_from(buf, 8)
        off = 12 + flen
        off += (-off) % 4
        off = _skip_strings(buf, off)
        pos, off = _doubles(buf, off)
        vel, off = _doubles(buf, off)
    except struct.error as exc:
        raise CdrError(f'truncated JointState: {exc}') from None
    return sec + nsec * 1e-9, pos, vel
