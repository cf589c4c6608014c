"""pressure_schedule node in-process: lockstep replies stamped like the sample, programs
from the wire, malformed input dropped and counted (the graph tests run it as a process)."""
import math

import pytest
from builtin_interfaces.msg import Duration, Time
from rclpy.parameter import Parameter
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from free_common import cdr
from free_common.units import PSI
from free_control.pressure_schedule_node import PressureScheduleNode


def _imu(t_ns):
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return cdr.encode_imu(sec, nsec, b'imu', (0.0, 0.0, 0.0, 1.0), [0.0] * 9, (0.0, 0.0, 0.0), [0.0] * 9,
                          (0.0, 0.0, -9.81), [0.0] * 9)


def _program(start_s, points, joints=('pressure',)):
    msg = JointTrajectory()
    msg.header.stamp = Time(sec=int(start_s), nanosec=int(round((start_s % 1) * 1e9)))
    msg.joint_names = list(joints)
    for t, p in points:
        ns = int(round(t * 1e9))
        msg.points.append(JointTrajectoryPoint(positions=[float(p)],
                                               time_from_start=Duration(sec=ns // 10**9, nanosec=ns % 10**9)))
    return msg


@pytest.fixture
def node(rclpy_context):
    n = PressureScheduleNode(context=rclpy_context, parameter_overrides=[
        Parameter('trigger', value='sample'), Parameter('p_max', value=6.0 * PSI)])
    sent = []
    n.pub_cmd.publish = sent.append           # capture the raw CDR replies
    n.sent = sent
    yield n
    n.destroy_node()


def _replies(node):
    return [cdr.decode_fluid_pressure(b) for b in node.sent]


def test_lockstep_replies_carry_the_sample_stamp_and_the_level_at_it(node):
    node._on_imu(_imu(0))                                          # no program yet: vented
    node._on_schedule(_program(1.0, [(0.0, 2 * PSI), (0.5, 8 * PSI), (1.0, 0.0)]))
    for t_ns in (999_000_000, 1_000_000_000, 1_499_999_999, 1_500_000_000, 2_000_000_000):
        node._on_imu(_imu(t_ns))
    got = _replies(node)
    assert [(s, n) for s, n, _ in got] == [(0, 0), (0, 999_000_000), (1, 0), (1, 499_999_999), (1, 500_000_000),
                                           (2, 0)]
    assert [p for _, _, p in got] == pytest.approx([0.0, 0.0, 2 * PSI, 2 * PSI, 6 * PSI, 0.0])  # 8 psi clamped


@pytest.mark.parametrize('msg', [
    _program(0.0, [(0.0, 1000.0)], joints=('rotation',)),        # not a pressure program
    _program(0.0, [(1.0, 1000.0), (0.5, 0.0)]),                  # times go backwards
    _program(0.0, [(0.0, math.nan)]),
    _program(0.0, []),
])
def test_malformed_programs_are_rejected_and_counted(node, msg):
    node._on_schedule(_program(0.0, [(0.0, 1 * PSI)]))
    node._on_schedule(msg)
    assert node.rejected_programs == 1
    node._on_imu(_imu(3_000_000_000))
    assert _replies(node)[-1][2] == pytest.approx(1 * PSI)           # the good program still applies


def test_malformed_imu_is_dropped_and_counted(node):
    node._on_imu(b'\x00\x01\x00\x00gar')
    assert node.bad_samples == 1 and node.sent == []
