"""Segments of raw CDR messages -> named numpy columns (fast layout gathers, per-message
typestore fallback), merged per topic with its time base.  No rclpy."""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from free_analysis.bag.cdr_layout import Layout, UnsupportedLayout, compute_layout
from free_analysis.bag.data import Conn, TopicData
from free_analysis.bag.gather import GATHER_BLOCK, Segment, byte_items
from free_analysis.bag.types import ensure_type

MAX_LAYOUTS_PER_SIZE = 32


@dataclass
class _Decoded:
    lt: np.ndarray
    cols: dict
    strings: dict
    messages: list | None = None


# decoded per message (TopicData.messages): variable-size payloads such as recorded images
PER_MESSAGE_TYPES = {'sensor_msgs/msg/CompressedImage', 'sensor_msgs/msg/Image'}


def decode_segment(ts, conn: Conn, seg: Segment, warns: list, verify: bool) -> list:
    """Decode a segment into a list of _Decoded groups (each with its own row set)."""
    if seg.st.size == 0:
        return []
    ok = seg.ln >= 4
    if not ok.all():
        warns.append(f'{conn.topic}: {int((~ok).sum())} messages shorter than a CDR header skipped')
        seg = Segment(seg.buf, seg.st[ok], seg.ln[ok], seg.lt[ok])
    # a corrupt record length can point past its chunk / file: never read beyond the buffer
    inside = (seg.st >= 0) & (seg.st.astype(np.int64) + seg.ln.astype(np.int64) <= len(seg.buf))
    if not inside.all():
        warns.append(f'{conn.topic}: {int((~inside).sum())} messages overrun their record (corrupt lengths); skipped')
        seg = Segment(seg.buf, seg.st[inside], seg.ln[inside], seg.lt[inside])
        if seg.st.size == 0:
            return []
    if not ensure_type(ts, conn):
        warns.append(f'{conn.topic}: message type {conn.msgtype} unknown and no usable schema in the bag; skipped')
        return []
    if conn.msgtype in PER_MESSAGE_TYPES:   # payloads (images) are wanted, not columns
        return [_decode_slow(ts, conn, seg, np.arange(seg.st.size), warns)]
    out = []
    lengths = np.unique(seg.ln)
    all_rows = np.arange(seg.st.size)
    for L in lengths:
        L = int(L)
        rows = all_rows[seg.ln == L] if lengths.size > 1 else all_rows
        tries = 0
        while rows.size:
            tries += 1
            s0 = int(seg.st[rows[0]])
            sample = bytes(seg.buf[s0:s0 + L])
            try:
                if tries > MAX_LAYOUTS_PER_SIZE:
                    raise UnsupportedLayout('too many layouts')
                lay = compute_layout(ts, conn.msgtype, sample)
            except (UnsupportedLayout, struct.error, UnicodeDecodeError, IndexError):
                out.append(_decode_slow(ts, conn, seg, rows, warns))
                break
            try:
                dec, rest = _decode_group(seg, rows, L, lay, sample)
            except UnsupportedLayout:
                out.append(_decode_slow(ts, conn, seg, rows, warns))
                break
            if verify and not _verify(ts, conn, sample, dec):
                warns.append(f'{conn.topic}: fast decoder disagrees with the typestore; decoding per message')
                out.append(_decode_slow(ts, conn, seg, rows, warns))
                break
            out.append(dec)
            rows = rest
    return out


def _decode_group(seg: Segment, rows: np.ndarray, L: int, lay: Layout, sample: bytes):
    """Decode the rows whose signature matches ``sample``; return (decoded, other rows)."""
    sig_idx = lay.sig_index()
    sig_ref = np.frombuffer(sample, np.uint8)[sig_idx]
    sdt = lay.dtype(L)
    fields = [(f'f{i}', path, dt, n) for i, (path, _, dt, n) in enumerate(lay.prims)]
    items = byte_items(seg.buf, L)
    n = rows.size
    match = np.ones(n, dtype=bool)
    parts: dict = {path: [] for _, path, _, _ in fields}
    for i in range(0, n, GATHER_BLOCK):
        st = seg.st[rows[i:i + GATHER_BLOCK]]
        raw = items[st]
        if sig_idx.size:
            m = np.all(raw.view(np.uint8).reshape(st.size, L)[:, sig_idx] == sig_ref, axis=1)
            match[i:i + st.size] = m
            if not m.all():
                raw = raw[m]
        rec = raw.view(sdt)
        for fname, path, dt, cnt in fields:
            if cnt == 0:
                parts[path].append(np.empty((raw.size, 0), dtype=dt))
            else:
                parts[path].append(np.array(rec[fname]))
    cols = {path: (np.concatenate(p) if len(p) > 1 else p[0]) for path, p in parts.items()}
    mrows = rows[match] if not match.all() else rows
    return _Decoded(seg.lt[mrows], cols, dict(lay.strings)), rows[~match]


def _verify(ts, conn: Conn, sample: bytes, dec: _Decoded) -> bool:
    try:
        msg = ts.deserialize_cdr(sample, conn.msgtype)
    except Exception:  # noqa: BLE001
        return False
    for path, arr in dec.cols.items():
        v = _getpath(msg, path)
        a = arr[0]
        if isinstance(v, np.ndarray):
            if v.shape != np.shape(a) or not np.array_equal(v, a, equal_nan=v.dtype.kind == 'f'):
                return False
        elif isinstance(v, float) and isinstance(a, (np.floating, float)) and np.isnan(v) and np.isnan(a):
            continue
        elif v != a:
            return False
    return True


