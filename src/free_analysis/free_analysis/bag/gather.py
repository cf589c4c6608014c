"""Raw message segments and vectorised byte gathers -- the core of the bag reader's fast path.

A :class:`Segment` is the messages of one connection in one buffer; the gathers read
fixed-size values at arbitrary byte addresses of such a buffer with one numpy fancy index.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Segment:
    """Messages of one connection in one buffer: data at buf[st[i]:st[i]+ln[i]]."""
    buf: object            # np.uint8 array (view of mmap / decompressed chunk / joined blobs)
    st: np.ndarray         # int64
    ln: np.ndarray         # int64
    lt: np.ndarray         # int64 log times (ns)


def as_u8(b) -> np.ndarray:
    return np.frombuffer(b, dtype=np.uint8)


# A byte buffer seen as overlapping fixed-size items (stride 1 byte): item ``a`` is
# buf[a:a+k].  Fancy-indexing it copies whole k-byte items -- one vectorised memcpy per
# message, whatever the alignment -- which is the core of the fast path.
GATHER_BLOCK = 1 << 16


def byte_items(buf: np.ndarray, k: int) -> np.ndarray:
    return np.ndarray(shape=(max(len(buf) - k + 1, 0),), dtype=np.dtype(('V', k)), buffer=buf,
                      offset=0, strides=(1,))


def gather(buf: np.ndarray, addr: np.ndarray, dtype: str) -> np.ndarray:
    """Values of ``dtype`` at byte addresses ``addr`` (any alignment), vectorised."""
    dt = np.dtype(dtype)
    addr = np.asarray(addr, dtype=np.int64)
    if addr.size == 0:
        return np.empty(addr.shape, dtype=dt)
    return byte_items(buf, dt.itemsize)[addr].view(dt)


def gather_u64(buf, addr):
    return gather(buf, addr, '<u8')


def gather_u16(buf, addr):
    return gather(buf, addr, '<u2')

