"""System tests: where the console's live data comes from — the recorder's feed
``/free0/live`` when a recorder runs, the seven topics directly when none does, switching
at runtime both ways.  Real launched sim graphs, real DDS; the console's own /diagnostics
(``free0.source``, sampled rates) and graph introspection (who subscribes to what).

The page itself is exercised by test_console.py (its live test's graph records: the feed path).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray

sys.path.insert(0, os.path.dirname(__file__))
from console_helpers import Probe, Proc, wait_until  # noqa: E402

from free_common.diagnostics import DIAG_QOS  # noqa: E402

pytestmark = pytest.mark.system
WAIT = 60.0
SOURCES = ('rotation', 'reference', 'pressure_cmd', 'pressure', 'extension', 'controller/state', 'imu/data')


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context)
    yield p
    p.close()


class ConsoleDiag:
    def __init__(self, probe):
        self.arrays = probe.collect(DiagnosticArray, '/diagnostics', DIAG_QOS)

    def values(self) -> dict:
        for _t, arr in reversed(self.arrays):
            for st in arr.status:
                if st.name == '/console':
                    return {kv.key: kv.value for kv in st.values}
        return {}

    def wait(self, cond, what):
        wait_until(lambda: cond(self.values()), WAIT, what + f' (console diagnostics: {self.values()})')


def _rate(v, key) -> float:
    try:
        return float(v.get(key, 0.0))
    except ValueError:
        return 0.0


def _streaming(v) -> bool:
    """Every series of /free0 taken at ≥ 20 rows/s (feed and direct alike sample at 50 Hz)."""
    return all(_rate(v, f'free0.{k}_hz') >= 20.0 for k in
               ('rotation', 'reference', 'pressure_cmd', 'pressure', 'extension', 'terms', 'quaternion'))


def _subscribers(probe, topic) -> set:
    return {i.node_name for i in probe.node.get_subscriptions_info_by_topic(topic)}


def _graph(tmp_path, *extra):
    g = Proc(['launch', 'sim', '--set', 'clock_mode=realtime', '--set', 'simulator.imu_rate=500.0',
              '--set', 'controller.sensor_timeout=5.0', *extra, '--out', str(tmp_path / 'run')],
             tmp_path / 'graph.log')
    g.wait_line('sim graph running', WAIT)
    return g


def _console(tmp_path):
    con = Proc(['console', '--port', '0', '--channels', '0', '--runs', str(tmp_path)], tmp_path / 'console.log')
    con.wait_line('console: serving ', WAIT)
    return con


def test_console_reads_the_recorders_feed(ros_domain, tmp_path, probe):
    """Default graph (records): the console subscribes to /free0/live and to none of the 500 Hz topics."""
    diag = ConsoleDiag(probe)
    graph = _graph(tmp_path)
    con = None
    try:
        con = _console(tmp_path)
        diag.wait(lambda v: v.get('free0.source') == 'feed' and _streaming(v), 'the console on the feed, streaming')
        assert 'console' in _subscribers(probe, '/free0/live')
        # the console starts direct and switches within ~1 s; its destroyed readers leave the
        # probe's graph view when discovery says so (asynchronous): wait for that, then check
        wait_until(lambda: all('console' not in _subscribers(probe, f'/free0/{s}') for s in SOURCES), WAIT,
                   "the console's direct subscriptions gone")
        for s in SOURCES:
            subs = _subscribers(probe, f'/free0/{s}')
            assert 'recorder' in subs, (s, subs)
            assert 'console' not in subs, (s, subs)
        # (no rate bound here: direct sampling is 50 Hz too, so only the subscriptions above tell
        # the paths apart; a rate taken right after the console's start-up can be bursty)
        v = diag.values()
        assert v.get('bad_samples') == '0', v
        assert 'live data from /free0/live' in con.output()
    finally:
        if con is not None:
            con.stop()
        graph.stop()
    assert 'Traceback' not in con.output(), con.output()[-3000:]


def test_console_direct_without_recorder_and_switches(ros_domain, tmp_path, probe):
    """``record: false``: the console samples the topics itself (``direct``) and shows data; a
    recorder started later takes it to the feed (direct subscriptions gone), its stop back to direct."""
    diag = ConsoleDiag(probe)
    graph = _graph(tmp_path, '--no-record')
    con = rec = None
    try:
        con = _console(tmp_path)
        diag.wait(lambda v: v.get('free0.source') == 'direct' and _streaming(v), 'the console direct, streaming')
        assert probe.node.count_publishers('/free0/live') == 0
        for s in SOURCES:
            assert 'console' in _subscribers(probe, f'/free0/{s}'), s

        rec = subprocess.Popen([sys.executable, '-u', '-m', 'free_recording.recorder', '--ros-args',
                                '-p', f'bag_path:={tmp_path / "bag"}', '-p', 'regex:=^/free0/'],
                               stdout=open(tmp_path / 'recorder.log', 'w'), stderr=subprocess.STDOUT,
                               start_new_session=True)
        diag.wait(lambda v: v.get('free0.source') == 'feed', 'the console switching to the feed')
        wait_until(lambda: all('console' not in _subscribers(probe, f'/free0/{s}') for s in SOURCES), WAIT,
                   "the console's direct subscriptions gone")
        diag.wait(_streaming, 'the console streaming from the feed')

        os.killpg(rec.pid, signal.SIGINT)
        rec.wait(30)
        diag.wait(lambda v: v.get('free0.source') == 'direct' and _streaming(v),
                  'the console back on the topics after the recorder stopped')
        assert 'console' in _subscribers(probe, '/free0/rotation')
        out = con.output()
        assert out.count('live data from /free0/live') == 1 and out.count('sampling the topics directly') == 1, out

        # a SIGKILLed recorder: no goodbye, so its publisher stays in the graph until its DDS
        # lease ends; the console goes direct once the feed is silent, not when the graph says so
        rec = subprocess.Popen([sys.executable, '-u', '-m', 'free_recording.recorder', '--ros-args',
                                '-p', f'bag_path:={tmp_path / "bag2"}', '-p', 'regex:=^/free0/'],
                               stdout=open(tmp_path / 'recorder2.log', 'w'), stderr=subprocess.STDOUT,
                               start_new_session=True)
        diag.wait(lambda v: v.get('free0.source') == 'feed' and _streaming(v), 'the console on the second feed')
        os.killpg(rec.pid, signal.SIGKILL)
        rec.wait(30)
        t_kill = time.monotonic()
        diag.wait(lambda v: v.get('free0.source') == 'direct' and _streaming(v),
                  'the console back on the topics after the recorder was killed')
        took = time.monotonic() - t_kill
        out = con.output()
        assert '/free0/live silent for 3 s (its recorder gone?): sampling the topics directly' in out, out
        assert took < 15.0, f'{took:.1f} s to notice the silent feed'
        print(f'SIGKILLed recorder: console direct and streaming {took:.1f} s after the kill')
    finally:
        if rec is not None and rec.poll() is None:
            os.killpg(rec.pid, signal.SIGKILL)
        if con is not None:
            con.stop()
        graph.stop()
    assert 'Traceback' not in con.output(), con.output()[-3000:]
