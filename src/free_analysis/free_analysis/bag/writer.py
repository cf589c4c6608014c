"""rosbag2 writing with ``rosbags`` — shared by the recorder node and synthetic-bag tools.

No rclpy.  Adds to ``rosbags.rosbag2.Writer`` what the bench needs: connections created
on first use from a type name, run metadata in ``custom_data``, optional compression,
and ``flush()``, which closes the pending MCAP chunk and flushes the file (sqlite3:
commits) so a process killed afterwards leaves everything written so far readable after
``./free recover``.  ``fsync`` additionally protects against a power cut, at the price of
stalls of up to ~0.5 s on a busy disk.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Mapping

STORAGES = ('mcap', 'sqlite3')


class BagWriter:
    """Write raw CDR messages to a new rosbag2 bag at ``path`` (which must not exist).

    Usable as a context manager: a clean exit closes the bag (index + metadata.yaml), an
    exception aborts it.
    """

    def __init__(self, path, storage: str = 'mcap', metadata: Mapping | None = None,
                 custom_data: Mapping[str, str] | None = None, compress: bool = False,
                 fsync: bool = False, flush_every: int = 0):
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore
        plugins = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise ValueError(f'storage must be one of {STORAGES}, got {storage!r}')
        self.path = Path(path)
        self.storage = storage
        self.fsync = fsync
        self.flush_every = int(flush_every)
        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        self.writer = Writer(self.path, version=9, storage_plugin=plugins[storage])
        if compress:
            self.writer.set_compression(CompressionMode.STORAGE if storage == 'mcap' else CompressionMode.MESSAGE,
                                        CompressionFormat.ZSTD)
        if metadata is not None:
            self.writer.set_custom_data('free_bench', json.dumps(dict(metadata), default=float))
        for k, v in (custom_data or {}).items():
            self.writer.set_custom_data(k, v)
        self.connections = {}
        self.count = 0
        self._opened = False

    def open(self) -> 'BagWriter':
        if not self._opened:
            self.writer.open()
            self._opened = True
        return self

    def __enter__(self):
        return self.open()

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.writer.abort()
        return False

    def add_topic(self, topic: str, msgtype: str):
        if topic not in self.connections:
            self.connections[topic] = self.writer.add_connection(topic, msgtype, typestore=self.typestore)

    def add(self, topic: str, msgtype: str, t_ns: int, data: bytes):
        """Write one message, creating the topic's connection on first use."""
        self.open()
        if topic not in self.connections:
            self.add_topic(topic, msgtype)
        self.write(topic, t_ns, data)

    def write(self, topic: str, t_ns: int, data: bytes):
        self.writer.write(self.connections[topic], int(t_ns), data)
        self.count += 1
        if self.flush_every and self.count % self.flush_every == 0:
            self.flush()

    def flush(self):
        st = self.writer.storage
        if st is None:
            return
        flush_storage(st, self.storage, self.fsync)

    def close(self):
        if self.writer.storage is not None:
            self.writer.close()

    def abandon(self):
        """Stop writing without finishing the bag (the disk is full): close the files and keep
        what reached the disk (``./free recover`` makes it a valid bag).  Never raises."""
        try:
            self.writer.abort()
        except Exception:  # noqa: BLE001 - the buffered tail cannot be written either
            pass


# -- the one place that reaches into rosbags' storage writers ---------------------------
# rosbags (pinned 0.11.9) has no public "flush what is written so far": Writer.close()
# finalises the bag.  Its McapWriter keeps the pending chunk in ``chunk.bio`` (BytesIO),
# writes it with ``close_chunk()`` and the file through ``bio``; Sqlite3Writer keeps the
# database connection in ``conn``.  check_storage_api() names what moved if an upgrade
# changes that (the tests call it on a real writer).
_MCAP_API = ('chunk', 'close_chunk', 'bio')
_SQLITE_API = ('conn',)


class RosbagsApiError(RuntimeError):
    """The installed rosbags no longer has the storage-writer internals flush() relies on."""


def check_storage_api(storage_writer, storage: str) -> None:
    """Raise :class:`RosbagsApiError` (one clear line) unless ``storage_writer`` has what
    :func:`flush_storage` uses."""
    import rosbags
    need = _MCAP_API if storage == 'mcap' else _SQLITE_API
    missing = [a for a in need if not hasattr(storage_writer, a)]
    if storage == 'mcap' and not missing and not hasattr(storage_writer.chunk, 'bio'):
        missing.append('chunk.bio')
    if missing:
        raise RosbagsApiError(
            f'rosbags {getattr(rosbags, "__version__", "?")}: {type(storage_writer).__name__} has no '
            f'{", ".join(missing)} (BagWriter.flush was written for rosbags==0.11.9); '
            'update free_analysis.bag.writer.flush_storage')


def flush_storage(st, storage: str, fsync: bool = False) -> None:
    """Close the pending MCAP chunk and flush the file (sqlite3: commit), so a process killed
    afterwards leaves everything written so far readable after ``./free recover``."""
    check_storage_api(st, storage)
    if storage == 'mcap':
        if st.chunk.bio.tell():
            st.close_chunk()
        st.bio.flush()  # in the OS page cache: survives a SIGKILL of this process
        if fsync:
            os.fsync(st.bio.fileno())
    else:
        st.conn.commit()
