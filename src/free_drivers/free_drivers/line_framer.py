"""Incremental line framing for the ASCII devices (Razor, Arduino bridge).

Bytes in, complete lines out (``\\r\\n`` or ``\\n`` terminated, terminator stripped).  A
line longer than ``max_line`` bytes is dropped as ``oversized`` (everything up to its
newline goes with it); a line with non-ASCII bytes is dropped as ``garbage``.  After
:meth:`reset` (every new connection) the bytes up to the first newline are discarded,
because that first line is usually the tail of a line joined mid-way (counted as
``partial`` when non-empty).  Never raises on input.
"""
from __future__ import annotations

from free_common.counters import DropCounter


class LineFramer:
    def __init__(self, max_line: int = 512, drops: DropCounter | None = None):
        self.max_line = int(max_line)
        self.drops = drops if drops is not None else DropCounter()
        self._buf = bytearray()
        self._discarding = False   # inside an oversized line
        self._syncing = True       # waiting for the first newline after a (re)connect
        self._sync_seen = False    # bytes were discarded while syncing

    def reset(self) -> None:
        """Forget buffered bytes (call on every (re)connect: nothing stale survives)."""
        if self._buf and not self._syncing and not self._discarding:
            self.drops.add('partial')
        self._buf.clear()
        self._discarding = False
        self._syncing = True
        self._sync_seen = False

    def feed(self, data: bytes) -> list[str]:
        lines: list[str] = []
        segments = bytes(data).split(b'\n')
        for i, seg in enumerate(segments):
            terminated = i < len(segments) - 1
            if not terminated:
                if self._syncing:
                    self._sync_seen = self._sync_seen or bool(seg)
                elif not self._discarding:
                    self._buf += seg
                    if len(self._buf) > self.max_line:
                        self.drops.add('oversized')
                        self._buf.clear()
                        self._discarding = True
                break
            if self._syncing:
                if self._sync_seen or seg.strip(b'\r'):
                    self.drops.add('partial')
                self._syncing = self._sync_seen = False
                continue
            if self._discarding:
                self._discarding = False
                continue
            raw = bytes(self._buf + seg).rstrip(b'\r')
            self._buf.clear()
            if len(raw) > self.max_line:
                self.drops.add('oversized')
                continue
            try:
                text = raw.decode('ascii')
            except UnicodeDecodeError:
                self.drops.add('garbage')
                continue
            if text.strip():
                lines.append(text)
        return lines
