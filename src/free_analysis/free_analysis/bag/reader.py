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
``./free recover`` (free_analysis.bag.tools) rewrites such a bag into a valid one.

Column names: a struct path joined by dots (``fluid_pressure``, ``orientation.x``,
``orientation_covariance`` (n×9)); for sensor_msgs/JointState one column per joint name:
``<name>`` (position), ``<name>.velocity``, ``<name>.effort``.
"""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np

from free_analysis.bag.columns import decode_segment, finish_topic
from free_analysis.bag.data import BagData, BagError, Conn
from free_analysis.bag.gather import Segment, as_u8
from free_analysis.bag.mcap_scan import McapScan
from free_analysis.bag.paths import (
    custom_from_metadata,
    custom_from_run_dir,
    missing_warning,
    parse_run_meta,
    resolve_bag,
)
from free_analysis.bag.sqlite_scan import SqliteScan
from free_analysis.bag.types import typestore
from free_common.contract import channel_namespace

NO_SCHEMA = 'no schema (schema id 0): message type unknown'

class BagReader:
    """Open a bag (dir, run dir or file) for fast reading; use as a context manager."""

    def __init__(self, path, check: bool = False):
        """``check``: run sqlite's integrity check on .db3 files (slow; ``./free recover``)."""
        self.ref = resolve_bag(path)
        self.path = self.ref.path
        self.storage = self.ref.storage
        self.warnings = list(self.ref.warnings)
        self.scans = []
        self._tmp_dirs: list = []
        try:
            for f in self.ref.files:
                f = self._maybe_decompress_file(f)
                self.scans.append(McapScan(f) if self.storage == 'mcap' else SqliteScan(f, check=check))
        except BagError:
            self.close()
            raise
        except (OSError, ValueError) as exc:
            self.close()
            raise BagError(f'{self.path}: cannot read bag ({exc})') from None
        for s in self.scans:
            self.warnings.extend(s.warnings)
        whole = self._complete_without_metadata()   # first: it adds the missing/unfinished warning
        self.truncated = any(s.truncated for s in self.scans) or not whole
        self.message_compression = (self.ref.metadata or {}).get('compression_mode', '') == 'message'
        # topic -> Conn (merged over files); per scan: cid -> topic
        self.connections: dict[str, Conn] = {}
        for s in self.scans:
            for c in s.channels.values():
                if c.topic not in self.connections:
                    self.connections[c.topic] = Conn(len(self.connections) + 1, c.topic, c.msgtype,
                                                     c.msgdef_encoding, c.msgdef, c.encoding, c.qos)
        encs = sorted({c.encoding for c in self.connections.values()} - {'cdr', ''})
        if self.connections and all(c.encoding not in ('cdr', '') for c in self.connections.values()):
            self.close()
            where = self.ref.files[0] if len(self.ref.files) == 1 else self.path
            raise BagError(f'{where}: unsupported message encoding {", ".join(map(repr, encs))} '
                           '(the bench tools read ROS 2 CDR messages only)')
        self.custom_data = custom_from_metadata(self.ref.metadata)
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
            self.custom_data = custom_from_run_dir(self.path)
        self.meta = parse_run_meta(self.custom_data)
        self._counts = None

    def _complete_without_metadata(self) -> bool:
        """Whether the bag is whole although it has no usable metadata.yaml (adds the warning
        that says why not when it is not)."""
        ref = self.ref
        if ref.metadata is not None:
            return True
        scan = self.scans[0] if len(self.scans) == 1 else None
        if isinstance(scan, McapScan) and scan.closed and not scan.truncated:
            return True      # its writer finished the file (footer): e.g. the mcap Writer, no rosbag2 dir
        if ref.metadata_state == 'standalone':
            if isinstance(scan, SqliteScan):
                return True  # a .db3 given alone: as consistent as its last commit (damage: scan.truncated)
            if not scan.truncated:
                self.warnings.append(f'{ref.files[0]}: no MCAP footer -- the writer did not finish the file '
                                     f'(killed?); run `./free recover {ref.path}` to repair it')
            return False
        if ref.metadata_state == 'missing':
            self.warnings.append(missing_warning(ref.path))
        return False         # malformed: its warning is already there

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
        return Segment(as_u8(b''.join(datas)), st, lens, seg.lt)

    def not_ros(self) -> dict:
        """Channels that cannot be read as ROS 2 messages: a message encoding other than CDR
        (e.g. an MCAP's ``json`` channel) -> "message encoding 'json', schema 'jsonschema'",
        or no schema (MCAP schema id 0: the message type is unknown) -> "no schema ..."."""
        out = {}
        for t, c in self.connections.items():
            if c.encoding not in ('cdr', ''):
                out[t] = f'message encoding {c.encoding!r}' + (f', schema {c.msgdef_encoding!r}'
                                                              if c.msgdef_encoding else '')
            elif not c.msgtype:
                out[t] = NO_SCHEMA
        return out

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
        foreign = self.not_ros()
        for t in [t for t in names if t in foreign]:
            warns.append(f'{t}: not readable as ROS 2 messages ({foreign[t]}); skipped')
            names.remove(t)
        groups: dict[str, list] = {t: [] for t in names}
        for topic, seg in self._segments(names):
            groups[topic].extend(decode_segment(ts, self.connections[topic], seg, warns, verify))
        out = BagData()
        out.path = self.path
        out.storage = self.storage
        out.custom_data = self.custom_data
        out.meta = self.meta
        out.truncated = self.truncated
        out.connections = {t: c.msgtype for t, c in self.connections.items()}
        for t in names:
            out[t] = finish_topic(self.connections[t], groups[t], warns)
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
