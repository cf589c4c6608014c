"""System tests of the live feed /free<i>/live: a real recorder process, a test
publisher of the seven console topics, real DDS, the bag read back with rosbags.

The composed process (recorder fed by write_batch) feeds it too (last test). The console paths
(feed / direct, switching at runtime) are in test_console_feed.py.
"""
from __future__ import annotations

import math
import os
import sys
import threading
import time

import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import FluidPressure, Imu, JointState

sys.path.insert(0, os.path.dirname(__file__))
from bagread import read_raw  # noqa: E402
from console_helpers import Probe, wait_until  # noqa: E402

from free_common import contract  # noqa: E402

pytestmark = pytest.mark.system
WAIT = 40.0
RATE = 200.0                 # Hz, the test publisher
STATE = ('error', 'error_rate', 'p_term', 'i_term', 'd_term', 'feedforward', 'output_unclamped', 'output',
         'saturated', 'mode')
# per source: (message type, offset of its value); iteration j publishes value j + offset
OFFSETS = {'rotation': 0.1, 'reference': 0.2, 'pressure_cmd': 0.3, 'pressure': 0.4, 'extension': 0.5,
           'p_term': 0.6, 'i_term': 0.7, 'd_term': 0.8, 'feedforward': 0.9}


class SourcePublisher:
    """The seven contract topics of /free0 at RATE from a thread; iteration j stamps every
    message with the same stamp and encodes j in every value (see OFFSETS, q_z = j·1e-6)."""

    def __init__(self, node, bad_pressure=False):
        self.bad_pressure = bad_pressure      # publish truncated CDR on /free0/pressure instead
        q = contract.BENCH_QOS
        ns = '/free0'
        self.pubs = {
            'rotation': node.create_publisher(JointState, f'{ns}/rotation', q),
            'reference': node.create_publisher(JointState, f'{ns}/reference', q),
            'pressure_cmd': node.create_publisher(FluidPressure, f'{ns}/pressure_cmd', q),
            'pressure': node.create_publisher(FluidPressure, f'{ns}/pressure', q),
            'extension': node.create_publisher(JointState, f'{ns}/extension', q),
            'controller/state': node.create_publisher(JointState, f'{ns}/controller/state', q),
            'imu/data': node.create_publisher(Imu, f'{ns}/imu/data', q),
        }
        self.stamps: dict[int, int] = {}      # stamp ns -> iteration
        self.n = 0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def matched(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.pubs.values())

    def start(self):
        self._t.start()

    def stop(self):
        self._stop.set()
        self._t.join(5.0)

    def _run(self):
        from builtin_interfaces.msg import Time
        next_t = time.monotonic()
        j = 0
        while not self._stop.is_set():
            ns = time.time_ns()
            stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
            self.stamps[ns] = j

            def js(name, vals, stamp=stamp):
                m = JointState(name=list(name), position=[float(v) for v in vals])
                m.header.stamp = stamp
                return m

            def fp(p, stamp=stamp):
                m = FluidPressure(fluid_pressure=float(p))
                m.header.stamp = stamp
                return m
            imu = Imu()
            imu.header.stamp = stamp
            imu.orientation.w, imu.orientation.z = 1.0, j * 1e-6
            o = OFFSETS
            self.pubs['rotation'].publish(js(['rotation'], [j + o['rotation']]))
            self.pubs['reference'].publish(js(['rotation'], [j + o['reference']]))
            self.pubs['pressure_cmd'].publish(fp(j + o['pressure_cmd']))
            if self.bad_pressure:
                self.pubs['pressure'].publish(b'\x00\x01\x00\x00\x01\x00\x00\x00\x07')
            else:
                self.pubs['pressure'].publish(fp(j + o['pressure']))
            self.pubs['extension'].publish(js(['extension'], [j + o['extension']]))
            self.pubs['controller/state'].publish(js(STATE, [0.0, 0.0, j + o['p_term'], j + o['i_term'],
                                                             j + o['d_term'], j + o['feedforward'], 0, 0, 0, 1.0]))
            self.pubs['imu/data'].publish(imu)
            j += 1
            self.n = j
            next_t += 1.0 / RATE
            time.sleep(max(0.0, next_t - time.monotonic()))


