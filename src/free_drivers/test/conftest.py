"""Fixtures of the free_drivers tests: installed executables as processes, an rclpy probe."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

INSTALL = Path(os.environ.get('FREE_ROOT', Path(__file__).resolve().parents[3])) / 'ros2_ws' / 'install'


def executable(name: str) -> str:
    path = INSTALL / 'free_drivers' / 'lib' / 'free_drivers' / name
    if not os.access(path, os.X_OK):
        pytest.fail(f'{path} not installed: run the tests through ./free test (it builds ros2_ws)')
    return str(path)


class NodeProcess:
    """An installed driver executable running as its own process (env of the test)."""

    def __init__(self, exe: str, params: dict, tmp: Path, name: str, namespace: str = ''):
        self.params_file = tmp / f'{name}.params.yaml'
        self.params_file.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
        self.log_path = tmp / f'{name}.log'
        self._log = open(self.log_path, 'wb')
        self.proc = subprocess.Popen(
            [executable(exe), '--ros-args', '--params-file', str(self.params_file)]
            + (['-r', f'__ns:={namespace}'] if namespace else []),
            stdout=self._log, stderr=subprocess.STDOUT, env=dict(os.environ), start_new_session=True)

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors='replace')

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig) -> None:
        if self.alive():
            self.proc.send_signal(sig)

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout=timeout)

    def stop(self, timeout: float = 10.0):
        if self.alive():
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._log.close()


@pytest.fixture
def spawn(ros_domain, tmp_path):
    procs = []

    def _spawn(exe: str, params: dict, name: str | None = None, namespace: str = '') -> NodeProcess:
        p = NodeProcess(exe, params, tmp_path, name or f'{exe}-{len(procs)}', namespace)
        procs.append(p)
        return p
    yield _spawn
    for p in procs:
        p.stop()


class Probe:
    """A test-side rclpy node with an executor; ``spin_until(cond, timeout)``."""

    def __init__(self, ctx):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self.node = Node(f'probe_{os.getpid()}', context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.msgs: dict = {}

    def collect(self, msg_type, topic: str, qos=None, key: str | None = None):
        from free_common import contract
        key = key or topic
        self.msgs[key] = []

        def cb(m, k=key):
            self.msgs[k].append((time.time(), m))
        self.node.create_subscription(msg_type, topic, cb, qos or contract.BENCH_QOS)
        return self.msgs[key]

    def spin_for(self, seconds: float):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def spin_until(self, cond, timeout: float, what: str = 'condition') -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return
            self.executor.spin_once(timeout_sec=0.05)
        if cond():
            return
        raise AssertionError(f'timed out after {timeout:g} s waiting for {what}')

    def call(self, srv_type, name: str, request, timeout: float = 30.0):
        cli = self.node.create_client(srv_type, name)
        self.spin_until(lambda: cli.service_is_ready(), timeout, f'service {name}')
        fut = cli.call_async(request)
        self.spin_until(lambda: fut.done(), timeout, f'response of {name}')
        return fut.result()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context)
    yield p
    p.close()


def diag_values(arr_msgs, name_part: str) -> dict:
    """Key/values of the newest DiagnosticStatus whose name contains ``name_part``."""
    for _, arr in reversed(arr_msgs):
        for st in arr.status:
            if name_part in st.name:
                return {kv.key: kv.value for kv in st.values} | {'_level': st.level, '_message': st.message}
    return {}


@pytest.fixture
def diag():
    return diag_values


@pytest.fixture
def python_exe():
    return sys.executable


@pytest.fixture
def exe_path():
    """Path of an installed free_drivers executable."""
    return executable
