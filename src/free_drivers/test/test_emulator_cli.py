"""The emulators run as a process (device_emulator CLI) and stay byte-exact for the parsers."""
import subprocess
import time

import pytest

from free_drivers.razor.protocol import RazorSession
from free_drivers.serial_link import SerialLink


def readline(proc, timeout=10.0):
    import select
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        r, _, _ = select.select([proc.stdout], [], [], 0.1)
        if r:
            return proc.stdout.readline().strip()
    raise AssertionError('no answer from device_emulator')


def poll_samples(sess, link, seconds):
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        out += sess.poll(link)
    return out


def poll_until(sess, link, n, timeout=30.0):
    """Samples until there are more than ``n`` (shared machine: no fixed windows)."""
    out = []
    end = time.monotonic() + timeout
    while len(out) <= n and time.monotonic() < end:
        out += sess.poll(link)
    return out


def test_cli_razor_unplug_replug(tmp_path, exe_path):
    link_path = str(tmp_path / 'ttyRazor')
    proc = subprocess.Popen([exe_path('device_emulator'), 'razor', '--link', link_path, '--angle', '0',
                             '--layout', 'time,accel,gyro,mag,quat'],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert readline(proc) == f'ready {link_path}'
        link = SerialLink(link_path, 115200, backoff_min=0.02, backoff_max=0.05)
        assert link.try_open()
        sess = RazorSession(layout='time,accel,gyro,mag,quat')
        sess.on_connect(link)
        proc.stdin.write('angle 10\n')          # yaw relative to the power-on heading (0)
        proc.stdin.flush()
        assert readline(proc) == 'ok angle 10'
        poll_until(sess, link, 5)
        got = poll_until(sess, link, 20)
        assert len(got) > 20 and got[-1].orientation[3] == pytest.approx(0.0872, abs=2e-4)
        for cmd in ('garbage 50', 'unplug'):
            proc.stdin.write(cmd + '\n')
            proc.stdin.flush()
            assert readline(proc) == f'ok {cmd}'
        end = time.monotonic() + 30.0
        while link.connected and time.monotonic() < end:
            poll_samples(sess, link, 0.05)
        assert not link.connected
        proc.stdin.write('replug\n')
        proc.stdin.flush()
        assert readline(proc) == 'ok replug'
        end = time.monotonic() + 30.0
        while not link.try_open() and time.monotonic() < end:
            time.sleep(0.02)
        sess.on_connect(link)
        assert len(poll_until(sess, link, 20)) > 20
        proc.stdin.write('bogus\n')
        proc.stdin.flush()
        assert readline(proc).startswith('error')
        proc.stdin.write('quit\n')
        proc.stdin.flush()
        assert proc.wait(30) == 0
        link.close()
    finally:
        if proc.poll() is None:
            proc.kill()
