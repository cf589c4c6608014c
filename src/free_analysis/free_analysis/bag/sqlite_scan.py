"""One rosbag2 sqlite3 (``.db3``) file: SQL reading (apsw when available) and, for a
damaged file, the page-level salvage of :mod:`free_analysis.bag.salvage`.  No rclpy."""
from __future__ import annotations

import sqlite3
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np

from free_analysis.bag.data import BagError, Conn
from free_analysis.bag.gather import Segment, as_u8
from free_analysis.bag.salvage import salvage_sqlite

try:  # apsw (a rosbags dependency) fetches rows about twice as fast as sqlite3
    import apsw as _apsw
    _DB_ERRORS: tuple = (sqlite3.Error, _apsw.Error)
except ImportError:  # pragma: no cover
    _apsw = None
    _DB_ERRORS = (sqlite3.Error,)

# a message row as rosbag2 writes it; a damaged file (a flipped bit in a record header) can
# hold a NULL, a text or a negative number there: such rows are skipped and counted
_VALID_ROW = ("typeof(topic_id) = 'integer' AND typeof(timestamp) = 'integer' AND timestamp >= 0 "
              "AND typeof(data) = 'blob'")


def _connect(path: Path, readonly: bool):
    if _apsw is not None:
        flags = _apsw.SQLITE_OPEN_READONLY if readonly else _apsw.SQLITE_OPEN_READWRITE
        return _apsw.Connection(str(path), flags=flags)
    return sqlite3.connect(f'file:{path}?mode={"ro" if readonly else "rw"}', uri=True)


class SqliteScan:
    """One .db3 file: normal SQL reading, or page-level salvage when the file is damaged."""

    def __init__(self, path: Path, check: bool = False):
        self.path = Path(path)
        self.check = check     # run sqlite's integrity check first (recover: a flipped bit reads "fine")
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
            self._check()
        except (*_DB_ERRORS, ValueError, TypeError):   # ValueError: text that is not UTF-8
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
            self._check()
        except (*_DB_ERRORS, OSError, ValueError, TypeError) as exc:
            self._salvage(exc)

    def _check(self):
        """With ``check``: sqlite has no checksums, so a flipped bit in a b-tree page reads as
        other (wrong) rows; its integrity check finds that, and the page salvage takes over."""
        if self.check:
            res = [str(r[0]) for r in self.db.execute('PRAGMA integrity_check(3)')]
            if res != ['ok']:
                raise sqlite3.DatabaseError(f'integrity check: {res[0].splitlines()[-1][:120]}')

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
                                        "FROM message_definitions WHERE typeof(topic_type) = 'text'"):
                defs[t] = (enc, d)
        qcol = 'offered_qos_profiles' if 'offered_qos_profiles' in cols else "''"
        chans = {}
        for cid, name, typ, fmt, qos in db.execute(
                f'SELECT id, name, type, serialization_format, {qcol} FROM topics '
                "WHERE typeof(id) = 'integer' AND typeof(name) = 'text' AND typeof(type) = 'text'"):
            enc, d = defs.get(typ, ('', ''))
            chans[int(cid)] = Conn(int(cid), name, typ, enc, d, fmt, qos or '')
        self.channels = chans

    def counts(self) -> dict:
        if self.rows is None:
            try:
                out, bad = {}, 0
                for t, c in self.db.execute(f'SELECT CASE WHEN {_VALID_ROW} THEN topic_id END AS t, count(*) '
                                            'FROM messages GROUP BY t'):
                    if t is None:
                        bad += int(c)
                    else:
                        out[int(t)] = int(c)
                if bad and not any('damaged message rows' in w for w in self.warnings):
                    self.truncated = True
                    self.warnings.append(f'{self.path.name}: {bad} damaged message rows (NULL, text or negative '
                                         'topic id / timestamp / data); skipped')
                return out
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
                                       f'WHERE topic_id IN ({ids}) AND {_VALID_ROW} ORDER BY id').fetchall()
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
        buf = as_u8(b''.join(datas))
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
            where = f'topic_id IN ({ids}) AND id >= {a} AND id < {b} AND {_VALID_ROW}'
            meta = np.fromiter(self.db.execute(f'SELECT topic_id, timestamp, length(data) FROM messages '
                                               f'WHERE {where} ORDER BY id'), dtype=dt)
            if meta.size == 0:
                continue
            (blob,) = self.db.execute(f"SELECT CAST(group_concat(data, x'' ORDER BY id) AS BLOB) FROM messages "
                                      f'WHERE {where}').fetchone()
            if blob is None or len(blob) != int(meta['ln'].sum()):
                raise ValueError('group_concat result does not match the row lengths')
            out.append(self._batch(as_u8(blob), meta['tid'].copy(), meta['ts'].copy(), meta['ln'].copy()))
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
