"""The graph under the real tools: ``ros2 launch free_bringup sim.launch.py`` and
``./free run free_sim simulator --ros-args -p step_rate:=1000``.

``ros2 launch`` needs launch_ros, which is not on PyPI (CI and wheel-only installs have no
ROS 2 install): that test is skipped unless launch_ros is importable -- in this interpreter
with ``ros2`` on PATH, or after sourcing the script named by ``FREE_ROS2_SETUP`` (e.g. one
that activates the real Jazzy ``ros2`` tools built by ../shared/tools/real-ros2-cli; the
test then sources this workspace's ros2_ws/install/setup.bash on top).
"""
from __future__ import annotations

import importlib.util
import os
import shlex
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
from free_analysis.bag import tools as bagtools

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.system


class _Proc:
    """A child in its own session (so SIGINT goes to its process group, as Ctrl-C does)."""

    def __init__(self, cmd, env):
        self.p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                                  start_new_session=True)
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._pump, daemon=True)
        self._t.start()

    def _pump(self):
        for line in self.p.stdout:
            self.lines.append(line)

    def wait_for(self, text: str, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if any(text in x for x in self.lines):
                return True
            if self.p.poll() is not None:
                time.sleep(0.2)
                return any(text in x for x in self.lines)
            time.sleep(0.1)
        return False

    def sigint(self, timeout: float) -> int | None:
        try:
            os.killpg(self.p.pid, signal.SIGINT)
        except ProcessLookupError:
            pass
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def kill(self):
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.p.wait(10)
        self._t.join(5)

    @property
    def output(self) -> str:
        return ''.join(self.lines)


def _ros2_launch_env() -> tuple[list, str | None]:
    """(bash prefix commands, skip reason or None)."""
    ws = ROOT / 'ros2_ws' / 'install' / 'setup.bash'
    setup = os.environ.get('FREE_ROS2_SETUP')
    if setup:
        pre = [f'. {shlex.quote(setup)}', f'. {shlex.quote(str(ws))}']
        probe = subprocess.run(['bash', '-c', ' && '.join(pre + ['python3 -c "import launch_ros"', 'command -v ros2'])],
                               capture_output=True, text=True, timeout=60)
        if probe.returncode != 0:
            return pre, f'launch_ros is not importable after sourcing FREE_ROS2_SETUP={setup}'
        return pre, None
    if importlib.util.find_spec('launch_ros') is None or shutil.which('ros2') is None:
        return [], ('launch_ros is not importable (no ROS 2 install with launch_ros/ros2 here -- CI has none; '
                    'set FREE_ROS2_SETUP to a script that provides them)')
    return [f'. {shlex.quote(str(ws))}'], None


def test_ros2_launch_sim_sigint_leaves_a_bag(ros_domain, tmp_path):
    pre, reason = _ros2_launch_env()
    if reason:
        pytest.skip(reason)
    out = tmp_path / 'run'
    script = ' && '.join(pre + [f'export ROS_DOMAIN_ID={ros_domain} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST',
                                f'exec ros2 launch free_bringup sim.launch.py out:={shlex.quote(str(out))}'])
    proc = _Proc(['bash', '-c', script], dict(os.environ))
    try:
        t0 = time.monotonic()
        assert proc.wait_for('recording to', 60), proc.output[-3000:]
        time.sleep(max(2.0, 6.0 - (time.monotonic() - t0)))
        assert proc.p.poll() is None, proc.output[-3000:]
        rc = proc.sigint(40)
        assert rc == 0, f'ros2 launch exit {rc} after SIGINT:\n{proc.output[-3000:]}'
    finally:
        proc.kill()
    assert 'Traceback' not in proc.output, proc.output[-3000:]
    info = bagtools.bag_info(out)
    assert info['complete'] and info['has_metadata_yaml'], info['warnings']
    counts = {t['name']: t['count'] for t in info['topics']}
    assert info['message_count'] > 0
    assert counts.get('/free0/pressure', 0) > 0 and counts.get('/free0/rotation', 0) > 0, counts


def test_free_run_simulator_integer_step_rate(ros_domain):
    """An integer literal for the double parameter step_rate starts the node at 1000 Hz; SIGINT stops it."""
    proc = _Proc([str(ROOT / 'free'), 'run', 'free_sim', 'simulator', '--ros-args', '-p', 'step_rate:=1000'],
                 dict(os.environ))
    try:
        assert proc.wait_for('1000 Hz', 60), proc.output[-3000:]
        time.sleep(2.0)
        assert proc.p.poll() is None, f'simulator stopped by itself:\n{proc.output[-3000:]}'
        rc = proc.sigint(20)
        assert rc == 0, f'simulator exit {rc} after SIGINT:\n{proc.output[-3000:]}'
    finally:
        proc.kill()
    assert 'Traceback' not in proc.output and "expecting type 'DOUBLE'" not in proc.output, proc.output[-3000:]
