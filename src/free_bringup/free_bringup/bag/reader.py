"""Fast extraction of bench topics from rosbag2 bags into numpy arrays (no rclpy).

``read_bag(path, topics=None) -> BagData`` (a dict ``topic -> TopicData``) accepts a run
directory (containing ``bag/``), a rosbag2 bag directory, or a single ``.mcap`` / ``.db3``
file.  Each :class:`TopicData` has ``t`` (s, float64: ``header.stamp`` when the type has a
header and the stamps are set -- sim time in lockstep runs -- else the log time),
``log_time`` (ns), ``stamp`` (ns or None) and named numeric columns.

Why it is fast (vs. ``rosbags`` Reader + ``typestore.deserialize_cdr`` per message):

* MCAP is read through ``mmap`` with our own record scanner; message positions come from
  the chunks' MessageIndex records (vectorised), not from walking records in Python.
* CDR is decoded column-wise.  The layout of a message (field offsets) only depends on its
  variable-length parts (string lengths, sequence counts).  The layout is computed once
  from a sample message; all messages of the same size whose "signature" bytes (length
  fields, joint names) match the sample's share it, so each field of all those messages
  is one numpy gather.  Messages that do not match get their own layout; types this
  cannot express (sequences of structs, e.g. JointTrajectory) are decoded per message
  with the typestore.  The first message of every layout group is cross-checked against
  ``typestore.deserialize_cdr``.
* sqlite3 bags are read with one query; the blobs are joined and decoded the same way.

Damaged bags (killed recorder, truncated or corrupt file, missing ``metadata.yaml``) are
read as far as they go: the result carries ``warnings`` and ``truncated=True``; a bag with
nothing readable raises :class:`BagError` with a clear message (never a traceback).
``./free recover`` (free_bringup.bagtools) rewrites such a bag into a valid one.

Column names: a struct path joined by dots (``fluid_pressure``, ``orientation.x``,
``orientation_covariance`` (n×9)); for sensor_msgs/JointState one column per joint name:
``<name>`` (position), ``<name>.velocity``, ``<name>.effort``.
"""
from __future__ import annotations

import json
import mmap
import os
import sqlite3
import struct
import tempfile
import warnings as _warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np

from free_common.contract import channel_namespace

MCAP_MAGIC = b'\x89MCAP0\r\n'
_U64 = struct.Struct('<Q')
_U32 = struct.Struct('<I')
_U16 = struct.Struct('<H')
_MSG_HDR = struct.Struct('<HIQQ')      # channel id, sequence, log time, publish time
_CHUNK_HDR = struct.Struct('<QQQI')    # start, end, uncompressed size, crc
MAX_LAYOUTS_PER_SIZE = 32


class BagError(Exception):
    """A bag (or a path) that cannot be read; the message says why and what to do."""


# ---------------------------------------------------------------------------- results
@dataclass
class TopicData:
    topic: str
    msgtype: str
    t: np.ndarray                     # s, float64 (time base)
    log_time: np.ndarray              # ns, int64
    stamp: np.ndarray | None = None   # ns, int64 (header.stamp) or None
    columns: dict = field(default_factory=dict)
    strings: dict = field(default_factory=dict)   # constant string fields (frame_id, names, ...)
    messages: list | None = None      # typestore objects, only for types decoded per message
    time_source: str = 'log'          # 'header' or 'log'

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def __getitem__(self, key: str) -> np.ndarray:
        try:
            return self.columns[key]
        except KeyError:
            raise KeyError(f'{self.topic}: no column {key!r}; columns: {", ".join(self.columns)}') from None

    def __contains__(self, key) -> bool:
        return key in self.columns

    def get(self, key: str, default=None):
        return self.columns.get(key, default)


class BagData(dict):
    """``topic -> TopicData`` plus what is known about the bag as a whole."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.path: Path | None = None
        self.storage: str = ''
        self.custom_data: dict = {}
        self.meta: dict = {}              # parsed custom_data['free_bench'] (run metadata)
        self.warnings: list[str] = []
        self.truncated: bool = False
        self.connections: dict = {}       # topic -> msgtype (all topics in the bag)
        self.counts: dict = {}            # topic -> message count in the bag

    @property
    def namespace(self) -> str:
        ch = self.meta.get('channel', 0) if isinstance(self.meta, dict) else 0
        try:
            return channel_namespace(ch)
        except (TypeError, ValueError):
            return channel_namespace(0)

    def topic(self, name: str) -> TopicData | None:
        """Look a topic up by absolute name or name relative to the run's channel namespace."""
        if name in self:
            return self[name]
        full = f'{self.namespace}/{name.lstrip("/")}'
        return self.get(full)

    def start_time(self) -> float:
        """Earliest time-base value over all topics (s); 0.0 for an empty bag."""
        firsts = [td.t[0] for td in self.values() if len(td)]
        return float(min(firsts)) if firsts else 0.0


@dataclass
class Conn:
    id: int
    topic: str
    msgtype: str
    msgdef_encoding: str = ''
    msgdef: str = ''
    encoding: str = 'cdr'
    qos: str = ''
    count: int = 0


# ---------------------------------------------------------------------------- typestore
_TYPESTORE = None


def typestore():
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def _ensure_type(ts, conn: Conn) -> bool:
    """Make sure ``conn.msgtype`` is known to the typestore (register from the bag's schema)."""
    if conn.msgtype in ts.fielddefs:
        return True
    if not conn.msgdef:
        return False
    try:
        from rosbags.typesys import get_types_from_idl, get_types_from_msg
        if conn.msgdef_encoding in ('ros2idl', 'omgidl'):
            types = get_types_from_idl(conn.msgdef)
        else:
            types = get_types_from_msg(conn.msgdef, conn.msgtype)
        ts.register(types)
    except Exception:  # noqa: BLE001 - unknown/odd schema: caller reports
        return False
    return conn.msgtype in ts.fielddefs


# ---------------------------------------------------------------------------- paths
@dataclass
class BagRef:
    path: Path                  # bag directory (or the file's directory)
    storage: str                # 'mcap' | 'sqlite3'
    files: list                 # storage files, in order
    metadata: dict | None       # rosbag2_bagfile_information or None
    warnings: list


def find_bag(path) -> Path:
    """A run directory -> its ``bag/``; a bag dir or storage file -> itself."""
    p = Path(path).expanduser()
    if not p.exists():
        raise BagError(f'{p}: no such file or directory')
    if p.is_dir() and (p / 'bag').is_dir():
        return p / 'bag'
    return p