def _recorder(tmp_path, *params):
    import subprocess
    args = [sys.executable, '-u', '-m', 'free_recording.recorder', '--ros-args',
            '-p', f'bag_path:={tmp_path / "bag"}', '-p', 'regex:=^/free0/', *params]
    log = open(tmp_path / 'recorder.log', 'w')
    return subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=dict(os.environ))


def _stop(proc, timeout=20.0):
    import signal
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout)
        except Exception:  # noqa: BLE001
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def _subscribers(node, topic) -> list[str]:
    return [i.node_name for i in node.get_subscriptions_info_by_topic(topic)]


def test_recorder_live_feed(ros_domain, rclpy_context, tmp_path):
    probe = Probe(rclpy_context)
    src = SourcePublisher(probe.node)
    rec = _recorder(tmp_path)
    try:
        wait_until(src.matched, WAIT, 'the recorder subscribed to the 7 source topics')
        src.start()
        node = probe.node
        wait_until(lambda: node.count_publishers('/free0/live') == 1, WAIT, 'the recorder publishing /free0/live')
        time.sleep(2.0)                   # no subscriber on /free0/live: nothing must be published meanwhile
        assert node.count_subscribers('/free0/live') == 0
        got = []
        t_sub = time.monotonic()
        node.create_subscription(JointState, '/free0/live', lambda raw: got.append((time.monotonic(), raw)),
                                 contract.LIVE_QOS, raw=True)
        wait_until(lambda: got, WAIT, 'the first /free0/live message')
        n0, t0 = len(got), time.monotonic()
        time.sleep(3.0)
        rate = (len(got) - n0) / (time.monotonic() - t0)
        assert 25.0 <= rate <= 75.0, f'/free0/live at {rate:.1f} msgs/s (live_rate 50)'
        src.stop()
        n_pub = src.n
        time.sleep(1.0)
    finally:
        src.stop()
        _stop(rec)
        log = (tmp_path / 'recorder.log').read_text(errors='replace')
        probe.close()
    assert rec.returncode == 0, log[-3000:]
    assert 'Traceback' not in log, log[-3000:]

    # values: each message carries the values of its stamp's iteration (or, for a source the
    # recorder had not taken yet, of the one before: within one source period)
    lags = []
    for _t, raw in got:
        m = deserialize_message(raw, JointState)
        assert tuple(m.name) == contract.LIVE_FIELDS
        v = dict(zip(m.name, m.position))
        k = src.stamps[m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec]
        assert v['mode'] == 1.0 and v['q_w'] == 1.0 and v['q_x'] == 0.0
        js = [round(v[f] - off) for f, off in OFFSETS.items()] + [round(v['q_z'] * 1e6)]
        for f, off in OFFSETS.items():
            assert math.isclose(v[f] - off, round(v[f] - off), abs_tol=1e-6), (f, v[f])
        lags.append(max(k - j for j in js))
        assert min(k - j for j in js) == 0, f'no field carries the stamp iteration {k}: {js}'
    within_one = sum(1 for lag in lags if lag <= 1) / len(lags)
    print(f'/free0/live: {rate:.1f} msgs/s, {len(got)} received, {within_one:.0%} within one source period, '
          f'max lag {max(lags)} periods')
    assert within_one >= 0.8 and max(lags) <= 5, f'field lags behind the stamp (periods): {sorted(lags)[-10:]}'

    # nothing was published while no one subscribed: the recorder's own count ≈ what arrived
    line = next(ln for ln in log.splitlines() if 'live feed: ' in ln)
    published = int(line.split('live feed: ')[1].split()[0])
    assert len(got) <= published <= len(got) + 10, (line, len(got), time.monotonic() - t_sub)

    # the bag holds every source message and no /free0/live
    bag = read_raw(tmp_path / 'bag')
    assert '/free0/live' not in bag
    for name in src.pubs:
        assert len(bag[f'/free0/{name}']) == n_pub, (name, len(bag[f'/free0/{name}']), n_pub)


