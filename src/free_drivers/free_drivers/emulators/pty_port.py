"""A pseudo-terminal that a driver opens like a serial port (emulator side = master)."""
from __future__ import annotations

import errno
import os
import select
import tty


class PtyPort:
    """Master side of a pty; the slave is what the driver opens (via ``path``).

    The emulator keeps its own handle on the slave (raw mode, so the line discipline
    neither echoes nor translates bytes, and master reads never see EIO while no driver
    is attached).  ``close()`` closes both ends: an attached driver's reads fail with EIO
    exactly as after a USB unplug, and the symlink disappears like ``/dev/ttyUSB0`` does.
    """

    def __init__(self, link_path: str | None = None):
        self.link_path = link_path
        self.master = None
        self._slave = None
        self.slave_name = None
        self.dropped_out = 0      # bytes not written because the driver was not reading

    @property
    def is_open(self) -> bool:
        return self.master is not None

    @property
    def path(self) -> str:
        return self.link_path or self.slave_name

    def open(self) -> str:
        if self.master is not None:
            return self.path
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.master, self._slave = master, slave
        self.slave_name = os.ttyname(slave)
        if self.link_path:
            d = os.path.dirname(self.link_path)
            if d:
                os.makedirs(d, exist_ok=True)
            tmp = f'{self.link_path}.{os.getpid()}.tmp'
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            os.symlink(self.slave_name, tmp)
            os.replace(tmp, self.link_path)       # atomic re-point
        return self.path

    def close(self) -> None:
        if self.link_path:
            try:
                if os.path.islink(self.link_path) and os.readlink(self.link_path) == self.slave_name:
                    os.unlink(self.link_path)
            except OSError:
                pass
        for fd in (self.master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self._slave = None

    def read(self, timeout: float) -> bytes:
        """Bytes the driver wrote (waits up to ``timeout``); b'' if none or closed."""
        fd = self.master
        if fd is None:
            return b''
        try:
            r, _, _ = select.select([fd], [], [], max(0.0, timeout))
            if not r:
                return b''
            return os.read(fd, 4096)
        except (OSError, ValueError):
            return b''

    def write(self, data: bytes) -> int:
        fd = self.master
        if fd is None or not data:
            return 0
        try:
            n = os.write(fd, data)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EIO):
                raise
            n = 0
        if n < len(data):
            self.dropped_out += len(data) - n
        return n