def resolve_bag(path) -> BagRef:
    p = find_bag(path)
    warns: list[str] = []
    if p.is_file():
        suffix = p.suffix.lower()
        if suffix == '.mcap':
            return BagRef(p.parent, 'mcap', [p], None, warns)
        if suffix == '.db3':
            return BagRef(p.parent, 'sqlite3', [p], None, warns)
        if p.name == 'metadata.yaml':
            return resolve_bag(p.parent)
        raise BagError(f'{p}: not a bag (expected a bag directory, a .mcap or a .db3 file)')
    meta = None
    mpath = p / 'metadata.yaml'
    if mpath.is_file():
        try:
            import yaml
            doc = yaml.load(mpath.read_text(encoding='utf-8'),
                            Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader)) or {}
            meta = doc.get('rosbag2_bagfile_information') if isinstance(doc, dict) else None
            if not isinstance(meta, dict):
                warns.append(f'{mpath}: no rosbag2_bagfile_information; scanning the storage files')
                meta = None
        except Exception as exc:  # noqa: BLE001 - any YAML problem: scan the files instead
            warns.append(f'{mpath} unreadable ({exc.__class__.__name__}); scanning the storage files')
            meta = None
    files: list[Path] = []
    storage = ''
    if meta is not None:
        storage = str(meta.get('storage_identifier', '') or '')
        for rel in meta.get('relative_file_paths', []) or []:
            f = p / Path(str(rel)).name
            if f.exists():
                files.append(f)
            elif f.with_suffix(f.suffix + '.zstd').exists():
                files.append(f.with_suffix(f.suffix + '.zstd'))
            else:
                warns.append(f'storage file {f.name} listed in metadata.yaml is missing')
    if not files:
        mc = sorted(p.glob('*.mcap')) + sorted(p.glob('*.mcap.zstd'))
        db = sorted(p.glob('*.db3')) + sorted(p.glob('*.db3.zstd'))
        if mc and not db:
            files, storage = mc, 'mcap'
        elif db and not mc:
            files, storage = db, 'sqlite3'
        elif mc and db:
            raise BagError(f'{p}: both .mcap and .db3 files and no usable metadata.yaml; pass one file')
        else:
            raise BagError(f'{p}: no bag here (no metadata.yaml, .mcap or .db3 file)')
        if meta is None:
            warns.append(f'{p}: metadata.yaml missing -- the recorder did not close the bag '
                         f'(killed?); run `./free recover {p}` to repair it')
    if storage not in ('mcap', 'sqlite3'):
        storage = 'mcap' if files[0].name.endswith(('.mcap', '.mcap.zstd')) else 'sqlite3'
    return BagRef(p, storage, files, meta, warns)


def _custom_from_metadata(meta: dict | None) -> dict:
    if not meta:
        return {}
    cd = meta.get('custom_data') or {}
    return dict(cd) if isinstance(cd, dict) else {}


def parse_run_meta(custom: dict) -> dict:
    raw = custom.get('free_bench')
    if raw is None:
        return {}
    if isinstance(raw, dict):
        return raw
    try:
        v = json.loads(raw)
        return v if isinstance(v, dict) else {'value': v}
    except (TypeError, ValueError):
        return {}


# ---------------------------------------------------------------------------- raw segments
@dataclass
class Segment:
    """Messages of one connection in one buffer: data at buf[st[i]:st[i]+ln[i]]."""
    buf: object            # np.uint8 array (view of mmap / decompressed chunk / joined blobs)
    st: np.ndarray         # int64
    ln: np.ndarray         # int64
    lt: np.ndarray         # int64 log times (ns)


def _as_u8(b) -> np.ndarray:
    return np.frombuffer(b, dtype=np.uint8)


def _decompress(data, compression: str, size: int, partial: bool = False) -> bytes:
    if compression == '':
        return bytes(data) if partial else data
    if compression == 'zstd':
        try:
            from compression import zstd  # type: ignore[import-not-found]  # py3.14
        except ImportError:
            from backports import zstd
        if partial:
            d = zstd.ZstdDecompressor()
            try:
                return d.decompress(bytes(data))
            except Exception:  # noqa: BLE001
                return b''
        return zstd.decompress(bytes(data))
    if compression == 'lz4':
        import lz4.frame
        if partial:
            d = lz4.frame.LZ4FrameDecompressor()
            try:
                return d.decompress(bytes(data))
            except Exception:  # noqa: BLE001
                return b''
        return lz4.frame.decompress(bytes(data))
    raise BagError(f'unsupported MCAP chunk compression {compression!r}')


class _Chunk:
    __slots__ = ('offset', 'end', 'start_time', 'end_time', 'compression', 'data_off', 'csize', 'usize',
                 'crc', 'index', 'complete')

    def __init__(self):
        self.index = {}          # channel id -> np.ndarray (n, 2) u64 [log_time, offset]
        self.complete = True


