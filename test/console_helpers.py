"""Helpers of the console system tests: Debian's chromium for Playwright, processes, a probe."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time

import pytest

CHROMIUM_NAMES = ('chromium', 'chromium-browser', 'google-chrome', 'google-chrome-stable')


def find_chromium() -> str | None:
    env = os.environ.get('FREE_CHROMIUM')
    if env:
        return env if os.access(env, os.X_OK) else None
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def ensure_chromium() -> str:
    """Path of a Chromium for Playwright's ``executable_path`` (Playwright's own browser
    download is not used).  Missing and root with apt-get: ``apt-get install chromium``;
    otherwise the test fails saying what to install."""
    path = find_chromium()
    if path:
        return path
    if os.geteuid() == 0 and shutil.which('apt-get'):
        env = dict(os.environ, DEBIAN_FRONTEND='noninteractive')
        subprocess.run(['apt-get', 'update', '-qq'], env=env, capture_output=True, timeout=600)
        proc = subprocess.run(['apt-get', 'install', '-y', '-qq', 'chromium'], env=env,
                              capture_output=True, text=True, timeout=1200)
        path = find_chromium()
        if path:
            return path
        pytest.fail('chromium is missing and "apt-get install chromium" failed:\n' + proc.stderr[-2000:])
    pytest.fail('the console browser tests need Chromium: install Debian\'s package '
                '(sudo apt-get install chromium) or set FREE_CHROMIUM=/path/to/chromium')


class Proc:
    """A ``python -m free_bringup.cli ...`` process with its output collected."""

    def __init__(self, args, log_path):
        self.log_path = log_path
        self.lines: list[str] = []
        self.proc = subprocess.Popen([sys.executable, '-u', '-m', 'free_bringup.cli', *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     env=dict(os.environ), start_new_session=True)
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self):
        with open(self.log_path, 'w') as fh:
            for line in self.proc.stdout:
                self.lines.append(line)
                fh.write(line)
                fh.flush()

    def wait_line(self, prefix: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for ln in list(self.lines):
                if ln.startswith(prefix):
                    return ln.strip()
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f'no line {prefix!r} after {timeout:g} s; output:\n' + ''.join(self.lines[-40:]))

    def output(self) -> str:
        return ''.join(self.lines)

    def stop(self, sig=2, timeout=15.0):
        import signal
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, sig if sig else signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)


class Probe:
    """The test's own rclpy node: collects messages (with arrival time), calls services."""

    def __init__(self, context):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self.node = Node('console_test_probe', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def collect(self, msg_type, topic, qos=None):
        from free_common import contract
        out = []
        self.node.create_subscription(msg_type, topic, lambda m: out.append((time.time(), m)),
                                      qos or contract.BENCH_QOS)
        return out

    def call(self, srv_type, name, request, timeout=20.0):
        cli = self.node.create_client(srv_type, name)
        assert cli.wait_for_service(timeout_sec=timeout), f'service {name} not available'
        fut = cli.call_async(request)
        deadline = time.monotonic() + timeout
        while not fut.done():
            assert time.monotonic() < deadline, f'{name}: no reply'
            time.sleep(0.01)
        return fut.result()

    def param(self, node_name, name):
        from rcl_interfaces.srv import GetParameters
        resp = self.call(GetParameters, f'{node_name}/get_parameters', GetParameters.Request(names=[name]))
        v = resp.values[0]
        return v.double_value if v.type == 3 else v

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        self.node.destroy_node()


def wait_until(cond, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f'timed out after {timeout:g} s waiting for {what}')