def test_recorder_live_feed_off(ros_domain, rclpy_context, tmp_path):
    """``live_rate: 0``: no /free0/live publisher at all (the console then reads the topics itself)."""
    probe = Probe(rclpy_context)
    src = SourcePublisher(probe.node)
    rec = _recorder(tmp_path, '-p', 'live_rate:=0.0')
    try:
        wait_until(src.matched, WAIT, 'the recorder subscribed to the 7 source topics')
        src.start()
        time.sleep(2.0)
        assert probe.node.count_publishers('/free0/live') == 0
        assert 'recorder' in _subscribers(probe.node, '/free0/rotation')
    finally:
        src.stop()
        _stop(rec)
        probe.close()
    assert rec.returncode == 0


def test_recorder_live_feed_survives_malformed_source(ros_domain, rclpy_context, tmp_path):
    """Truncated CDR on /free0/pressure: the recorder records it, the feed goes on with
    ``pressure`` NaN (the other fields valid), the bad messages are counted, nothing dies."""
    probe = Probe(rclpy_context)
    src = SourcePublisher(probe.node, bad_pressure=True)
    rec = _recorder(tmp_path)
    got = []
    try:
        wait_until(src.matched, WAIT, 'the recorder subscribed to the 7 source topics')
        src.start()
        wait_until(lambda: probe.node.count_publishers('/free0/live') == 1, WAIT, '/free0/live')
        probe.node.create_subscription(JointState, '/free0/live', lambda raw: got.append(raw), contract.LIVE_QOS,
                                       raw=True)
        wait_until(lambda: len(got) > 50, WAIT, '50 /free0/live messages')
        src.stop()
        n_pub = src.n
        time.sleep(1.0)
    finally:
        src.stop()
        _stop(rec)
        log = (tmp_path / 'recorder.log').read_text(errors='replace')
        probe.close()
    assert rec.returncode == 0 and 'Traceback' not in log, log[-3000:]
    for raw in got:
        v = dict(zip(contract.LIVE_FIELDS, deserialize_message(raw, JointState).position))
        assert math.isnan(v['pressure']), v
        assert not math.isnan(v['rotation']) and not math.isnan(v['q_z']) and v['mode'] == 1.0, v
    line = next(ln for ln in log.splitlines() if 'live feed: ' in ln)
    assert int(line.split('published on')[1].split(', ')[1].split()[0]) >= 50, line   # malformed, counted
    bag = read_raw(tmp_path / 'bag')
    assert len(bag['/free0/pressure']) == n_pub and len(bag['/free0/rotation']) == n_pub


def test_composed_recorder_feeds_the_live_feed(ros_domain, tmp_path):
    """The recorder hosted in the composed process (fed by write_batch, not by subscriptions)
    publishes /free0/live to a subscriber: its rotation and pressure_cmd are what the bag holds
    at (or one step before) the feed message's stamp."""
    from bisect import bisect_right

    from ros_probe import RosProbe
    from test_composed_lockstep import _experiment, _run

    from free_common.cdr import decode_fluid_pressure, decode_joint_state, decode_stamp
    probe = RosProbe({'live': ('/free0/live', 'joints', 'best_effort')})
    try:
        comp = _run(_experiment(hold=2.0), tmp_path / 'composed', distributed=False)
        got = probe.since('live', 0)
    finally:
        probe.close()
    assert '/free0/live' not in comp
    assert len(got) >= 5, f'{len(got)} /free0/live messages from the composed process'

    def series(topic, field):
        out = {}
        for _t, raw in comp[topic]:
            sec, nsec = decode_stamp(raw)
            out[sec * 1_000_000_000 + nsec] = field(raw)
        keys = sorted(out)
        return keys, [out[k] for k in keys]
    rot_t, rot = series('/free0/rotation', lambda raw: decode_joint_state(raw)[1][0])
    cmd_t, cmd = series('/free0/pressure_cmd', lambda raw: decode_fluid_pressure(raw)[2])
    i_rot, i_cmd = contract.LIVE_FIELDS.index('rotation'), contract.LIVE_FIELDS.index('pressure_cmd')
    for _arr, stamp, pos, _pub in got:
        t_ns = int(round(stamp * 1e9))
        for keys, vals, i in ((rot_t, rot, i_rot), (cmd_t, cmd, i_cmd)):
            k = bisect_right(keys, t_ns + 1000) - 1          # the newest sample at the stamp
            assert pos[i] in vals[max(k - 1, 0):k + 1], (stamp, pos[i], vals[max(k - 1, 0):k + 1])
