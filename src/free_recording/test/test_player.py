"""player: timing core on a fake clock (exact), and real DDS playback in-process and between processes."""
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from free_analysis.bag import synth as sb
from free_analysis.bag.data import BagError
from free_analysis.bag.reader import BagReader
from free_analysis.bag.types import typestore

from free_recording import player as P


class FakeClock:
    def __init__(self):
        self.t = 100.0
        self.hooks = []          # (time, fn) run once when the clock passes time

    def now(self):
        return self.t

    def sleep(self, dt):
        self.t += max(dt, 1e-6)
        for h in list(self.hooks):
            if self.t >= h[0]:
                self.hooks.remove(h)
                h[1]()


def _source(times_ns, topic='/a'):
    return lambda: ((t, topic, b'%d' % i) for i, t in enumerate(times_ns))


def _run(times_ns, **kw):
    clk = FakeClock()
    out = []
    pb = P.Playback(_source(times_ns), lambda topic, data: out.append((clk.now(), data)), now=clk.now,
                    sleep=clk.sleep, **kw)
    return pb, clk, out


def test_playback_timing_is_faithful_with_rate_factor():
    times = [0, 10_000_000, 30_000_000, 1_000_000_000, 1_000_000_001]
    pb, clk, out = _run(times, rate=2.0)
    st = pb.run()
    rel = [t - out[0][0] for t, _ in out]
    assert rel == pytest.approx([0.0, 0.005, 0.015, 0.5, 0.5000000005], abs=1e-6)
    assert st.published == 5 and st.max_lateness_s < 1e-5


def test_playback_start_offset_skips_and_shifts():
    times = [0, 10_000_000, 30_000_000, 60_000_000]
    pb, clk, out = _run(times, start_offset=0.02)
    start = clk.now()
    pb.run()
    assert [d for _, d in out] == [b'2', b'3']
    assert [t - start for t, _ in out] == pytest.approx([0.01, 0.04], abs=1e-6)


def test_playback_pause_and_resume_shift_the_rest():
    times = [0, 100_000_000, 200_000_000, 300_000_000]
    pb, clk, out = _run(times)
    start = clk.now()
    clk.hooks.append((start + 0.15, pb.pause))
    clk.hooks.append((start + 1.15, pb.resume))     # paused for 1 s
    pb.run()
    rel = [t - start for t, _ in out]
    assert rel == pytest.approx([0.0, 0.1, 1.2, 1.3], abs=0.06)   # resolution: the 50 ms sleep slice
    assert rel[3] - rel[2] == pytest.approx(0.1, abs=1e-6)


def test_playback_starts_paused_and_loops_until_stopped():
    times = [0, 50_000_000]
    pb, clk, out = _run(times, loop=True, paused=True)
    start = clk.now()
    clk.hooks.append((start + 0.5, pb.resume))
    seen = []
    orig = pb.publish

    def publish(topic, data):
        orig(topic, data)
        seen.append(data)
        if len(seen) == 6:
            pb.stop()
    pb.publish = publish
    st = pb.run()
    assert seen == [b'0', b'1'] * 3 and st.loops == 2 and st.stopped
    assert out[0][0] - start >= 0.5


def test_playback_clock_follows_bag_time():
    times = [5_000_000_000 + k * 10_000_000 for k in range(101)]   # 1 s of bag time from 5 s
    clk = FakeClock()
    ticks = []
    pb = P.Playback(_source(times), lambda *a: None, rate=0.5, clock=lambda t: ticks.append((clk.now(), t)),
                    clock_hz=20.0, now=clk.now, sleep=clk.sleep)
    start = clk.now()
    pb.run()
    assert 35 <= len(ticks) <= 45                      # 2 s wall at 20 Hz
    assert ticks[0][1] == pytest.approx(5_000_000_000, abs=2e6)
    for w, b in ticks:
        assert b == pytest.approx(5e9 + (w - start) * 0.5 * 1e9, abs=1e3)
    assert all(b2 >= b1 for (_, b1), (_, b2) in zip(ticks, ticks[1:]))


