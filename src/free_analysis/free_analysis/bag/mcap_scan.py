"""Index of one MCAP file (https://mcap.dev/spec) through ``mmap``, without the ``mcap`` reader.

Complete files: the summary section (schemas, channels, chunk indexes, MessageIndex
records read as numpy arrays).  Files without summary (killed recorder, truncated or
corrupt): a linear walk over the records, salvaging the complete messages of a torn last
chunk.  Record opcodes come from the ``mcap`` package (:class:`mcap.opcode.Opcode`).
"""
from __future__ import annotations

import mmap
import os
import struct
import zlib
from pathlib import Path
from typing import Iterator

import numpy as np
from mcap.opcode import Opcode

from free_analysis.bag.data import BagError, Conn
from free_analysis.bag.gather import Segment, as_u8, gather_u16, gather_u64

MCAP_MAGIC = b'\x89MCAP0\r\n'
_U64 = struct.Struct('<Q')
_U32 = struct.Struct('<I')
_U16 = struct.Struct('<H')
_MSG_HDR = struct.Struct('<HIQQ')      # channel id, sequence, log time, publish time
_CHUNK_HDR = struct.Struct('<QQQI')    # start, end, uncompressed size, crc
_MAX_OPCODE = max(Opcode)             # DATA_END; higher (and 0) is not a record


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
        self.closed = False                      # the writer finished the file (footer / data end seen)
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
        self.buf = as_u8(self.mm)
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
        if self.mm[foot] != Opcode.FOOTER:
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
                if op == Opcode.SCHEMA:
                    self._schema(self.mm, a)
                elif op == Opcode.CHANNEL:
                    self._channel(self.mm, a)
                elif op == Opcode.CHUNK_INDEX:
                    chunk_idx.append(a)
                elif op == Opcode.METADATA_INDEX:
                    meta_idx.append(_U64.unpack_from(self.mm, a)[0])
                off = end
            for a in chunk_idx:
                _, _, coff, _ = struct.unpack_from('<QQQQ', self.mm, a)
                (mlen,) = _U32.unpack_from(self.mm, a + 32)
                offs = dict(struct.iter_unpack('<HQ', self.mm[a + 36:a + 36 + mlen])) if mlen else {}
                r = self._rec(coff)
                if r is None or r[0] != Opcode.CHUNK:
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
                if rr is not None and rr[0] == Opcode.METADATA:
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
        self.closed = True
        self.good_end = summary_start
        return True

    def _msg_index(self, off: int):
        r = self._rec(off)
        if r is None or r[0] != Opcode.MESSAGE_INDEX:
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
        if r is None or r[0] != Opcode.HEADER:
            raise BagError(f'{self.path}: MCAP header record missing or truncated')
        off = r[2]
        self.good_end = off
        last_chunk = None
        while off < self.size:
            op0 = self.mm[off]
            if op0 == 0 or op0 > _MAX_OPCODE:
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
                if op == Opcode.CHUNK:
                    c = self._chunk_header(off, a, end)
                    self.chunks.append(c)
                    last_chunk = c
                    self._scan_chunk_meta(c)
                elif op == Opcode.MESSAGE_INDEX:
                    if last_chunk is not None:
                        (cid,) = _U16.unpack_from(mv, a)
                        ix = self._msg_index(off)
                        if ix is not None:
                            last_chunk.index[cid] = ix
                elif op == Opcode.MESSAGE:
                    cid, _, lt, _ = _MSG_HDR.unpack_from(mv, a)
                    self.toplevel.setdefault(cid, []).append((lt, a + 22, end - a - 22))
                elif op == Opcode.SCHEMA:
                    self._schema(mv, a)
                elif op == Opcode.CHANNEL:
                    self._channel(mv, a)
                elif op == Opcode.METADATA:
                    self._metadata_rec(mv, a, end)
                elif op == Opcode.DATA_END:       # the summary follows
                    self.good_end = end
                    self.closed = True
                    break
                elif op == Opcode.FOOTER:
                    self.closed = True
                    break
                elif op == 0 or op > _MAX_OPCODE:
                    self.warnings.append(f'{self.path.name}: corrupt record (opcode {op:#x}) at byte {off}; '
                                         'data after it ignored')
                    self.truncated = True
                    break
            except (struct.error, ValueError, UnicodeDecodeError) as exc:
                self.warnings.append(f'{self.path.name}: corrupt record at byte {off} ({exc}); '
                                     'data after it ignored')
                self.truncated = True
                if op == Opcode.CHUNK and self.chunks and self.chunks[-1].offset == off:
                    self.chunks.pop()
                break
            off = end
            self.good_end = off

    def _truncated_at(self, off: int, last_chunk):
        self.truncated = True
        self.warnings.append(f'{self.path.name}: file ends inside a record at byte {off} of {self.size} '
                             '(recorder killed?); data up to there is used -- `./free recover` repairs the bag')
        if off + 9 > self.size or self.mm[off] != Opcode.CHUNK:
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
            if op == Opcode.MESSAGE:
                if out is not None and ln >= 22:
                    cid, _, lt, _ = _MSG_HDR.unpack_from(mv, b)
                    out.append((cid, lt, b + 22, ln - 22))
            elif op == Opcode.SCHEMA and meta:
                self._schema(mv, b)
            elif op == Opcode.CHANNEL and meta:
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
            if r is None or r[0] != Opcode.MESSAGE_INDEX:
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
                lens = gather_u64(buf, base + offs + 1) if offs.size else offs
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
            self.truncated = True
            c.complete = False
            return None
        if c.crc and zlib.crc32(raw) != c.crc:
            self.warnings.append(f'{self.path.name}: chunk at byte {c.offset} fails its CRC; skipped')
            self.truncated = True
            c.complete = False
            return None
        return as_u8(raw), 0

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
                if not (np.all(buf[absoff] == Opcode.MESSAGE) and np.all(gather_u16(buf, absoff + 9) == cid)):
                    break
                out[cid] = absoff
            else:
                return buf, {cid: (o, gather_u64(buf, o + 15).astype(np.int64)) for cid, o in out.items()}
            out = {}
        # no (usable) index: walk the chunk records
        recs: list = []
        self._walk_records(memoryview(buf), base, base + c.usize, recs, meta=False)
        by: dict[int, list] = {}
        for cid, _lt, doff, _dlen in recs:
            if cid in wanted:
                by.setdefault(cid, []).append(doff - 31)
        return buf, {cid: (np.array(v, dtype=np.int64), gather_u64(buf, np.array(v, dtype=np.int64) + 15)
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
            sb = as_u8(raw)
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
    ln = gather_u64(buf, o + 1).astype(np.int64) - 22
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
