"""Raw-CDR decoding of the sensor_msgs/JointState fields the console plots (no rclpy).

rclpy's JointState deserialisation costs tens of µs a message; the console samples four
JointState topics per channel, so it reads ``position`` / ``velocity`` straight from the
serialized bytes (little-endian CDR, as written by Fast DDS / free_common.cdr).
"""
from __future__ import annotations

import struct

from free_common.cdr import CdrError, decode_stamp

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
    """(stamp_s, position tuple, velocity tuple) of a serialized JointState."""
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