class McapScan:
    """Index of one MCAP file: schemas, channels, chunks, top-level messages, metadata records."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.warnings: list[str] = []
        self.truncated = False
        self.schemas: dict[int, tuple] = {}      # id -> (name, encoding, data)
        self.channels: dict[int, Conn] = {}
        self.chunks: list[_Chunk] = []
        self.toplevel: dict[int, list] = {}      # channel id -> [(log_time, data_off, data_len)]
        self.metadata: dict[str, dict] = {}      # metadata record name -> map
        self.salvaged: list = []                 # [(buffer bytes, [(cid, log, off, len)])]
        self.good_end = 0                        # end offset of the last complete data record
        self.summary_ok = False
        self._open()

    # -- file access
    def _open(self):
        try:
            fh = open(self.path, 'rb')
        except OSError as exc:
            raise BagError(f'cannot open {self.path}: {exc.strerror}') from None
        with fh:
            size = os.fstat(fh.fileno()).st_size
            if size == 0:
                raise BagError(f'{self.path} is empty (the recorder wrote nothing)')
            self.mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        self.size = size
        self.buf = _as_u8(self.mm)
        if self.mm[:8] != MCAP_MAGIC:
            raise BagError(f'{self.path} is not an MCAP file (bad magic)')
        if not self._read_summary():
            self._walk()

    def close(self):
        self.buf = None
        try:
            self.mm.close()
        except (BufferError, ValueError):
            pass

    # -- records
    def _rec(self, off: int):
        """(opcode, body_start, body_end) of the record at ``off`` or None if it runs past EOF."""
        if off + 9 > self.size:
            return None
        op = self.mm[off]
        (ln,) = _U64.unpack_from(self.mm, off + 1)
        end = off + 9 + ln
        if end > self.size:
            return None
        return op, off + 9, end

    def _schema(self, mv, a: int):
        (sid,) = _U16.unpack_from(mv, a)
        name, a = _str(mv, a + 2)
        enc, a = _str(mv, a)
        data, a = _str(mv, a)
        self.schemas[sid] = (name, enc, data)

    def _channel(self, mv, a: int):
        cid, sid = struct.unpack_from('<HH', mv, a)
        topic, a = _str(mv, a + 4)
        enc, a = _str(mv, a)
        (mlen,) = _U32.unpack_from(mv, a)
        meta = _strmap(mv, a + 4, a + 4 + mlen)
        name, senc, sdata = self.schemas.get(sid, ('', '', ''))
        self.channels[cid] = Conn(cid, topic, name, senc, sdata, enc, meta.get('offered_qos_profiles', ''))

    def _metadata_rec(self, mv, a: int, end: int):
        name, a = _str(mv, a)
        (mlen,) = _U32.unpack_from(mv, a)
        self.metadata[name] = _strmap(mv, a + 4, a + 4 + mlen)

    def _chunk_header(self, off: int, body: int, end: int) -> _Chunk:
        c = _Chunk()
        c.offset, c.end = off, end
        c.start_time, c.end_time, c.usize, c.crc = _CHUNK_HDR.unpack_from(self.mm, body)
        comp, a = _str(self.mm, body + 28)
        c.compression = comp
        (c.csize,) = _U64.unpack_from(self.mm, a)
        c.data_off = a + 8
        if c.data_off + c.csize > end:
            raise ValueError('chunk data exceeds its record')
        return c

    # -- summary path (complete files)
    def _read_summary(self) -> bool:
        if self.size < 8 + 9 + 37 or self.mm[self.size - 8:] != MCAP_MAGIC:
            return False
        foot = self.size - 8 - 29
        if self.mm[foot] != 0x02:
            return False
        summary_start, _, _ = struct.unpack_from('<QQI', self.mm, foot + 9)
        if not summary_start or not 8 < summary_start < foot:
            return False
        try:
            off = summary_start
            chunk_idx, meta_idx = [], []
            while off < foot:
                r = self._rec(off)
                if r is None:
                    raise ValueError('summary runs past the footer')
                op, a, end = r
                if op == 0x03:
                    self._schema(self.mm, a)
                elif op == 0x04:
                    self._channel(self.mm, a)
                elif op == 0x08:
                    chunk_idx.append(a)
                elif op == 0x0D:
                    meta_idx.append(_U64.unpack_from(self.mm, a)[0])
                off = end
            for a in chunk_idx:
                _, _, coff, _ = struct.unpack_from('<QQQQ', self.mm, a)
                (mlen,) = _U32.unpack_from(self.mm, a + 32)
                offs = dict(struct.iter_unpack('<HQ', self.mm[a + 36:a + 36 + mlen])) if mlen else {}
                r = self._rec(coff)
                if r is None or r[0] != 0x06:
                    raise ValueError('chunk index points to no chunk')
                c = self._chunk_header(coff, r[1], r[2])
                for cid, moff in offs.items():
                    ix = self._msg_index(moff)
                    if ix is None:
                        raise ValueError('bad message index')
                    c.index[cid] = ix
                self.chunks.append(c)
            for moff in meta_idx:  # metadata records (rosbag2 custom_data)
                rr = self._rec(moff)
                if rr is not None and rr[0] == 0x0C:
                    self._metadata_rec(self.mm, rr[1], rr[2])
            if not self.channels:  # schemas/channels only inside chunks: walk instead
                raise ValueError('no channels in summary')
            if not chunk_idx:      # unchunked file: messages are top-level records, walk them
                raise ValueError('no chunk index')
        except (struct.error, ValueError, UnicodeDecodeError, IndexError):
            self.schemas.clear()
            self.channels.clear()
            self.chunks.clear()
            self.metadata.clear()
            return False
        self.summary_ok = True
        self.good_end = summary_start
        return True

    def _msg_index(self, off: int):
        r = self._rec(off)
        if r is None or r[0] != 0x07:
            return None
        a = r[1]
        (n,) = _U32.unpack_from(self.mm, a + 2)
        if a + 6 + n > r[2]:
            return None
        return np.frombuffer(self.mm, dtype='<u8', count=n // 8, offset=a + 6).reshape(-1, 2)

    # -- linear walk (files without summary: killed recorder, truncated, ...)
    def _walk(self):
        mv = self.mm
        off = 8
        r = self._rec(off)
        if r is None or r[0] != 0x01:
            raise BagError(f'{self.path}: MCAP header record missing or truncated')
        off = r[2]
        self.good_end = off
        last_chunk = None
        while off < self.size:
            op0 = self.mm[off]
            if op0 == 0 or op0 > 0x0F:
                self.warnings.append(f'{self.path.name}: corrupt record (opcode {op0:#x}) at byte {off} of '
                                     f'{self.size}; data after it ignored')
                self.truncated = True
                break
            r = self._rec(off)
            if r is None:
                self._truncated_at(off, last_chunk)
                break
            op, a, end = r
            try:
                if op == 0x06:
                    c = self._chunk_header(off, a, end)
                    self.chunks.append(c)
                    last_chunk = c
                    self._scan_chunk_meta(c)
                elif op == 0x07:
                    if last_chunk is not None:
                        (cid,) = _U16.unpack_from(mv, a)
                        ix = self._msg_index(off)
                        if ix is not None:
                            last_chunk.index[cid] = ix
                elif op == 0x05:
                    cid, _, lt, _ = _MSG_HDR.unpack_from(mv, a)
                    self.toplevel.setdefault(cid, []).append((lt, a + 22, end - a - 22))
                elif op == 0x03:
                    self._schema(mv, a)
                elif op == 0x04:
                    self._channel(mv, a)
                elif op == 0x0C:
                    self._metadata_rec(mv, a, end)
                elif op == 0x0F:       # data end: the summary follows
                    self.good_end = end
                    break
                elif op in (0x02,):
                    break
                elif op == 0 or op > 0x0F:
                    self.warnings.append(f'{self.path.name}: corrupt record (opcode {op:#x}) at byte {off}; '
                                         'data after it ignored')
                    self.truncated = True
                    break
            except (struct.error, ValueError, UnicodeDecodeError) as exc:
                self.warnings.append(f'{self.path.name}: corrupt record at byte {off} ({exc}); '
                                     'data after it ignored')
                self.truncated = True
                if op == 0x06 and self.chunks and self.chunks[-1].offset == off:
                    self.chunks.pop()
                break
            off = end
            self.good_end = off

    def _truncated_at(self, off: int, last_chunk):
        self.truncated = True
        self.warnings.append(f'{self.path.name}: file ends inside a record at byte {off} of {self.size} '
                             '(recorder killed?); data up to there is used -- `./free recover` repairs the bag')
        if off + 9 > self.size or self.mm[off] != 0x06:
            return
        # a partially written chunk: salvage the complete message records in it
        body = off + 9
        try:
            if body + 28 + 4 > self.size:
                return
            _, _, usize, _ = _CHUNK_HDR.unpack_from(self.mm, body)
            comp, a = _str(self.mm, body + 28)
            if a + 8 > self.size:
                return
            data_off = a + 8
            raw = _decompress(self.mm[data_off:self.size], comp, usize, partial=True)
        except (struct.error, ValueError, UnicodeDecodeError, BagError):
            return
        recs = []
        self._walk_records(memoryview(raw), 0, len(raw), recs, meta=True)
        if recs:
            self.salvaged.append((raw, recs))
            self.warnings.append(f'{self.path.name}: salvaged {len(recs)} messages from the incomplete last chunk')

    def _walk_records(self, mv, a: int, end: int, out: list | None, meta: bool):
        """Walk records in mv[a:end]: schemas/channels always, messages into ``out``."""
        while a + 9 <= end:
            op = mv[a]
            (ln,) = _U64.unpack_from(mv, a + 1)
            b = a + 9
            e = b + ln
            if e > end:
                break
            if op == 0x05:
                if out is not None and ln >= 22:
                    cid, _, lt, _ = _MSG_HDR.unpack_from(mv, b)
                    out.append((cid, lt, b + 22, ln - 22))
            elif op == 0x03 and meta:
                self._schema(mv, b)
            elif op == 0x04 and meta:
                self._channel(mv, b)
            a = e

    def _scan_chunk_meta(self, c: _Chunk):
        """Find schema/channel records inside a chunk without walking every message.

        rosbags writes them into the chunk stream when a topic is added.  With the message
        index we only look at the gaps between message records; without it we walk.
        """
        # the index follows the chunk in the file; it is attached later in _walk, so look
        # ahead here for the MessageIndex records that directly follow this chunk
        off = c.end
        while off < self.size:
            r = self._rec(off)
            if r is None or r[0] != 0x07:
                break
            (cid,) = _U16.unpack_from(self.mm, r[1])
            ix = self._msg_index(off)
            if ix is not None:
                c.index[cid] = ix
            off = r[2]
        data = self._chunk_data(c)
        if data is None:
            return
        buf, base = data
        if c.index:
            offs = np.sort(np.concatenate([ix[:, 1] for ix in c.index.values()]).astype(np.int64))
            if offs.size and (offs[-1] >= c.usize or offs[0] < 0):
                c.index = {}
            else:
                lens = _gather_u64(buf, base + offs + 1) if offs.size else offs
                ends = offs + 9 + lens.astype(np.int64)
                starts = np.concatenate([[0], ends])
                nexts = np.concatenate([offs, [c.usize]])
                gaps = np.nonzero(nexts > starts)[0]
                mv = memoryview(buf)
                for g in gaps:
                    self._walk_records(mv, base + int(starts[g]), base + int(nexts[g]), None, meta=True)
                return
        self._walk_records(memoryview(buf), base, base + c.usize, None, meta=True)

    def _chunk_data(self, c: _Chunk):
        """(buffer, base offset) of the chunk's uncompressed records, or None (warned)."""
        if c.compression == '':
            return self.buf, c.data_off
        try:
            raw = _decompress(self.mm[c.data_off:c.data_off + c.csize], c.compression, c.usize)
        except Exception as exc:  # noqa: BLE001 - corrupt compressed data
            self.warnings.append(f'{self.path.name}: chunk at byte {c.offset} cannot be decompressed ({exc}); '
                                 'its messages are skipped')
            self.truncated = True
            c.complete = False
            return None
        if len(raw) != c.usize:
            self.warnings.append(f'{self.path.name}: chunk at byte {c.offset} has the wrong size; skipped')
            c.complete = False
            return None
        if c.crc and zlib.crc32(raw) != c.crc:
            self.warnings.append(f'{self.path.name}: chunk at byte {c.offset} fails its CRC; skipped')
            c.complete = False
            return None
        return _as_u8(raw), 0

    # -- message positions
    def chunk_messages(self, c: _Chunk, wanted: set):
        """{cid: (buf, rec_offsets int64 (absolute in buf), log_times)} for one chunk."""
        data = self._chunk_data(c)
        if data is None:
            return None, {}
        buf, base = data
        out = {}
        if c.index and all(isinstance(v, np.ndarray) for v in c.index.values()):
            for cid, ix in c.index.items():
                if cid not in wanted or not len(ix):
                    continue
                offs = ix[:, 1].astype(np.int64)
                order = np.argsort(offs, kind='stable')
                offs = offs[order]
                ok = (offs >= 0) & (offs + 31 <= c.usize)
                if not ok.all():
                    break
                absoff = base + offs
                if not (np.all(buf[absoff] == 0x05) and np.all(_gather_u16(buf, absoff + 9) == cid)):
                    break
                out[cid] = absoff
            else:
                return buf, {cid: (o, _gather_u64(buf, o + 15).astype(np.int64)) for cid, o in out.items()}
            out = {}
        # no (usable) index: walk the chunk records
        recs: list = []
        self._walk_records(memoryview(buf), base, base + c.usize, recs, meta=False)
        by: dict[int, list] = {}
        for cid, _lt, doff, _dlen in recs:
            if cid in wanted:
                by.setdefault(cid, []).append(doff - 31)
        return buf, {cid: (np.array(v, dtype=np.int64), _gather_u64(buf, np.array(v, dtype=np.int64) + 15)
                           .astype(np.int64)) for cid, v in by.items()}

    def counts(self) -> dict:
        n: dict[int, int] = {}
        for c in self.chunks:
            if c.index:
                for cid, ix in c.index.items():
                    n[cid] = n.get(cid, 0) + len(ix)
            else:
                _, msgs = self.chunk_messages(c, set(self.channels))
                for cid, (o, _) in msgs.items():
                    n[cid] = n.get(cid, 0) + len(o)
        for cid, v in self.toplevel.items():
            n[cid] = n.get(cid, 0) + len(v)
        for _, recs in self.salvaged:
            for cid, *_ in recs:
                n[cid] = n.get(cid, 0) + 1
        return n

    def segments(self, wanted: set, batch_bytes: int = 256 << 20) -> Iterator[dict]:
        """Yield batches {cid: Segment}; one batch for uncompressed files (the mmap)."""
        mm_parts: dict[int, list] = {}
        comp_bufs: list = []
        comp_parts: dict[int, list] = {}
        comp_size = 0

        def flush_comp():
            nonlocal comp_bufs, comp_parts, comp_size
            if not comp_bufs:
                return None
            big = np.concatenate(comp_bufs) if len(comp_bufs) > 1 else comp_bufs[0]
            batch = {cid: _segment(big, [p[0] for p in parts], [p[1] for p in parts])
                     for cid, parts in comp_parts.items()}
            comp_bufs, comp_parts, comp_size = [], {}, 0
            return batch

        for c in self.chunks:
            buf, msgs = self.chunk_messages(c, wanted)
            if not msgs:
                continue
            if buf is self.buf:
                for cid, (o, lt) in msgs.items():
                    mm_parts.setdefault(cid, []).append((o, lt))
            else:
                shift = comp_size
                comp_bufs.append(buf)
                comp_size += len(buf)
                for cid, (o, lt) in msgs.items():
                    comp_parts.setdefault(cid, []).append((o + shift, lt))
                if comp_size >= batch_bytes:
                    b = flush_comp()
                    if b:
                        yield b
        for cid, recs in self.toplevel.items():
            if cid in wanted and recs:
                arr = np.array(recs, dtype=np.int64)
                mm_parts.setdefault(cid, []).append((arr[:, 1] - 31, arr[:, 0]))
        if mm_parts:
            yield {cid: _segment(self.buf, [p[0] for p in parts], [p[1] for p in parts])
                   for cid, parts in mm_parts.items()}
        b = flush_comp()
        if b:
            yield b
        for raw, recs in self.salvaged:
            sb = _as_u8(raw)
            by: dict[int, list] = {}
            for cid, lt, doff, _dlen in recs:
                if cid in wanted:
                    by.setdefault(cid, []).append((doff - 31, lt))
            if by:
                yield {cid: _segment(sb, [np.array([x[0] for x in v], np.int64)],
                                     [np.array([x[1] for x in v], np.int64)]) for cid, v in by.items()}


