"""The hand-rolled CDR must decode (rclpy and rosbags) to the same message.

Bytes are not compared: Fast-CDR leaves padding uninitialised and appends slack.
"""
import math

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, Imu, JointState

from free_common import cdr

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def same(raw, msg):
    """rclpy and rosbags both decode ``raw`` to ``msg``."""
    assert deserialize_message(raw, type(msg)) == msg
    ts_name = type(msg).__module__.split('.')[0] + '/msg/' + type(msg).__name__
    decoded = TYPESTORE.deserialize_cdr(raw, ts_name)  # strict about the message size
    assert TYPESTORE.serialize_cdr(decoded, ts_name) == raw  # canonical (zero padding) bytes
    return True


@pytest.mark.parametrize('frame', [b'', b'r', b'regulator', b'abcdefg', b'free_cap_imu'])
def test_fluid_pressure_bytes(frame):
    m = FluidPressure()
    m.header.stamp.sec, m.header.stamp.nanosec = 12, 345678901
    m.header.frame_id = frame.decode()
    m.fluid_pressure, m.variance = 1234.5, 0.25
    assert same(cdr.encode_fluid_pressure(12, 345678901, frame, 1234.5, 0.25), m)
    assert cdr.decode_fluid_pressure(bytes(serialize_message(m))) == (12, 345678901, 1234.5)


@pytest.mark.parametrize('frame', [b'', b'imu', b'free_cap_imu', b'abc'])
def test_imu_bytes(frame):
    m = Imu()
    m.header.stamp.sec, m.header.stamp.nanosec = 3, 7
    m.header.frame_id = frame.decode()
    m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = 0.1, 0.2, 0.3, 0.9
    m.orientation_covariance = [float(i) for i in range(9)]
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = 1.0, 2.0, 3.0
    m.angular_velocity_covariance = [-1.0] + [0.0] * 8
    m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = 4.0, 5.0, -9.81
    m.linear_acceleration_covariance = [0.5] * 9
    raw = cdr.encode_imu(3, 7, frame, (0.1, 0.2, 0.3, 0.9), m.orientation_covariance,
                         (1.0, 2.0, 3.0), m.angular_velocity_covariance, (4.0, 5.0, -9.81),
                         m.linear_acceleration_covariance)
    assert same(raw, m)
    back = deserialize_message(raw, Imu)
    assert back.linear_acceleration.z == -9.81
    sec, nsec, q, g = cdr.decode_imu(raw)
    assert (sec, nsec, q, g) == (3, 7, (0.9, 0.1, 0.2, 0.3), (1.0, 2.0, 3.0))


@pytest.mark.parametrize('names,frame', [(['rotation'], b''), (['extension', 'rotation'], b'x'),
                                         (['ab', 'c', 'defgh'], b'frame')])
def test_joint_state_bytes(names, frame):
    enc = cdr.JointStateEncoder(frame, names)
    k = len(names)   # one encoder, several array lengths in turn (a compiled layout per length set)
    for pos, vel, eff in [([1.0] * k, [], []), ([0.5] * k, [2.0] * k, [3.0] * k), ([], [], []),
                          ([0.25] * k, [-1.5] * k, []), ([], [4.0] * 3, [5.0]), ([1.0] * k, [], []),
                          ([float(i) for i in range(10)], [], [])]:
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = 1, 2
        m.header.frame_id = frame.decode()
        m.name, m.position, m.velocity, m.effort = names, pos, vel, eff
        assert same(enc.encode(1, 2, pos, vel, eff), m)


def test_clock_bytes():
    m = Clock()
    m.clock.sec, m.clock.nanosec = 9, 999
    assert same(cdr.encode_clock(9, 999), m)


@pytest.mark.parametrize('bad', [b'', b'\x00\x01\x00\x00', b'\x00\x01\x00\x00' + b'\x01' * 10,
                                 b'\x00\x00\x00\x00' + b'\x00' * 40])
def test_garbage_is_a_clear_error(bad):
    with pytest.raises(cdr.CdrError):
        cdr.decode_imu(bad)
    with pytest.raises(cdr.CdrError):
        cdr.decode_fluid_pressure(bad)


def test_truncated_imu():
    raw = cdr.encode_imu(1, 1, b'imu', (0, 0, 0, 1), [0] * 9, (0, 0, 0), [0] * 9, (0, 0, 0), [0] * 9)
    with pytest.raises(cdr.CdrError):
        cdr.decode_imu(raw[:-10])
    assert math.isclose(cdr.decode_imu(raw)[2][0], 1.0)