def test_selection_and_remap_helpers():
    avail = ['/free0/pressure', '/free0/rotation', '/free0/imu/data', '/clock']
    assert P.select_topics(avail, regex='free0/(p|r)') == ['/free0/pressure', '/free0/rotation']
    assert P.select_topics(avail, exclude=['/clock']) == avail[:3]
    with pytest.raises(BagError, match='not in the bag'):
        P.select_topics(avail, topics=['/nope'])
    rm = P.parse_remaps(['/free0/pressure:=/x/p', '/free0:=/free1'])
    assert P.remap_topic('/free0/pressure', rm) == '/x/p'
    assert P.remap_topic('/free0/imu/data', rm) == '/free1/imu/data'
    assert P.remap_topic('/free00/a', rm) == '/free00/a' and P.remap_topic('/clock', rm) == '/clock'
    for bad in (['nope'], ['a:=/b']):
        with pytest.raises(ValueError):
            P.parse_remaps(bad)
    with pytest.raises(ValueError):
        P.Playback(lambda: iter(()), lambda *a: None, rate=0)


# ---------------------------------------------------------------------------- real DDS
def _bag(path, n=120, rate=200.0):
    t = 2.0 + np.arange(n) / rate
    sb.write_series_bag(path, pressure=(t, 1e3 * np.arange(n)), rotation=(t, 1e-3 * np.arange(n)),
                        imu=(t, np.zeros(n)))
    return t


class _Sub:
    """Raw subscriptions in the test's context, spun in a thread."""

    def __init__(self, context, topics):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        self.node = Node('test_sub', context=context)
        self.got = {t: [] for t in topics}
        self.clock = []
        for t, cls in topics.items():
            self.node.create_subscription(cls, t, lambda d, t=t: self.got[t].append((time.monotonic(), d)),
                                          QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        self.node.create_subscription(Clock, '/clock',
                                      lambda m: self.clock.append(m.clock.sec + m.clock.nanosec * 1e-9), 10)
        self.ex = SingleThreadedExecutor(context=context)
        self.ex.add_node(self.node)
        self.stop = False
        self.th = threading.Thread(target=self._spin, daemon=True)
        self.th.start()

    def _spin(self):
        while not self.stop:
            self.ex.spin_once(timeout_sec=0.02)

    def close(self):
        self.stop = True
        self.th.join(timeout=5)
        self.ex.shutdown()
        self.node.destroy_node()


def test_player_in_process_selection_remap_bytes_and_clock(rclpy_context, tmp_path):
    from sensor_msgs.msg import FluidPressure, JointState
    t = _bag(tmp_path / 'bag')
    with BagReader(tmp_path / 'bag') as r:
        raw = {}
        for _, topic, _, data in r.iter_raw():
            raw.setdefault(topic, []).append(data)
    sub = _Sub(rclpy_context, {'/free1/pressure': FluidPressure, '/free0/rotation': JointState})
    opts = P.PlayOptions(topics=['/free0/pressure', '/free0/rotation'], remap=['/free0/pressure:=/free1/pressure'],
                         rate=2.0, clock_hz=50.0, wait_for_subscribers=10.0)
    pl = P.PlayerNode(tmp_path / 'bag', opts, context=rclpy_context)
    try:
        assert set(pl.out_names.values()) == {'/free1/pressure', '/free0/rotation'}
        t0 = time.monotonic()
        st = pl.play()
        wall = time.monotonic() - t0
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and min(len(v) for v in sub.got.values()) < len(t):
            time.sleep(0.02)
    finally:
        pl.close()
        sub.close()
    assert st.published == 2 * len(t)
    assert [d for _, d in sub.got['/free1/pressure']] == raw['/free0/pressure']      # byte-identical, in order
    assert [d for _, d in sub.got['/free0/rotation']] == raw['/free0/rotation']
    span = (t[-1] - t[0]) / 2.0
    assert wall >= 0.95 * span                       # never faster than the recording / rate
    assert sub.clock and min(sub.clock) >= t[0] - 1e-6 and max(sub.clock) <= t[-1] + 0.05
    assert all(b >= a for a, b in zip(sub.clock, sub.clock[1:]))


def test_player_pause_topic(rclpy_context, tmp_path):
    from rclpy.node import Node
    from sensor_msgs.msg import FluidPressure
    from std_msgs.msg import Bool
    _bag(tmp_path / 'bag', n=40)
    sub = _Sub(rclpy_context, {'/free0/pressure': FluidPressure})
    ctl = Node('test_ctl', context=rclpy_context)
    pub = ctl.create_publisher(Bool, '/free_player/pause', 10)
    pl = P.PlayerNode(tmp_path / 'bag', P.PlayOptions(topics=['/free0/pressure'], paused=True,
                                                      wait_for_subscribers=10.0), context=rclpy_context)
    th = threading.Thread(target=pl.play, daemon=True)
    try:
        th.start()
        deadline = time.monotonic() + 10
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.4)
        assert sub.got['/free0/pressure'] == []          # paused: nothing published
        assert pl.playback.paused
        pub.publish(Bool(data=False))
        th.join(timeout=20)
        assert not th.is_alive()
        deadline = time.monotonic() + 5
        while len(sub.got['/free0/pressure']) < 40 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert len(sub.got['/free0/pressure']) == 40
    finally:
        pl.stop()
        th.join(timeout=5)
        pl.close()
        ctl.destroy_node()
        sub.close()


