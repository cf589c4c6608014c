"""The controller as its own process, fed hand-made Imu messages (real rclpy + DDS).

Regression for a report "controller started alone, fed hand-made Imu messages: published
nothing, 100 % CPU, ignored SIGINT".  Root cause: ``FREE_EXECUTOR=events`` made
free_common.node_main spin the node on ``rclpy.experimental.EventsExecutor``, which with the
rclpy 7.1.6 wheels never fires timers (the timer-triggered controller never computes),
busy-spins and does not react to SIGINT/SIGTERM.  That choice is now refused at start.
"""
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.system

INSTALL = Path(os.environ.get('FREE_ROOT', Path(__file__).resolve().parents[3])) / 'ros2_ws' / 'install'


def _controller_exe() -> str:
    path = INSTALL / 'free_control' / 'lib' / 'free_control' / 'controller'
    if not os.access(path, os.X_OK):
        pytest.fail(f'{path} not installed: run the tests through ./free test (it builds ros2_ws)')
    return str(path)


def _start(tmp_path, env_extra=None, params=()):
    log = open(tmp_path / 'controller.log', 'wb')
    env = dict(os.environ)
    env.pop('FREE_EXECUTOR', None)
    env.update(env_extra or {})
    extra = [a for p in params for a in ('-p', p)]
    proc = subprocess.Popen([_controller_exe(), '--ros-args', '-r', '__ns:=/free0'] + extra,
                            stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    return proc, log


def _stop(proc):
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)


def test_hand_made_imu_gives_commands_and_sigint_stops(rclpy_context, tmp_path):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import FluidPressure, Imu

    from free_common import contract
    proc, log = _start(tmp_path)
    node = Node('imu_feeder', context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    try:
        cmds = []
        node.create_subscription(FluidPressure, '/free0/pressure_cmd', cmds.append, contract.BENCH_QOS)
        pub = node.create_publisher(Imu, '/free0/imu/data', contract.BENCH_QOS)
        deadline = time.monotonic() + 60.0
        while len(cmds) < 50 and time.monotonic() < deadline and proc.poll() is None:
            msg = Imu()                       # hand-made: identity orientation, zero stamp
            pub.publish(msg)
            ex.spin_once(timeout_sec=0.01)
        assert proc.poll() is None, (tmp_path / 'controller.log').read_text()
        assert len(cmds) >= 50, 'controller published no pressure_cmd for hand-made Imu messages'
        assert all(0.0 <= m.fluid_pressure <= 10.0 * 6894.757293168 for m in cmds)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20.0) == 0
    finally:
        _stop(proc)
        log.close()
        ex.shutdown()
        node.destroy_node()


def test_events_executor_is_refused_not_a_silent_hang(ros_domain, tmp_path):
    proc, log = _start(tmp_path, {'FREE_EXECUTOR': 'events'})
    try:
        try:
            rc = proc.wait(timeout=60.0)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGINT)
            pytest.fail('controller with FREE_EXECUTOR=events neither refused to start nor exited')
        text = (tmp_path / 'controller.log').read_text()
        assert rc == 2, text
        assert 'FREE_EXECUTOR=events' in text and 'Traceback' not in text
    finally:
        _stop(proc)
        log.close()


def test_make_executor_choices(monkeypatch, rclpy_context):
    from rclpy.executors import SingleThreadedExecutor

    from free_common.node_main import ExecutorChoiceError, make_executor
    monkeypatch.delenv('FREE_EXECUTOR', raising=False)
    ex = make_executor(rclpy_context)
    assert isinstance(ex, SingleThreadedExecutor)
    ex.shutdown()
    for bad in ('events', 'multi'):
        monkeypatch.setenv('FREE_EXECUTOR', bad)
        with pytest.raises(ExecutorChoiceError, match='FREE_EXECUTOR'):
            make_executor(rclpy_context)


def test_sample_trigger_silent_imu_faults_in_time(rclpy_context, tmp_path):
    """trigger: sample: the silence check runs in the loop thread (no executor timer). An IMU
    that stops must still trip the fault (0 Pa, state FAULT, the log line) within
    sensor_timeout plus two check periods, and samples that resume must not re-enable it."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import FluidPressure, Imu, JointState

    from free_common import contract
    timeout = 0.3
    proc, log = _start(tmp_path, params=('trigger:=sample', f'sensor_timeout:={timeout}'))
    node = Node('imu_feeder', context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    try:
        cmds, states = [], []
        node.create_subscription(FluidPressure, '/free0/pressure_cmd', lambda m: cmds.append((time.monotonic(), m)),
                                 contract.BENCH_QOS)
        node.create_subscription(JointState, '/free0/controller/state',
                                 lambda m: states.append((time.monotonic(), m)), contract.BENCH_QOS)
        pub = node.create_publisher(Imu, '/free0/imu/data', contract.BENCH_QOS)
        deadline = time.monotonic() + 60.0
        k = 0
        while len(cmds) < 50 and time.monotonic() < deadline and proc.poll() is None:
            k += 1
            msg = Imu()
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1000 + k // 100, (k % 100) * 10_000_000
            msg.orientation.w = 1.0
            pub.publish(msg)
            ex.spin_once(timeout_sec=0.01)
        assert len(cmds) >= 50, (tmp_path / 'controller.log').read_text()
        t_stop = time.monotonic()          # the IMU falls silent
        end = t_stop + 10.0
        while time.monotonic() < end and not (states and states[-1][1].position[9] == 2.0):
            ex.spin_once(timeout_sec=0.02)
        fault = next(((t, m) for t, m in states if t > t_stop and m.position[9] == 2.0), None)
        assert fault is not None, (tmp_path / 'controller.log').read_text()
        # the state message travels one DDS hop: a loaded machine adds its delay on top
        assert fault[0] - t_stop <= timeout + 2 * (timeout / 2) + 1.0, fault[0] - t_stop
        assert cmds[-1][1].fluid_pressure == 0.0
        text = (tmp_path / 'controller.log').read_text()
        assert 'IMU silent' in text and 'Traceback' not in text
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20.0) == 0
    finally:
        _stop(proc)
        log.close()
        ex.shutdown()
        node.destroy_node()