def _getpath(obj, path: str):
    for part in path.split('.'):
        if part.endswith(']'):
            name, idx = part[:-1].split('[')
            obj = getattr(obj, name)[int(idx)]
        else:
            obj = getattr(obj, part)
    return obj


def _decode_slow(ts, conn: Conn, seg: Segment, rows: np.ndarray, warns: list) -> _Decoded:
    """Per-message typestore decode; numeric scalars and fixed arrays become columns."""
    msgs, lts = [], []
    bad = 0
    buf = seg.buf
    for i in rows:
        s = int(seg.st[i])
        try:
            msgs.append(ts.deserialize_cdr(bytes(buf[s:s + int(seg.ln[i])]), conn.msgtype))
            lts.append(int(seg.lt[i]))
        except Exception:  # noqa: BLE001 - a corrupt message must not stop the read
            bad += 1
    if bad:
        warns.append(f'{conn.topic}: {bad} undecodable messages skipped')
    cols: dict = {}
    strings: dict = {}
    if msgs:
        flat = [_flatten(m) for m in msgs]
        keys = [k for k, v in flat[0][0].items()]
        for k in keys:
            vals = [f[0].get(k) for f in flat]
            try:
                arr = np.array(vals)
                if arr.dtype != object:
                    cols[k] = arr
            except (ValueError, TypeError):
                pass
        strings = flat[0][1]
    return _Decoded(np.array(lts, dtype=np.int64), cols, strings, msgs)


def _flatten(msg, prefix: str = ''):
    nums, strs = {}, {}
    fields = getattr(msg, '__dataclass_fields__', None)
    if fields is None:
        return nums, strs
    for name in fields:
        if name == '__msgtype__':
            continue
        v = getattr(msg, name)
        path = prefix + name
        if isinstance(v, (bool, int, float, np.number)):
            nums[path] = v
        elif isinstance(v, str):
            strs[path] = v
        elif isinstance(v, np.ndarray):
            nums[path] = v
        elif isinstance(v, list):
            if v and all(isinstance(x, str) for x in v):
                strs[path] = list(v)
        elif hasattr(v, '__dataclass_fields__'):
            n, s = _flatten(v, path + '.')
            nums.update(n)
            strs.update(s)
    return nums, strs


def finish_topic(conn: Conn, groups: list, warns: list) -> TopicData:
    """Merge decoded groups, sort by log time, derive the time base and named columns."""
    groups = [g for g in groups if g.lt.size]
    if not groups:
        return TopicData(conn.topic, conn.msgtype, np.zeros(0), np.zeros(0, np.int64), None, {}, {})
    is_js = conn.msgtype == 'sensor_msgs/msg/JointState'
    named = [_joint_columns(g) if is_js else g.cols for g in groups]
    lt = np.concatenate([g.lt for g in groups])
    n_total = lt.size
    keys: list = []
    for cols in named:
        for k in cols:
            if k not in keys:
                keys.append(k)
    merged = {}
    for k in keys:
        parts = []
        width = None
        for cols in named:
            a = cols.get(k)
            if a is not None and a.ndim == 2:
                width = max(width or 0, a.shape[1])
        for g, cols in zip(groups, named):
            a = cols.get(k)
            n = g.lt.size
            if a is None:
                a = np.full((n,) if width is None else (n, width), np.nan)
            elif width is not None and (a.ndim == 1 or a.shape[1] != width):
                b = np.full((n, width), np.nan)
                a2 = a if a.ndim == 2 else a[:, None]
                b[:, :a2.shape[1]] = a2
                a = b
            parts.append(a)
        try:
            merged[k] = np.concatenate(parts) if len(parts) > 1 else parts[0]
        except ValueError:
            warns.append(f'{conn.topic}: column {k} has inconsistent shapes; dropped')
    order = np.argsort(lt, kind='stable')
    sorted_ = not np.any(np.diff(order) < 0) if n_total > 1 else True
    if not sorted_:
        lt = lt[order]
        merged = {k: v[order] for k, v in merged.items()}
    messages = None
    if any(g.messages is not None for g in groups):
        msgs = []
        for g in groups:
            msgs.extend(g.messages if g.messages is not None else [None] * g.lt.size)
        messages = [msgs[i] for i in order] if not sorted_ else msgs
    strings = {}
    for g in groups:
        for k, v in g.strings.items():
            strings.setdefault(k, v)
    stamp = None
    sec = merged.pop('header.stamp.sec', None)
    nsec = merged.pop('header.stamp.nanosec', None)
    if sec is not None and nsec is not None and not np.isnan(np.asarray(sec, float)).any():
        stamp = sec.astype(np.int64) * 1_000_000_000 + nsec.astype(np.int64)
    if stamp is not None and np.any(stamp != 0):
        t = stamp * 1e-9
        src = 'header'
    else:
        t = lt * 1e-9
        src = 'log'
    return TopicData(conn.topic, conn.msgtype, t.astype(np.float64), lt, stamp, merged, strings, messages, src)


def _joint_columns(g: _Decoded) -> dict:
    cols = {}
    names = list(g.strings.get('name', []) or [])
    for k, v in g.cols.items():
        if k in ('position', 'velocity', 'effort') and v.ndim == 2:
            for i in range(v.shape[1]):
                jn = names[i] if i < len(names) else f'{k}[{i}]'
                cols[jn if k == 'position' else f'{jn}.{k}'] = v[:, i]
        else:
            cols[k] = v
    return cols