def _segment(buf, rec_offs: list, lts: list) -> Segment:
    o = np.concatenate(rec_offs) if len(rec_offs) > 1 else rec_offs[0]
    lt = np.concatenate(lts) if len(lts) > 1 else lts[0]
    ln = _gather_u64(buf, o + 1).astype(np.int64) - 22
    return Segment(buf, o + 31, ln, lt)


def _str(mv, a: int):
    (n,) = _U32.unpack_from(mv, a)
    return bytes(mv[a + 4:a + 4 + n]).decode(), a + 4 + n


def _strmap(mv, a: int, end: int) -> dict:
    out = {}
    while a < end:
        k, a = _str(mv, a)
        v, a = _str(mv, a)
        out[k] = v
    return out


# ---------------------------------------------------------------------------- gathers
# A byte buffer seen as overlapping fixed-size items (stride 1 byte): item ``a`` is
# buf[a:a+k].  Fancy-indexing it copies whole k-byte items -- one vectorised memcpy per
# message, whatever the alignment -- which is the core of the fast path.
GATHER_BLOCK = 1 << 16


def _items(buf: np.ndarray, k: int) -> np.ndarray:
    return np.ndarray(shape=(max(len(buf) - k + 1, 0),), dtype=np.dtype(('V', k)), buffer=buf,
                      offset=0, strides=(1,))