def test_player_cli_between_processes(rclpy_context, tmp_path):
    from sensor_msgs.msg import JointState
    t = _bag(tmp_path / 'bag', n=60)
    sub = _Sub(rclpy_context, {'/free7/rotation': JointState})
    code = ('import sys; from free_recording.player import main; '
            f'sys.exit(main([{str(tmp_path / "bag")!r}, "--topics", "/free0/rotation", "--remap", "/free0:=/free7", '
            '"--rate", "4", "--wait-subscribers", "15", "--delay", "0.2", "--no-keyboard"]))')
    try:
        proc = subprocess.run([sys.executable, '-c', code], env=dict(os.environ), capture_output=True, text=True,
                              timeout=60, stdin=subprocess.DEVNULL)
        assert proc.returncode == 0, proc.stderr
        assert 'published 60 messages' in proc.stderr
        deadline = time.monotonic() + 5
        while len(sub.got['/free7/rotation']) < 60 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        sub.close()
    vals = [typestore().deserialize_cdr(d, 'sensor_msgs/msg/JointState').position[0]
            for _, d in sub.got['/free7/rotation']]
    assert vals == pytest.approx(1e-3 * np.arange(60))
    assert len(t) == 60


def test_player_discovers_the_graph_before_the_first_command(rclpy_context, tmp_path):
    """With command topics in the bag: no driver on the graph, the discovery lasts at least its
    minimum and blocks nothing; a driver on the graph ends it, the command topics blocked."""
    from rclpy.node import Node
    n = 20
    t = 1.0 + np.arange(n) / 100.0
    sb.write_series_bag(tmp_path / 'bag', pressure_cmd=(t, np.full(n, 1e3)), rotation=(t, np.zeros(n)))
    pl = P.PlayerNode(tmp_path / 'bag', P.PlayOptions(discovery=0.5), context=rclpy_context)
    try:
        pl.discover()
        assert time.monotonic() - pl._created >= 0.5
        assert not pl.blocked
    finally:
        pl.close()
    reg = Node('regulator', context=rclpy_context)
    pl = P.PlayerNode(tmp_path / 'bag', P.PlayOptions(discovery=60.0), context=rclpy_context)
    try:
        t0 = time.monotonic()
        pl.discover()
        assert pl.blocked == {'/free0/pressure_cmd'}
        assert time.monotonic() - t0 < 30.0          # ended at the driver, not at the 60 s minimum
        st = pl.play()
        assert st.published == n and st.per_topic == {'/free0/rotation': n} and pl.held == 0
    finally:
        pl.close()
        reg.destroy_node()


def test_player_cli_bad_bag(tmp_path):
    code = f'import sys; from free_recording.player import main; sys.exit(main([{str(tmp_path / "x")!r}]))'
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 2 and "play: configuration error" in proc.stderr and 'Traceback' not in proc.stderr
