"""Serial transport: unplug detection, log once, exponential back-off, resume (pty + fakes)."""
import time

import pytest
import serial

from free_drivers.emulators import PtyPort
from free_drivers.serial_link import SerialLink


class Log:
    def __init__(self):
        self.lines = []

    def info(self, m):
        self.lines.append(('info', m))

    def warning(self, m):
        self.lines.append(('warning', m))


def test_unplug_detected_logged_once_and_replug_resumes(tmp_path):
    path = str(tmp_path / 'ttyX')
    pty = PtyPort(path)
    pty.open()
    log = Log()
    link = SerialLink(path, 115200, backoff_min=0.02, backoff_max=0.1, logger=log, read_timeout=0.02)
    assert link.try_open()
    pty.write(b'hello')
    end = time.monotonic() + 30.0
    data = b''
    while len(data) < 5 and time.monotonic() < end:
        data += link.read()
    assert data == b'hello'
    pty.close()                                    # unplug
    assert link.read() == b'' and not link.connected
    end = time.monotonic() + 30.0
    while link.open_failures < 2 and time.monotonic() < end:   # several failed reopen attempts
        link.try_open()
        time.sleep(0.01)
    warnings = [m for lvl, m in log.lines if lvl == 'warning']
    assert len(warnings) == 1 and 'lost' in warnings[0]
    assert link.open_failures >= 2
    pty.write(b'stale')                            # closed: nothing can leak through
    pty.open()                                     # replug (new pty, same symlink)
    pty.write(b'old-bytes-before-open')
    end = time.monotonic() + 30.0
    while not link.try_open() and time.monotonic() < end:
        time.sleep(0.01)
    assert link.connected and link.reconnects == 1 and link.disconnects == 1
    assert link.read() == b''                      # input flushed on open: nothing stale
    pty.write(b'fresh')
    data = b''
    end = time.monotonic() + 30.0
    while len(data) < 5 and time.monotonic() < end:
        data += link.read()
    assert data == b'fresh'
    assert any('reconnected' in m for _, m in log.lines)
    link.close()
    pty.close()


def test_backoff_doubles_up_to_max_and_resets_only_when_healthy():
    t = [0.0]
    opened = []

    def factory(port, **kw):
        if len(opened) < 4:
            opened.append(None)
            raise serial.SerialException(f'could not open port {port}')
        return FakePort()
    link = SerialLink('/dev/none', 9600, backoff_min=0.1, backoff_max=0.4, clock=lambda: t[0],
                      serial_factory=factory)
    schedule = []
    while not link.try_open():
        schedule.append(link.seconds_until_attempt())
        t[0] += link.seconds_until_attempt()
    assert schedule == pytest.approx([0.1, 0.2, 0.4, 0.4])
    link.fail('device stopped answering', log=False)
    assert link.seconds_until_attempt() == pytest.approx(0.4)   # not healthy yet: keeps backing off
    t[0] += 1.0
    assert link.try_open()
    link.mark_healthy()
    link.fail('unplugged')
    assert link.seconds_until_attempt() == pytest.approx(0.1)


class FakePort:
    in_waiting = 0

    def reset_input_buffer(self):
        pass

    def read(self, n):
        raise serial.SerialException('device reports readiness to read but returned no data')

    def close(self):
        pass


def test_read_exception_becomes_disconnect():
    link = SerialLink('/dev/x', 9600, serial_factory=lambda p, **k: FakePort())
    assert link.try_open()
    assert link.read() == b'' and not link.connected and 'returned no data' in link.last_error
    assert link.write(b'x') is False and link.flush_input() == 0