def _gather(buf: np.ndarray, addr: np.ndarray, dtype: str) -> np.ndarray:
    """Values of ``dtype`` at byte addresses ``addr`` (any alignment), vectorised."""
    dt = np.dtype(dtype)
    addr = np.asarray(addr, dtype=np.int64)
    if addr.size == 0:
        return np.empty(addr.shape, dtype=dt)
    return _items(buf, dt.itemsize)[addr].view(dt)


def _gather_u64(buf, addr):
    return _gather(buf, addr, '<u8')


def _gather_u16(buf, addr):
    return _gather(buf, addr, '<u2')


def _gather_rows(buf: np.ndarray, st: np.ndarray, length: int) -> np.ndarray:
    """(n, length) uint8 copy of the messages starting at ``st`` (all of ``length`` bytes)."""
    if st.size == 0:
        return np.empty((0, length), np.uint8)
    return _items(buf, length)[st].view(np.uint8).reshape(st.size, length)


# ---------------------------------------------------------------------------- CDR layouts
_PRIM = {'bool': ('?', 1), 'byte': ('u1', 1), 'char': ('u1', 1), 'uint8': ('u1', 1), 'int8': ('i1', 1),
         'int16': ('<i2', 2), 'uint16': ('<u2', 2), 'int32': ('<i4', 4), 'uint32': ('<u4', 4),
         'int64': ('<i8', 8), 'uint64': ('<u8', 8), 'float32': ('<f4', 4), 'float64': ('<f8', 8)}


class _Unsupported(Exception):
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
        return np.dtype({'names': names, 'formats': formats, 'offsets': offsets, 'itemsize': length})


def compute_layout(ts, msgtype: str, data) -> Layout:
    """Walk one serialised message and record where everything is (raises _Unsupported)."""
    if bytes(data[:2]) not in (b'\x00\x01', b'\x00\x03'):
        raise _Unsupported('not little-endian CDR')
    lay = Layout()
    mv = memoryview(data)[4:]
    end = _walk(ts, msgtype, mv, 0, '', lay)
    if end > len(mv):
        raise _Unsupported('layout overruns message')
    return lay


def _align(pos: int, k: int) -> int:
    return (pos + k - 1) & ~(k - 1)


