"""CDR field layouts: where every primitive of one serialised message sits (OMG CDR,
little endian, as rosbag2 stores ROS 2 messages).  A layout depends only on the message's
variable-length parts, so one layout serves every message with the same "signature"."""
from __future__ import annotations

import struct

import numpy as np
from rosbags.interfaces import Nodetype

_U32 = struct.Struct('<I')

_PRIM = {'bool': ('?', 1), 'byte': ('u1', 1), 'char': ('u1', 1), 'uint8': ('u1', 1), 'int8': ('i1', 1),
         'int16': ('<i2', 2), 'uint16': ('<u2', 2), 'int32': ('<i4', 4), 'uint32': ('<u4', 4),
         'int64': ('<i8', 8), 'uint64': ('<u8', 8), 'float32': ('<f4', 4), 'float64': ('<f8', 8)}


class UnsupportedLayout(Exception):
    pass


class Layout:
    """Field offsets of one message shape (payload offsets, i.e. after the 4-byte CDR header)."""

    def __init__(self):
        self.prims: list = []      # (path, offset, dtype, count|None)
        self.sig_u32: list = []    # offsets of length/count fields (must equal the sample's)
        self.sig_bytes: list = []  # (offset, length) of string contents that must match
        self.strings: dict = {}    # path -> str | list[str]

    def sig_index(self) -> np.ndarray:
        """Byte positions (from the message start, CDR header included) of the signature."""
        idx = [np.arange(4 + o, 8 + o) for o in self.sig_u32]
        idx += [np.arange(4 + o, 4 + o + n) for o, n in self.sig_bytes if n]
        return np.concatenate(idx).astype(np.int64) if idx else np.zeros(0, np.int64)

    def dtype(self, length: int) -> np.dtype:
        """Structured dtype over a whole message of ``length`` bytes (one field per primitive)."""
        names, formats, offsets = [], [], []
        for i, (_, o, dt, n) in enumerate(self.prims):
            if n == 0:
                continue
            names.append(f'f{i}')
            formats.append(dt if n is None else (dt, (n,)))
            offsets.append(4 + o)
        try:
            return np.dtype({'names': names, 'formats': formats, 'offsets': offsets, 'itemsize': length})
        except (ValueError, TypeError, OverflowError) as exc:   # a corrupt length / count field
            raise UnsupportedLayout(f'layout does not fit {length} bytes ({exc})') from None


def compute_layout(ts, msgtype: str, data) -> Layout:
    """Walk one serialised message and record where everything is (raises UnsupportedLayout)."""
    if bytes(data[:2]) not in (b'\x00\x01', b'\x00\x03'):
        raise UnsupportedLayout('not little-endian CDR')
    lay = Layout()
    mv = memoryview(data)[4:]
    try:
        end = _walk(ts, msgtype, mv, 0, '', lay)
    except struct.error as exc:          # a count or length pointing past the message
        raise UnsupportedLayout(f'truncated ({exc})') from None
    if end > len(mv):
        raise UnsupportedLayout('layout overruns message')
    return lay


def _align(pos: int, k: int) -> int:
    return (pos + k - 1) & ~(k - 1)


def _walk(ts, msgtype: str, mv, pos: int, prefix: str, lay: Layout) -> int:
    try:
        _, fields = ts.fielddefs[msgtype]
    except KeyError:
        raise UnsupportedLayout(f'unknown type {msgtype}') from None
    for name, (ntype, desc) in fields:
        path = f'{prefix}{name}'
        if ntype == Nodetype.BASE:
            pos = _walk_base(desc[0], mv, pos, path, lay)
        elif ntype == Nodetype.NAME:          # nested message
            pos = _walk(ts, desc, mv, pos, path + '.', lay)
        elif ntype in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            (sub_t, sub_d), n = desc
            if ntype == Nodetype.SEQUENCE:
                pos = _align(pos, 4)
                if pos + 4 > len(mv):
                    raise UnsupportedLayout('truncated')
                lay.sig_u32.append(pos)
                (n,) = _U32.unpack_from(mv, pos)
                pos += 4
            if n > len(mv):                   # every element takes at least one byte
                raise UnsupportedLayout(f'{path}: {n} elements in a {len(mv)}-byte message')
            if sub_t == Nodetype.BASE and sub_d[0] in _PRIM:
                dt, k = _PRIM[sub_d[0]]
                if n:
                    pos = _align(pos, k)
                if pos + k * n > len(mv):
                    raise UnsupportedLayout(f'{path}: {n} elements overrun the message')
                lay.prims.append((path, pos, dt, int(n)))
                pos += k * n
            elif sub_t == Nodetype.BASE and sub_d[0] == 'string':
                vals = []
                for _ in range(n):
                    pos = _align(pos, 4)
                    if pos + 4 > len(mv):
                        raise UnsupportedLayout('truncated')
                    (ln,) = _U32.unpack_from(mv, pos)
                    if pos + 4 + ln > len(mv):
                        raise UnsupportedLayout(f'{path}: string overruns the message')
                    lay.sig_u32.append(pos)
                    lay.sig_bytes.append((pos + 4, ln))
                    vals.append(bytes(mv[pos + 4:pos + 3 + ln]).decode(errors='replace'))
                    pos += 4 + ln
                lay.strings[path] = vals
            elif sub_t == Nodetype.NAME and ntype == Nodetype.ARRAY:
                for i in range(n):
                    pos = _walk(ts, sub_d, mv, pos, f'{path}[{i}].', lay)
            else:
                raise UnsupportedLayout(f'{path}: sequence of {sub_d}')
        else:
            raise UnsupportedLayout(f'{path}: node type {ntype}')
    return pos


def _walk_base(tname: str, mv, pos: int, path: str, lay: Layout) -> int:
    if tname in _PRIM:
        dt, k = _PRIM[tname]
        pos = _align(pos, k)
        lay.prims.append((path, pos, dt, None))
        return pos + k
    if tname == 'string':
        pos = _align(pos, 4)
        if pos + 4 > len(mv):
            raise UnsupportedLayout('truncated')
        (ln,) = _U32.unpack_from(mv, pos)
        if pos + 4 + ln > len(mv):
            raise UnsupportedLayout(f'{path}: string overruns the message')
        lay.sig_u32.append(pos)
        if not path.endswith('frame_id'):
            lay.sig_bytes.append((pos + 4, ln))
        lay.strings[path] = bytes(mv[pos + 4:pos + 3 + ln]).decode(errors='replace')
        return pos + 4 + ln
    raise UnsupportedLayout(f'{path}: {tname}')
