"""Page-level salvage of a damaged sqlite3 bag (file format: https://www.sqlite.org/fileformat.html).

Reads every intact table-leaf page (and newer frames of a ``-wal`` file) and classifies
the rows by shape into rosbag2's tables.  No rclpy, no sqlite library.
"""
from __future__ import annotations

import struct
from pathlib import Path

from free_analysis.bag.data import BagError, Conn


def _varint(b, i: int):
    v = 0
    for k in range(8):
        c = b[i + k]
        v = (v << 7) | (c & 0x7F)
        if c < 0x80:
            return v, i + k + 1
    return (v << 8) | b[i + 8], i + 9


def _record(payload: bytes):
    hlen, i = _varint(payload, 0)
    types = []
    while i < hlen:
        t, i = _varint(payload, i)
        types.append(t)
    vals = []
    p = hlen
    for t in types:
        if t == 0:
            vals.append(None)
        elif 1 <= t <= 6:
            n = (1, 2, 3, 4, 6, 8)[t - 1]
            vals.append(int.from_bytes(payload[p:p + n], 'big', signed=True))
            p += n
        elif t == 7:
            vals.append(struct.unpack('>d', payload[p:p + 8])[0])
            p += 8
        elif t in (8, 9):
            vals.append(t - 8)
        elif t >= 12:
            n = (t - 12) // 2
            v = payload[p:p + n]
            if len(v) != n:
                raise ValueError('short record')
            vals.append(bytes(v) if t % 2 == 0 else bytes(v).decode('utf-8', 'replace'))
            p += n
        else:
            raise ValueError('bad serial type')
    return vals


def _sqlite_pages(path: Path):
    """{page number: bytes} from the db file, overridden by newer frames of a -wal file."""
    data = path.read_bytes()
    if len(data) < 100 or not data.startswith(b'SQLite format 3\x00'):
        raise BagError(f'{path}: not an SQLite database')
    ps = struct.unpack('>H', data[16:18])[0]
    ps = 65536 if ps == 1 else ps
    reserved = data[20]
    pages = {}
    for k in range(len(data) // ps):
        pages[k + 1] = data[k * ps:(k + 1) * ps]
    wal = Path(str(path) + '-wal')
    if wal.exists():
        w = wal.read_bytes()
        if len(w) >= 32 and struct.unpack('>I', w[:4])[0] in (0x377f0682, 0x377f0683):
            wps = struct.unpack('>I', w[8:12])[0]
            salt = w[16:24]
            off = 32
            while off + 24 + wps <= len(w):
                pno = struct.unpack('>I', w[off:off + 4])[0]
                if w[off + 8:off + 16] != salt:
                    break
                if wps == ps:
                    pages[pno] = w[off + 24:off + 24 + wps]
                off += 24 + wps
    return pages, ps, reserved


def salvage_sqlite(path: Path) -> dict:
    """Read every intact table-leaf page and classify rows by shape (rosbag2 schema).

    Returns {'topics': {id: Conn}, 'messages': [(id, topic_id, timestamp, data)],
    'definitions': {type: (encoding, text)}, 'metadata': [text], 'pages': n}.
    """
    pages, ps, reserved = _sqlite_pages(Path(path))
    usable = ps - reserved
    X = usable - 35
    M = ((usable - 12) * 32 // 255) - 23
    topics, defs, msgs, metas = {}, {}, {}, []
    for pno, page in pages.items():
        h = 100 if pno == 1 else 0
        if len(page) < h + 8 or page[h] != 0x0D:
            continue
        try:
            ncell = struct.unpack('>H', page[h + 3:h + 5])[0]
            for c in range(ncell):
                (cp,) = struct.unpack('>H', page[h + 8 + 2 * c:h + 10 + 2 * c])
                if cp >= len(page):
                    continue
                plen, i = _varint(page, cp)
                rowid, i = _varint(page, i)
                if plen <= X:
                    payload = page[i:i + plen]
                else:
                    K = M + ((plen - M) % (usable - 4))
                    local = K if K <= X else M
                    payload = bytearray(page[i:i + local])
                    (nxt,) = struct.unpack('>I', page[i + local:i + local + 4])
                    seen = 0
                    while nxt and len(payload) < plen and nxt in pages and seen < 100000:
                        op = pages[nxt]
                        (nxt,) = struct.unpack('>I', op[:4])
                        payload += op[4:usable]
                        seen += 1
                    if len(payload) < plen:
                        continue
                    payload = bytes(payload[:plen])
                try:
                    vals = _record(payload)
                except (ValueError, IndexError, struct.error):
                    continue
                _classify(rowid, vals, topics, defs, msgs, metas)
        except (struct.error, IndexError):
            continue
    conns = {}
    for cid, (name, typ, fmt, qos) in topics.items():
        enc, d = defs.get(typ, ('', ''))
        conns[cid] = Conn(cid, name, typ, enc, d, fmt, qos)
    rows = [(rid, tid, ts_, data) for rid, (tid, ts_, data) in sorted(msgs.items()) if tid in conns]
    return {'topics': conns, 'messages': rows, 'definitions': defs, 'metadata': metas, 'pages': len(pages)}


def _classify(rowid, vals, topics, defs, msgs, metas):
    n = len(vals)
    if n == 4 and vals[0] is None and isinstance(vals[1], int) and isinstance(vals[2], int) \
            and isinstance(vals[3], bytes):
        msgs[rowid] = (vals[1], vals[2], vals[3])
    elif n == 6 and vals[0] is None and all(isinstance(v, str) for v in vals[1:]):
        if '/' in vals[2]:
            topics[rowid] = (vals[1], vals[2], vals[3], vals[4])
    elif n == 5 and vals[0] is None and all(isinstance(v, str) for v in vals[1:]):
        if vals[2] in ('ros2msg', 'ros2idl', 'omgidl'):
            defs[vals[1]] = (vals[2], vals[3])
    elif n in (4, 5) and vals[0] is None and isinstance(vals[1], str) and isinstance(vals[2], str) \
            and '/' in vals[2]:  # older schemas: topics without qos / hash
        topics[rowid] = (vals[1], vals[2], vals[3] if isinstance(vals[3], str) else 'cdr',
                         vals[4] if n == 5 and isinstance(vals[4], str) else '')
    elif n == 3 and vals[0] is None and isinstance(vals[1], int) and isinstance(vals[2], str):
        metas.append(vals[2])