def _walk(ts, msgtype: str, mv, pos: int, prefix: str, lay: Layout) -> int:
    try:
        _, fields = ts.fielddefs[msgtype]
    except KeyError:
        raise _Unsupported(f'unknown type {msgtype}') from None
    for name, (ntype, desc) in fields:
        path = f'{prefix}{name}'
        if ntype == 1:         # BASE
            pos = _walk_base(desc[0], mv, pos, path, lay)
        elif ntype == 2:       # NAME (nested message)
            pos = _walk(ts, desc, mv, pos, path + '.', lay)
        elif ntype in (3, 4):  # ARRAY / SEQUENCE
            (sub_t, sub_d), n = desc
            if ntype == 4:
                pos = _align(pos, 4)
                if pos + 4 > len(mv):
                    raise _Unsupported('truncated')
                lay.sig_u32.append(pos)
                (n,) = _U32.unpack_from(mv, pos)
                pos += 4
            if sub_t == 1 and sub_d[0] in _PRIM:
                dt, k = _PRIM[sub_d[0]]
                if n:
                    pos = _align(pos, k)
                lay.prims.append((path, pos, dt, int(n)))
                pos += k * n
            elif sub_t == 1 and sub_d[0] == 'string':
                vals = []
                for _ in range(n):
                    pos = _align(pos, 4)
                    (ln,) = _U32.unpack_from(mv, pos)
                    lay.sig_u32.append(pos)
                    lay.sig_bytes.append((pos + 4, ln))
                    vals.append(bytes(mv[pos + 4:pos + 3 + ln]).decode(errors='replace'))
                    pos += 4 + ln
                lay.strings[path] = vals
            elif sub_t == 2 and ntype == 3:
                for i in range(n):
                    pos = _walk(ts, sub_d, mv, pos, f'{path}[{i}].', lay)
            else:
                raise _Unsupported(f'{path}: sequence of {sub_d}')
        else:
            raise _Unsupported(f'{path}: node type {ntype}')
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
            raise _Unsupported('truncated')
        (ln,) = _U32.unpack_from(mv, pos)
        lay.sig_u32.append(pos)
        if not path.endswith('frame_id'):
            lay.sig_bytes.append((pos + 4, ln))
        lay.strings[path] = bytes(mv[pos + 4:pos + 3 + ln]).decode(errors='replace')
        return pos + 4 + ln
    raise _Unsupported(f'{path}: {tname}')


# ---------------------------------------------------------------------------- decoding
@dataclass
class _Decoded:
    lt: np.ndarray
    cols: dict
    strings: dict
    messages: list | None = None


def _decode_segment(ts, conn: Conn, seg: Segment, warns: list, verify: bool) -> list:
    """Decode a segment into a list of _Decoded groups (each with its own row set)."""
    if seg.st.size == 0:
        return []
    ok = seg.ln >= 4
    if not ok.all():
        warns.append(f'{conn.topic}: {int((~ok).sum())} messages shorter than a CDR header skipped')
        seg = Segment(seg.buf, seg.st[ok], seg.ln[ok], seg.lt[ok])
    if not _ensure_type(ts, conn):
        warns.append(f'{conn.topic}: message type {conn.msgtype} unknown and no usable schema in the bag; skipped')
        return []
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
                    raise _Unsupported('too many layouts')
                lay = compute_layout(ts, conn.msgtype, sample)
            except (_Unsupported, struct.error, UnicodeDecodeError, IndexError):
                out.append(_decode_slow(ts, conn, seg, rows, warns))
                break
            dec, rest = _decode_group(seg, rows, L, lay, sample)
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
    items = _items(seg.buf, L)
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


def _finish_topic(conn: Conn, groups: list, warns: list) -> TopicData:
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


# ---------------------------------------------------------------------------- sqlite3
try:  # apsw (a rosbags dependency) fetches rows about twice as fast as sqlite3
    import apsw as _apsw
    _DB_ERRORS: tuple = (sqlite3.Error, _apsw.Error)
except ImportError:  # pragma: no cover
    _apsw = None
    _DB_ERRORS = (sqlite3.Error,)


def _connect(path: Path, readonly: bool):
    if _apsw is not None:
        flags = _apsw.SQLITE_OPEN_READONLY if readonly else _apsw.SQLITE_OPEN_READWRITE
        return _apsw.Connection(str(path), flags=flags)
    return sqlite3.connect(f'file:{path}?mode={"ro" if readonly else "rw"}', uri=True)


