"""The live feed builder (free_common.live_feed) on messages serialized by rclpy: field values,
NaN for missing, stale and malformed sources, the stamp, nothing new → nothing built."""
import math

from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import FluidPressure, Imu, JointState
from std_msgs.msg import Header

from free_common import contract
from free_common.live_feed import ChannelFeed, live_topic, source_of


def _hdr(t):
    sec = int(t)
    return Header(stamp=Time(sec=sec, nanosec=int(round((t - sec) * 1e9))), frame_id='free0')


def _js(t, names, pos):
    return serialize_message(JointState(header=_hdr(t), name=list(names), position=[float(p) for p in pos],
                                        velocity=[0.0] * len(pos)))


def _fp(t, p):
    return serialize_message(FluidPressure(header=_hdr(t), fluid_pressure=float(p), variance=0.0))


def _imu(t, w, x, y, z):
    m = Imu(header=_hdr(t))
    m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z = w, x, y, z
    m.angular_velocity.z = 0.3
    return serialize_message(m)


STATE = ('error', 'error_rate', 'p_term', 'i_term', 'd_term', 'feedforward', 'output_unclamped', 'output',
         'saturated', 'mode')


def _all(t):
    return {
        'rotation': _js(t, ['rotation'], [0.5]),
        'reference': _js(t, ['rotation'], [0.6]),
        'pressure_cmd': _fp(t, 20000.0),
        'pressure': _fp(t, 19000.0),
        'extension': _js(t, ['extension'], [0.004]),
        'controller/state': _js(t, STATE, [0.1, 0.2, 1000.0, 2000.0, -300.0, 15000.0, 18000.0, 17700.0, 0.0, 1.0]),
        'imu/data': _imu(t, 0.9, 0.1, 0.2, 0.3),
    }


def _decode(raw) -> tuple[JointState, dict]:
    m = deserialize_message(raw, JointState)
    return m, dict(zip(m.name, m.position))


def test_builder_values_names_and_stamp():
    feed = ChannelFeed()
    feed.latest.update(_all(100.25))
    feed.latest['rotation'] = _js(100.5, ['rotation'], [0.7])        # the newest sample
    m, v = _decode(feed.build())
    assert tuple(m.name) == contract.LIVE_FIELDS
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (100, 500_000_000)
    assert not m.velocity and not m.effort
    assert v == {'rotation': 0.7, 'reference': 0.6, 'pressure_cmd': 20000.0, 'pressure': 19000.0,
                 'extension': 0.004, 'p_term': 1000.0, 'i_term': 2000.0, 'd_term': -300.0,
                 'feedforward': 15000.0, 'mode': 1.0, 'q_w': 0.9, 'q_x': 0.1, 'q_y': 0.2, 'q_z': 0.3}
    assert feed.bad == 0


def test_missing_and_stale_sources_are_nan():
    feed = ChannelFeed()
    feed.latest['rotation'] = _js(50.0, ['rotation'], [0.2])
    feed.latest['pressure'] = _fp(48.9, 7000.0)       # 1.1 s older than the newest: stale
    feed.latest['imu/data'] = _imu(49.2, 1.0, 0.0, 0.0, 0.0)   # 0.8 s: still fresh
    m, v = _decode(feed.build())
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (50, 0)
    assert v['rotation'] == 0.2 and v['q_w'] == 1.0 and v['q_z'] == 0.0
    nan = [k for k, x in v.items() if math.isnan(x)]
    assert sorted(nan) == sorted(['reference', 'pressure_cmd', 'pressure', 'extension', 'p_term', 'i_term',
                                  'd_term', 'feedforward', 'mode'])
    assert ChannelFeed().build() is None               # nothing received: nothing to publish


def test_malformed_source_counted_once_and_skipped():
    feed = ChannelFeed()
    feed.latest.update(_all(10.0))
    feed.latest['pressure'] = _fp(10.0, 1.0)[:20]                       # truncated
    feed.latest['controller/state'] = _js(10.0, ['a', 'b'], [1.0, 2.0])  # too few positions
    _m, v = _decode(feed.build())
    assert math.isnan(v['pressure']) and math.isnan(v['p_term']) and math.isnan(v['mode'])
    assert v['rotation'] == 0.5 and v['pressure_cmd'] == 20000.0
    assert feed.bad == 2
    feed.latest['rotation'] = _js(10.02, ['rotation'], [0.55])
    feed.build()
    assert feed.bad == 2                # the same bad messages are not counted again
    feed.latest['pressure'] = b'\x00\x01'
    feed.build()
    assert feed.bad == 3


def test_build_new_only_when_a_source_changed():
    feed = ChannelFeed()
    assert feed.build_new() is None
    feed.latest.update(_all(1.0))
    assert feed.build_new() is not None
    assert feed.build_new() is None
    feed.latest['imu/data'] = _imu(1.002, 0.8, 0.0, 0.6, 0.0)
    _m, v = _decode(feed.build_new())
    assert v['q_w'] == 0.8 and v['q_y'] == 0.6
    assert feed.built == 2


def test_source_topics():
    assert source_of('/free2/controller/state') == (2, 'controller/state')
    assert source_of('/free0/imu/data') == (0, 'imu/data')
    assert source_of('/free0/sim/state') is None and source_of('/free0/live') is None
    assert source_of('/free0/rotation_setpoint') is None and source_of('/x/free0/rotation') is None
    assert {source_of(f'/free1/{s}')[1] for s in contract.LIVE_SOURCES} == set(contract.LIVE_SOURCES)
    assert live_topic(3) == '/free3/live'