class SqliteScan:
    """One .db3 file: normal SQL reading, or page-level salvage when the file is damaged."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.warnings: list[str] = []
        self.truncated = False
        self.channels: dict[int, Conn] = {}
        self.rows = None       # salvage: list of (id, topic_id, timestamp, data)
        self.db = None
        self._tmp = None
        self._open()

    def _open(self):
        if not self.path.exists():
            raise BagError(f'{self.path}: no such file')
        if self.path.stat().st_size == 0:
            raise BagError(f'{self.path} is empty (the recorder wrote nothing)')
        side = [Path(str(self.path) + s) for s in ('-wal', '-journal')]
        if any(p.exists() and p.stat().st_size > 0 for p in side):
            self.warnings.append(f'{self.path.name}: left with a journal/WAL by a killed writer; '
                                 '`./free recover` makes the recovered state permanent')
            self._open_copy()
            return
        try:
            db = _connect(self.path, readonly=True)
            self.db = db
            self._load_topics(db)
        except _DB_ERRORS:
            self._close_db()
            self._open_copy()

    def _open_copy(self):
        """Open a private read-write copy (sqlite applies a hot journal / WAL on open)."""
        import shutil
        self._tmp = tempfile.TemporaryDirectory(prefix='free-bag-')
        dst = Path(self._tmp.name) / self.path.name
        try:
            shutil.copyfile(self.path, dst)
            for suffix in ('-wal', '-journal'):
                p = Path(str(self.path) + suffix)
                if p.exists():
                    shutil.copyfile(p, Path(str(dst) + suffix))
            self.db = _connect(dst, readonly=False)
            self._load_topics(self.db)
        except (*_DB_ERRORS, OSError) as exc:
            self._salvage(exc)

    def _salvage(self, exc):
        self.truncated = True
        self.warnings.append(f'{self.path.name}: database damaged ({exc}); salvaging the readable pages')
        self._close_db()
        salv = salvage_sqlite(self.path)
        self.rows = salv['messages']
        self.channels = dict(salv['topics'])
        if not self.channels:
            raise BagError(f'{self.path}: damaged sqlite3 bag without a readable topics table')

    def _load_topics(self, db):
        cols = [r[1] for r in db.execute('PRAGMA table_info(topics)')]
        if not cols:
            raise sqlite3.DatabaseError('no topics table')
        defs = {}
        if db.execute("SELECT name FROM sqlite_master WHERE name='message_definitions'").fetchone():
            for t, enc, d in db.execute('SELECT topic_type, encoding, encoded_message_definition '
                                        'FROM message_definitions'):
                defs[t] = (enc, d)
        qcol = 'offered_qos_profiles' if 'offered_qos_profiles' in cols else "''"
        chans = {}
        for cid, name, typ, fmt, qos in db.execute(
                f'SELECT id, name, type, serialization_format, {qcol} FROM topics'):
            enc, d = defs.get(typ, ('', ''))
            chans[int(cid)] = Conn(int(cid), name, typ, enc, d, fmt, qos or '')
        self.channels = chans

    def counts(self) -> dict:
        if self.rows is None:
            try:
                return {int(t): int(c) for t, c in
                        self.db.execute('SELECT topic_id, count(*) FROM messages GROUP BY topic_id')}
            except _DB_ERRORS as exc:
                self._salvage(exc)
        n: dict[int, int] = {}
        for _, tid, _, _ in self.rows:
            n[tid] = n.get(tid, 0) + 1
        return n

    def _rows(self, wanted: set) -> list:
        if self.rows is None:
            ids = ','.join(str(int(i)) for i in wanted) or '-1'
            try:
                return self.db.execute(f'SELECT id, topic_id, timestamp, data FROM messages '
                                       f'WHERE topic_id IN ({ids}) ORDER BY id').fetchall()
            except _DB_ERRORS as exc:
                self._salvage(exc)
        return [r for r in self.rows if r[1] in wanted]

    SQL_BATCH_ROWS = 200_000

    def segments(self, wanted: set) -> Iterator[dict]:
        if self.rows is None and _apsw is not None and isinstance(self.db, _apsw.Connection):
            try:
                batches = self._concat_batches(wanted)
            except (*_DB_ERRORS, ValueError) as exc:
                if isinstance(exc, ValueError):
                    batches = None          # unexpected result: use the row path
                else:
                    self._salvage(exc)
                    batches = None
            if batches is not None:
                yield from batches
                return
        rows = self._rows(wanted)
        if not rows:
            return
        from operator import itemgetter
        n = len(rows)
        tids = np.fromiter(map(itemgetter(1), rows), dtype=np.int64, count=n)
        lts = np.fromiter(map(itemgetter(2), rows), dtype=np.int64, count=n)
        datas = list(map(itemgetter(3), rows))
        del rows
        lens = np.fromiter(map(len, datas), dtype=np.int64, count=n)
        buf = _as_u8(b''.join(datas))
        del datas
        yield self._batch(buf, tids, lts, lens)

    @staticmethod
    def _batch(buf, tids, lts, lens) -> dict:
        st = np.zeros(len(lens), dtype=np.int64)
        np.cumsum(lens[:-1], out=st[1:])
        batch = {}
        for cid in np.unique(tids):
            m = tids == cid
            batch[int(cid)] = Segment(buf, st[m], lens[m], lts[m])
        return batch

    def _concat_batches(self, wanted: set) -> list:
        """Let SQLite join the blobs (group_concat ... ORDER BY id, SQLite >= 3.44): one bytes
        object and one numeric query per batch of rows instead of a Python tuple per message."""
        if tuple(int(x) for x in _apsw.sqlite_lib_version().split('.')[:2]) < (3, 44):
            return None
        ids = ','.join(str(int(i)) for i in wanted) or '-1'
        lo, hi = self.db.execute('SELECT min(id), max(id) FROM messages').fetchone()
        if lo is None:
            return []
        out = []
        dt = np.dtype([('tid', '<i8'), ('ts', '<i8'), ('ln', '<i8')])
        for a in range(int(lo), int(hi) + 1, self.SQL_BATCH_ROWS):
            b = a + self.SQL_BATCH_ROWS
            where = f'topic_id IN ({ids}) AND id >= {a} AND id < {b}'
            meta = np.fromiter(self.db.execute(f'SELECT topic_id, timestamp, length(data) FROM messages '
                                               f'WHERE {where} ORDER BY id'), dtype=dt)
            if meta.size == 0:
                continue
            (blob,) = self.db.execute(f"SELECT CAST(group_concat(data, x'' ORDER BY id) AS BLOB) FROM messages "
                                      f'WHERE {where}').fetchone()
            if blob is None or len(blob) != int(meta['ln'].sum()):
                raise ValueError('group_concat result does not match the row lengths')
            out.append(self._batch(_as_u8(blob), meta['tid'].copy(), meta['ts'].copy(), meta['ln'].copy()))
        return out

    def _close_db(self):
        if self.db is not None:
            try:
                self.db.close()
            except _DB_ERRORS:
                pass
            self.db = None

    def close(self):
        self._close_db()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


# -- sqlite page-level salvage (file format: https://www.sqlite.org/fileformat.html)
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


# ---------------------------------------------------------------------------- the reader
class BagReader:
    """Open a bag (dir, run dir or file) for fast reading; use as a context manager."""

    def __init__(self, path):
        self.ref = resolve_bag(path)
        self.path = self.ref.path
        self.storage = self.ref.storage
        self.warnings = list(self.ref.warnings)
        self.scans = []
        self._tmp_dirs: list = []
        try:
            for f in self.ref.files:
                f = self._maybe_decompress_file(f)
                self.scans.append(McapScan(f) if self.storage == 'mcap' else SqliteScan(f))
        except BagError:
            self.close()
            raise
        except (OSError, ValueError) as exc:
            self.close()
            raise BagError(f'{self.path}: cannot read bag ({exc})') from None
        for s in self.scans:
            self.warnings.extend(s.warnings)
        self.truncated = any(s.truncated for s in self.scans) or self.ref.metadata is None
        self.message_compression = (self.ref.metadata or {}).get('compression_mode', '') == 'message'
        # topic -> Conn (merged over files); per scan: cid -> topic
        self.connections: dict[str, Conn] = {}
        for s in self.scans:
            for c in s.channels.values():
                if c.topic not in self.connections:
                    self.connections[c.topic] = Conn(len(self.connections) + 1, c.topic, c.msgtype,
                                                     c.msgdef_encoding, c.msgdef, c.encoding, c.qos)
        self.custom_data = _custom_from_metadata(self.ref.metadata)
        if not self.custom_data:
            for s in self.scans:
                if isinstance(s, McapScan) and 'rosbag2' in s.metadata:
                    try:
                        import yaml
                        info = yaml.safe_load(s.metadata['rosbag2'].get('serialized_metadata', '')) or {}
                        self.custom_data = dict(info.get('custom_data') or {})
                    except Exception:  # noqa: BLE001
                        pass
        if not self.custom_data:
            self.custom_data = _custom_from_run_dir(self.path)
        self.meta = parse_run_meta(self.custom_data)
        self._counts = None

    def _maybe_decompress_file(self, f: Path) -> Path:
        if not f.name.endswith('.zstd'):
            return f
        try:
            from backports import zstd
        except ImportError:  # pragma: no cover
            from compression import zstd  # type: ignore[import-not-found]
        tmp = tempfile.TemporaryDirectory(prefix='free-bag-')
        self._tmp_dirs.append(tmp)
        dst = Path(tmp.name) / f.name[:-5]
        with open(f, 'rb') as src, zstd.open(src, 'rb') as zin, open(dst, 'wb') as out:
            import shutil
            shutil.copyfileobj(zin, out)
        return dst

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self):
        for s in self.scans:
            s.close()
        self.scans = []
        for d in self._tmp_dirs:
            d.cleanup()
        self._tmp_dirs = []

    def counts(self) -> dict:
        if self._counts is None:
            n: dict[str, int] = {}
            for s in self.scans:
                for cid, k in s.counts().items():
                    c = s.channels.get(cid)
                    if c is not None:
                        n[c.topic] = n.get(c.topic, 0) + k
            self._counts = n
        return dict(self._counts)

    def _segments(self, topics: Iterable[str]):
        """Yield (topic, Segment) over all files and batches."""
        want = set(topics)
        for s in self.scans:
            cids = {cid for cid, c in s.channels.items() if c.topic in want}
            if not cids:
                continue
            for batch in s.segments(cids):
                for cid, seg in batch.items():
                    seg = self._uncompress_messages(seg) if self.message_compression else seg
                    yield s.channels[cid].topic, seg

    def _uncompress_messages(self, seg: Segment) -> Segment:
        try:
            from backports import zstd
        except ImportError:  # pragma: no cover
            from compression import zstd  # type: ignore[import-not-found]
        datas = [zstd.decompress(bytes(seg.buf[int(s):int(s) + int(n)])) for s, n in zip(seg.st, seg.ln)]
        lens = np.array([len(d) for d in datas], dtype=np.int64)
        st = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
        return Segment(_as_u8(b''.join(datas)), st, lens, seg.lt)

    def select(self, topics=None, namespace: str | None = None) -> list[str]:
        """Resolve a topic selection: None -> all; names relative to the run namespace allowed."""
        if topics is None:
            return list(self.connections)
        ns = namespace or channel_namespace(self.meta.get('channel', 0) or 0)
        out = []
        for t in topics:
            if t in self.connections:
                out.append(t)
            elif f'{ns}/{t.lstrip("/")}' in self.connections:
                out.append(f'{ns}/{t.lstrip("/")}')
        return out

    def read(self, topics=None, verify: bool = True) -> BagData:
        names = self.select(topics)
        ts = typestore()
        warns: list[str] = []
        groups: dict[str, list] = {t: [] for t in names}
        for topic, seg in self._segments(names):
            groups[topic].extend(_decode_segment(ts, self.connections[topic], seg, warns, verify))
        out = BagData()
        out.path = self.path
        out.storage = self.storage
        out.custom_data = self.custom_data
        out.meta = self.meta
        out.truncated = self.truncated
        out.connections = {t: c.msgtype for t, c in self.connections.items()}
        for t in names:
            out[t] = _finish_topic(self.connections[t], groups[t], warns)
        out.warnings = self.warnings + _dedup(warns)
        out.counts = {t: len(out[t]) for t in names}
        if not any(len(td) for td in out.values()) and self.truncated and names:
            raise BagError(f'{self.path}: no readable messages (' + '; '.join(out.warnings[-3:]) + ')')
        return out

    def iter_raw(self, topics=None) -> Iterator[tuple]:
        """(log_time_ns, topic, msgtype, bytes) in log-time order (per batch; batches are in file order)."""
        names = self.select(topics)
        for s in self.scans:
            cids = {cid for cid, c in s.channels.items() if c.topic in set(names)}
            if not cids:
                continue
            for batch in s.segments(cids):
                items = []
                for cid, seg in batch.items():
                    seg = self._uncompress_messages(seg) if self.message_compression else seg
                    items.append((cid, seg))
                if not items:
                    continue
                lt = np.concatenate([seg.lt for _, seg in items])
                which = np.concatenate([np.full(seg.lt.size, k) for k, (_, seg) in enumerate(items)])
                pos = np.concatenate([np.arange(seg.lt.size) for _, seg in items])
                order = np.argsort(lt, kind='stable')
                for i in order:
                    k = int(which[i])
                    cid, seg = items[k]
                    j = int(pos[i])
                    c = s.channels[cid]
                    a = int(seg.st[j])
                    yield int(seg.lt[j]), c.topic, c.msgtype, bytes(seg.buf[a:a + int(seg.ln[j])])


def _custom_from_run_dir(bag_path: Path) -> dict:
    """Killed recorder: the run directory's run.yaml still has the run metadata."""
    for cand in (bag_path.parent / 'run.yaml', bag_path / 'run.yaml'):
        if cand.is_file():
            try:
                import yaml
                doc = yaml.safe_load(cand.read_text()) or {}
                meta = doc.get('metadata')
                if isinstance(meta, dict):
                    return {'free_bench': json.dumps(meta, default=str)}
            except Exception:  # noqa: BLE001
                return {}
    return {}


def _dedup(items: list) -> list:
    seen, out = set(), []
    for x in items:
        if x not in seen:
            seen.add(x)
            out.append(x)
    return out


def read_bag(path, topics: Sequence[str] | None = None, verify: bool = True) -> BagData:
    """Read ``topics`` (None = all; names may be relative to the run's namespace) into arrays."""
    with BagReader(path) as r:
        return r.read(topics, verify=verify)


read_topics = read_bag


# ---------------------------------------------------------------------------- signals
def quaternion_yaw(w, x, y, z) -> np.ndarray:
    """Rotation about z (rad) of unit quaternions, unwrapped (bench IMU convention)."""
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.unwrap(yaw) if yaw.size else yaw


def rotation_signal(bag: BagData, prefer: Sequence[str] = ('rotation', 'sim/state', 'imu/data')):
    """(t, φ, source) of the FREE rotation: the controller's ``rotation`` topic, else the
    simulator's ground truth, else the IMU quaternion (relative to its first sample)."""
    for src in prefer:
        td = bag.topic(src)
        if td is None or not len(td):
            continue
        if src == 'imu/data':
            if 'orientation.w' not in td:
                continue
            phi = quaternion_yaw(td['orientation.w'], td['orientation.x'], td['orientation.y'],
                                 td['orientation.z'])
            return td.t, phi - phi[0], bag.namespace + '/imu/data'
        if 'rotation' in td:
            return td.t, td['rotation'], td.topic
    return None


def extension_signal(bag: BagData, prefer: Sequence[str] = ('extension', 'sim/state')):
    for src in prefer:
        td = bag.topic(src)
        if td is not None and len(td) and 'extension' in td:
            return td.t, td['extension'], td.topic
    return None


def pressure_signal(bag: BagData, which: str = 'pressure'):
    td = bag.topic(which)
    if td is None or not len(td) or 'fluid_pressure' not in td:
        return None
    return td.t, td['fluid_pressure'], td.topic


def warn_all(bag: BagData, stream=None):
    for w in bag.warnings:
        if stream is None:
            _warnings.warn(w, stacklevel=2)
        else:
            print(f'warning: {w}', file=stream)
