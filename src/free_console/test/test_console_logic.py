"""Console logic without rclpy: rolling buffers, vent latch, token, page input, JointState CDR,
experiment program, runs listing."""
import asyncio
import json
import math

import numpy as np
import pytest
from free_console.buffers import ChannelBuffers, RollingSeries
from free_console.jointstate import decode_joint_state
from free_console.program import ExperimentProgram
from free_console.runs import list_runs
from free_console.safety import Refused, TokenGuard, VentLatch, is_loopback, parse_number

from free_bringup.experiment.schedules import Experiment, step_sequence
from free_common.cdr import CdrError, JointStateEncoder


def test_rolling_series_wraps_and_windows():
    s = RollingSeries(('a',), capacity=100)
    for k in range(250):
        s.append(k * 0.02, float(k))
    assert len(s) == 100
    rows = s.rows()
    assert rows[0, 1] == 150 and rows[-1, 1] == 249 and np.all(np.diff(rows[:, 0]) > 0)
    w = s.window(1.0)                      # last second: t >= 4.98 - 1.0
    assert w[0, 0] == pytest.approx(3.99, abs=0.011) and w[-1, 1] == 249
    thin = s.window(10.0, max_points=10)
    assert len(thin) <= 10 and thin[-1, 1] == 249      # newest always kept
    with pytest.raises(ValueError):
        s.append(0.0, 1.0, 2.0)


def test_rolling_series_since_gives_each_row_once():
    s = RollingSeries(('a',), capacity=100)
    rows, cur = s.since(0)
    assert len(rows) == 0 and cur == 0
    for k in range(30):
        s.append(k * 0.02, float(k))
    rows, cur = s.since(0)
    assert cur == 30 and rows[:, 1].tolist() == list(range(30))
    s.append(0.6, 30.0)
    rows, cur = s.since(cur)
    assert cur == 31 and rows[:, 1].tolist() == [30.0]
    assert len(s.since(cur)[0]) == 0
    for k in range(31, 300):                 # the ring overwrote what was not taken: newest 100 only
        s.append(k * 0.02, float(k))
    rows, cur = s.since(31)
    assert cur == 300 and rows[:, 1].tolist() == list(range(200, 300))


def test_rolling_series_since_matches_the_values_appended_for_every_cursor_and_fill():
    """Against a plain list of what was appended: every fill level around the ring's size
    (no wrap, wrap at the end, exactly full, overwritten), every cursor."""
    cap = 7
    for total in range(0, 3 * cap + 2):
        s = RollingSeries(('a',), capacity=cap)
        for k in range(total):
            s.append(float(k), float(k))
        for cursor in range(0, total + 2):
            rows, cur = s.since(cursor)
            assert cur == total
            assert rows[:, 1].tolist() == [float(k) for k in range(total)][max(cursor, total - cap):], (total, cursor)


def test_live_feed_sends_only_new_rows_and_resets_on_view_change():
    from free_console.livefeed import SERIES, LiveFeed
    bufs = {0: ChannelBuffers(0), 1: ChannelBuffers(1)}
    view = {'ch': 0, 'window': 10.0, 'paused': False}
    sent = []

    async def send(text, ack):
        sent.append(text)
    feed = LiveFeed(bufs, view)
    feed.attach(send)
    assert feed.payload() is None                       # no data yet
    b = bufs[0]
    for k in range(1000):                               # 20 s at 50 Hz
        t = k * 0.02
        b.add('rotation', t, math.radians(10.0))
        b.add('pressure', t, 1000.0 * k)
        b.add('quaternion', t, 1.0, 0.0, 0.0, 0.0)
    m = feed.payload()
    k_rot = [s[0] for s in SERIES].index('rotation')
    k_p = [s[0] for s in SERIES].index('pressure')
    assert m['reset'] and m['now'] == pytest.approx(19.98)
    pts = m['series'][k_rot]
    assert pts[0][0] >= 19.98 - 10.0 - 1e-9 and len(pts) == 501 and pts[-1][1] == pytest.approx(10.0)
    assert 'φ=  10.00°' in m['readout'] and m['R'] == [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    assert feed.payload() is None                       # nothing new: nothing to send
    b.add('pressure', 20.0, 5000.0)
    m = feed.payload()
    assert not m['reset'] and m['series'][k_p] == [[20.0, 5.0]]          # kPa
    assert all(not pts for k, pts in enumerate(m['series']) if k != k_p)
    assert 'R' not in m                                 # the cap did not move
    from free_console.livefeed import READOUT_EVERY
    readouts = []
    for k in range(READOUT_EVERY):                      # the readout follows within READOUT_EVERY frames
        b.add('pressure', 20.0 + 0.001 * (k + 1), 5000.0)
        readouts.append(feed.payload().get('readout'))
    assert sum(r is not None for r in readouts) == 1 and 'p=   0.73 psi' in [r for r in readouts if r][0]
    view['paused'] = True
    b.add('pressure', 20.02, 6000.0)
    assert feed.payload() is None
    view['paused'] = False
    assert feed.payload()['series'][k_p] == [[20.02, 6.0]]   # what came while paused follows
    view['ch'] = 1
    bufs[1].add('rotation', 3.0, 0.0)
    m = feed.payload()
    assert m['reset'] and m['series'][k_rot] == [[3.0, 0.0]]
    view['window'] = 5.0
    assert feed.payload()['reset']
    async def frames(n):
        out = []
        for _ in range(n):
            out.append(await feed.frame())
        await asyncio.sleep(0.01)          # the sends run as tasks
        return out
    assert asyncio.run(frames(1)) == [False] and sent == []   # nothing new since the reset
    bufs[1].add('rotation', 3.02, 0.0)
    assert asyncio.run(frames(1)) == [True]
    assert len(sent) == 1
    m = json.loads(sent[0])
    assert m['series'][k_rot] == [[3.02, 0.0]] and m['ack'] == 1     # every frame asks (no post)
    feed.attach(send)                                  # a new socket: the whole window again
    bufs[1].add('rotation', 3.04, 0.0)
    assert asyncio.run(frames(1)) == [True]
    m = json.loads(sent[-1])
    assert m['reset'] and [p[0] for p in m['series'][k_rot]] == [3.0, 3.02, 3.04]
    feed.detach()
    bufs[1].add('rotation', 3.06, 0.0)
    assert asyncio.run(frames(1)) == [False] and len(sent) == 2      # no socket: nothing sent


def test_live_feed_holds_frames_while_the_browser_has_not_answered():
    from free_console.livefeed import MAX_IN_FLIGHT, SERIES, LiveFeed
    buf = ChannelBuffers(0)
    view = {'ch': 0, 'window': 10.0, 'paused': False}
    answered = []

    async def run():
        gate = asyncio.Event()               # the browser's replies: held until set

        async def send(text, ack):
            await gate.wait()
            answered.append(text)
        feed = LiveFeed({0: buf}, view)
        feed.attach(send)
        sent = []
        for k in range(10):                  # one new sample per frame tick
            buf.add('pressure', k * 0.04, 1000.0 * k)
            sent.append(await feed.frame())
            await asyncio.sleep(0)
        assert sent.count(True) == MAX_IN_FLIGHT and feed.held == 10 - MAX_IN_FLIGHT
        gate.set()
        await asyncio.sleep(0.01)
        assert feed.in_flight == 0 and len(answered) == MAX_IN_FLIGHT
        assert await feed.frame()            # the held rows go in the next frame, together
        await asyncio.sleep(0.01)
        m = json.loads(answered[-1])
        k_p = [s[0] for s in SERIES].index('pressure')
        assert [p[0] for p in m['series'][k_p]] == [round(k * 0.04, 3) for k in range(MAX_IN_FLIGHT, 10)]
    asyncio.run(run())


def test_channel_buffers_latest_time():
    b = ChannelBuffers(0)
    assert b.latest_time() is None
    b.add('pressure', 1.0, 5.0)
    b.add('rotation', 2.0, 0.1)
    assert b.latest_time() == 2.0 and b.counts['pressure'] == 1


def test_vent_latch_refuses_until_rearmed():
    t = [0.0]
    latch = VentLatch(clock=lambda: t[0])
    latch.check_may_pressurise('set-point')
    assert latch.vent('tab1') and not latch.vent('tab2')     # idempotent, first one counts
    with pytest.raises(Refused, match='latched'):
        latch.check_may_pressurise('set-point')
    assert latch.rearm() and not latch.latched
    latch.check_may_pressurise('set-point')


def test_token_guard():
    assert is_loopback('127.0.0.1') and is_loopback('::1') and is_loopback('localhost')
    assert not is_loopback('0.0.0.0') and not is_loopback('192.168.1.5') and not is_loopback('')
    local = TokenGuard('127.0.0.1')
    assert not local.required
    local.check(None)
    g = TokenGuard('0.0.0.0')
    assert g.required and len(g.token) >= 16
    with pytest.raises(Refused, match='token'):
        g.check('')
    with pytest.raises(Refused, match='wrong token'):
        g.check(g.token + 'x')
    g.check(g.token)
    assert TokenGuard('0.0.0.0', 'a-chosen-token').token == 'a-chosen-token'
    with pytest.raises(ValueError, match='at least 12 characters'):
        TokenGuard('0.0.0.0', 'abc')              # beyond loopback a guessable token is refused
    assert TokenGuard('127.0.0.1', 'abc').token == 'abc'


def test_console_cli_refuses_listening_beyond_loopback_with_a_short_token(capsys):
    from free_console.node import cli_main
    assert cli_main(['--listen', '192.168.1.5', '--token', 'abc']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'at least 12 characters' in err


@pytest.mark.parametrize('text, why', [('abc', 'not a number'), ('nan', 'finite'), ('inf', 'finite'),
                                       ('', 'not a number'), (None, 'required'), (True, 'required')])
def test_parse_number_refuses_bad_input(text, why):
    with pytest.raises(Refused, match=why):
        parse_number(text, 'kp')


def test_parse_number_limits():
    assert parse_number(' 12.5 ', 'x') == 12.5 and parse_number(3, 'x') == 3.0
    with pytest.raises(Refused, match='above'):
        parse_number('70000', 'p_max', hi=68947.6)


def test_decode_joint_state_matches_encoder():
    enc = JointStateEncoder(b'frame', ['error', 'error_rate', 'p_term'])
    raw = enc.encode(12, 500_000_000, (1.0, -2.5, 3.25), (0.5, 0.25, 0.125))
    t, pos, vel = decode_joint_state(raw)
    assert t == pytest.approx(12.5) and pos == (1.0, -2.5, 3.25) and vel == (0.5, 0.25, 0.125)
    with pytest.raises(CdrError):
        decode_joint_state(raw[:30])
    with pytest.raises(CdrError):
        decode_joint_state(b'\x00\x00')


def test_decode_joint_state_from_rclpy_serialisation():
    from rclpy import serialization as rclpy_ser  # the real rclpy wheels: a dependency, never skipped
    from sensor_msgs.msg import JointState
    m = JointState(name=['extension', 'rotation'], position=[0.01, 0.7], velocity=[0.0, -1.0])
    m.header.stamp.sec, m.header.stamp.nanosec = 3, 250_000_000
    t, pos, vel = decode_joint_state(rclpy_ser.serialize_message(m))
    assert t == 3.25 and pos == (0.01, 0.7) and vel == (0.0, -1.0)


def test_experiment_program_sends_commands_on_time_and_stops():
    exp = Experiment(name='e', description='', kind='steps', params_set='x',
                     commands=step_sequence([0.5, 1.0, 0.2], 2.0), duration=6.0)
    prog = ExperimentProgram.start(exp, now=100.0, lead=0.0)
    assert len(prog.due(100.0)) == 1 and prog.due(100.5) == []
    assert len(prog.due(102.0)) == 1
    prog.stop()
    assert prog.due(110.0) == [] and prog.finished(101.0) and 'stopped after 2/3' in prog.progress(110.0)
    sweep = Experiment(name='s', description='', kind='sweep', params_set='x')
    with pytest.raises(Refused, match='open-loop'):
        ExperimentProgram.start(sweep, 0.0)


def test_list_runs(tmp_path):
    (tmp_path / 'a').mkdir()
    (tmp_path / 'a' / 'metrics.json').write_text(json.dumps({'experiment': 'fig6_16', 'steps': [
        {'rise_time_s': 0.41, 'overshoot_pct': 3.0, 'settling_time_s': 1.2,
         'steady_state_error_rad': math.radians(0.2)}]}))
    (tmp_path / 'b').mkdir()
    (tmp_path / 'b' / 'metrics.json').write_text('{broken')
    (tmp_path / 'empty').mkdir()
    runs = {r.name: r for r in list_runs(tmp_path)}
    assert set(runs) == {'a', 'b'}
    fig = runs['a'].figures()
    assert 'fig6_16' in fig and 'rise_time=0.41 s' in fig and 'steady_state_error=0.2°' in fig
    assert 'unreadable' in runs['b'].figures()
    assert list_runs(tmp_path / 'missing') == []


def test_run_view_says_why_a_step_is_not_ok(tmp_path):
    """A step the report judged not ok shows its problems in the run list, an ok one does not."""
    from free_analysis.bag import synth as sb
    from free_analysis.report import report_run
    t = np.arange(0.0, 6.0, 0.002)
    ref = np.where(t < 3.0, 30.0, 60.0) * math.pi / 180
    ref[0] = 0.0
    phi = ref + np.where(t >= 3.0, math.radians(1.0) * np.sin(2 * math.pi * 7.0 * t), 0.0)   # 2° p-p, 7 Hz
    sb.write_series_bag(tmp_path / 'r' / 'bag', metadata=sb.run_metadata(setpoints_deg=(30.0, 60.0)),
                        rotation=(t, phi), reference=(t, ref))
    report_run(tmp_path / 'r', plot=False)
    fig = list_runs(tmp_path)[0].figures()
    one, two = fig.split('step 1:')[1].split('step 2:')
    assert 'NOT OK' not in one
    assert 'NOT OK: oscillating, 2 deg p-p at 7 Hz, sustained' in two


def test_live_feed_with_post_asks_one_reply_in_ack_every_frames():
    """With a fire-and-forget ``post``, one frame in ACK_EVERY is awaited (the probe); with the
    browser not answering, at most MAX_IN_FLIGHT probes are out, so the frames in the pipe
    stay bounded, and what was held goes in the next frame once the replies come."""
    from free_console.livefeed import ACK_EVERY, MAX_IN_FLIGHT, SERIES, LiveFeed
    buf = ChannelBuffers(0)
    view = {'ch': 0, 'window': 10.0, 'paused': False}
    answered, posted = [], []

    async def run():
        gate = asyncio.Event()

        async def send(text, ack):
            await gate.wait()
            answered.append((text, ack))

        async def post(text):
            posted.append(text)
        feed = LiveFeed({0: buf}, view)
        feed.attach(send, post)
        sent = []
        for k in range(30):
            buf.add('pressure', k * 0.04, 1000.0 * k)
            sent.append(await feed.frame())
            await asyncio.sleep(0)
        bound = (MAX_IN_FLIGHT - 1) * ACK_EVERY + 1     # the last probe is the bound's last frame
        assert sent.count(True) == bound and sent[:bound] == [True] * bound
        assert feed.in_flight == MAX_IN_FLIGHT and len(posted) == bound - MAX_IN_FLIGHT
        assert feed.held == 30 - bound
        gate.set()
        await asyncio.sleep(0.01)
        assert feed.in_flight == 0 and len(answered) == MAX_IN_FLIGHT
        assert [json.loads(t)['ack'] for t, _a in answered] == [a for _t, a in answered] == [
            1 + k * ACK_EVERY for k in range(MAX_IN_FLIGHT)]      # the probe names its reply
        assert all('ack' not in json.loads(t) for t in posted)
        assert await feed.frame()                    # held rows, together, in the next frame
        await asyncio.sleep(0.01)
        assert bound % ACK_EVERY != 0                 # so that next frame is posted, not a probe
        m = json.loads(posted[-1])
        k_p = [s[0] for s in SERIES].index('pressure')
        assert [p[0] for p in m['series'][k_p]] == [round(k * 0.04, 3) for k in range(bound, 30)]
    asyncio.run(run())


@pytest.mark.parametrize('mode,vented,fault,tag', [
    ('active', False, '', 'active'),
    ('active', True, '', 'active'),               # latched, the controller not yet disabled: says so
    ('waiting', False, '', 'waiting'),
    ('no controller', False, '', 'no controller'),
    ('FAULT', True, 'FAULT (disabled by request): commanding 0 Pa until ~/enable', 'FAULT: vented'),
    ('FAULT', False, 'FAULT (disabled by request): commanding 0 Pa until ~/enable', 'FAULT: disabled by request'),
    ('FAULT', False, 'FAULT (IMU silent for more than 0.5 s (sensor fault: last sample received 0.7 s ago, '
                     'stamped 0.7 s ago)): commanding 0 Pa until ~/enable', 'FAULT: IMU silent for more than 0.5 s'),
    ('FAULT', False, 'ok', 'FAULT'),
    ('FAULT', False, '', 'FAULT'),
])
def test_mode_tag_says_why_the_controller_is_not_controlling(mode, vented, fault, tag):
    from free_console.livefeed import mode_tag
    assert mode_tag(mode, vented, fault) == tag


def test_readout_shows_the_mode_beside_phi_and_marks_stopped_data_stale():
    """While vented the readout carries the mode beside φ (in red); when the data stops, the
    readout alone follows within READOUT_EVERY frames and says how old the values are."""
    from free_console.livefeed import READOUT_EVERY, STALE_AFTER, LiveFeed
    b = ChannelBuffers(0)
    view = {'ch': 0, 'window': 10.0, 'paused': False}
    st = {'tag': 'active', 'ages': {}}
    feed = LiveFeed({0: b}, view, status=lambda ch: (st['tag'], dict(st['ages'])))
    b.add('rotation', 0.0, math.radians(39.99))
    b.add('reference', 0.0, math.radians(40.0))
    st['ages'] = {'rotation': 0.01, 'reference': 0.01}
    m = feed.payload()
    assert 'φ=  39.99° (active)' in m['readout'] and not m['alarm']
    st['tag'] = 'FAULT: vented'                       # VENT ALL: the FREE deflates, samples keep coming
    seen = []
    for k in range(1, 2 * READOUT_EVERY + 1):
        b.add('rotation', 0.02 * k, math.radians(12.3))
        m = feed.payload()
        if 'readout' in m:
            seen.append((m['readout'], m['alarm']))
    assert seen and seen[-1][1] and 'φ=  12.30° (FAULT: vented)' in seen[-1][0]
    assert 'φ_d=  40.00°' in seen[-1][0] and 'stale' not in seen[-1][0]
    # the data stops: nothing new to draw, but the readout turns stale within READOUT_EVERY frames
    st['ages'] = {'rotation': STALE_AFTER + 4.2, 'reference': STALE_AFTER + 4.2}
    msgs = [feed.payload() for _ in range(READOUT_EVERY)]
    sent = [x for x in msgs if x is not None]
    assert len(sent) == 1 and 'series' not in sent[0] and sent[0]['alarm']
    assert 'φ=  12.30° (FAULT: vented, stale 5 s)' in sent[0]['readout']
    assert 'φ_d=  40.00° (stale 5 s)' in sent[0]['readout']
    assert all(feed.payload() is None for _ in range(2 * READOUT_EVERY))   # unchanged: not re-sent


def test_channel_readout_status_takes_the_fault_from_its_own_controller():
    """The FAULT reason comes from this channel's controller's /diagnostics, not another's;
    the console's own vent latch wins."""
    import time
    from types import SimpleNamespace

    from free_console.channel import Channel
    now = time.monotonic()
    node = SimpleNamespace(latch=SimpleNamespace(latched=False), diagnostics={
        '/free1/controller: controller': (1, 'FAULT (plant fault: rotation 3.100 rad): commanding 0 Pa', now),
        '/free0/controller: controller': (1, 'FAULT (disabled by request): commanding 0 Pa until ~/enable', now)})
    chan = SimpleNamespace(node=node, ns='/free0', last_rx={'rotation': now - 3.0}, mode=lambda: 'FAULT')
    chan.estimate = lambda: ''
    tag, ages, _ = Channel.readout_status(chan)
    assert tag == 'FAULT: disabled by request' and 3.0 <= ages['rotation'] < 60.0
    node.latch.latched = True
    assert Channel.readout_status(chan)[0] == 'FAULT: vented'


def test_vented_console_answers_imu_samples_only_where_no_controller_is_in_fault():
    """While latched the console answers every IMU sample with 0 Pa (a lockstep simulator keeps
    stepping) only on a channel whose controller does not answer them itself: a controller
    state saying FAULT, received just now, means it does (and the console's answer at 500 Hz
    cost ~40 % of a core); a stale state (the controller gone) or one still saying active
    does not."""
    import time
    from types import SimpleNamespace

    from free_console.node import ConsoleNode
    latch = VentLatch()
    node = SimpleNamespace(latch=latch, ECHO_NOT_NEEDED_AGE=ConsoleNode.ECHO_NOT_NEEDED_AGE)

    def chan(mode, age):
        buf = ChannelBuffers(0)
        if mode is not None:
            buf.add('terms', 1.0, 0.0, 0.0, 0.0, 0.0, mode)
        return SimpleNamespace(buf=buf, last_rx={} if mode is None else {'terms': time.monotonic() - age})

    def needs(c):
        return ConsoleNode._needs_echo(node, c)
    assert not needs(chan(2.0, 0.0))                      # not latched: never
    latch.vent('test')
    assert not needs(chan(2.0, 0.05))                     # the controller vented and answers itself
    assert needs(chan(1.0, 0.05))                         # not (yet) in FAULT
    assert needs(chan(2.0, 5.0))                          # its last state is old: the controller is gone
    assert needs(chan(None, 0.0))                         # no controller state ever seen


def test_readout_says_which_estimate_phi_is_and_its_health():
    """Beside φ the readout says whether φ is the IMU's own heading (which drifts at rest;
    how often the zero was re-captured) or the camera + IMU fusion, and then whether the
    camera is correcting it (fused) or was lost (IMU only) — from this channel's controller
    and rotation fusion /diagnostics, not another channel's."""
    from types import SimpleNamespace

    from free_console.buffers import ChannelBuffers
    from free_console.channel import Channel
    from free_console.livefeed import readout

    def est(values):
        return Channel.estimate(SimpleNamespace(node=SimpleNamespace(diag_values=values), ns='/free0'))
    other = {'/free1/controller: controller': {'estimate': 'camera+IMU fusion'}}
    assert est(other) == ''                                  # no diagnostics of our controller yet
    imu = dict(other, **{'/free0/controller: controller': {'estimate': 'IMU heading', 'zero_recaptured': '0'}})
    assert est(imu) == 'IMU heading: drifts at rest'
    imu['/free0/controller: controller']['zero_recaptured'] = '2'
    assert est(imu) == 'IMU heading: drifts at rest; zero re-captured 2x'
    cam = {'/free0/controller: controller': {'estimate': 'camera+IMU fusion'},
           '/free0/rotation_fusion: rotation fusion': {'mode': 'fused'}}
    assert est(cam) == 'camera+IMU: fused'
    cam['/free0/rotation_fusion: rotation fusion']['mode'] = 'imu_only'
    assert est(cam).startswith('camera+IMU: IMU only')
    buf = ChannelBuffers(0)
    buf.add('rotation', 1.0, 0.5)
    text, alarm = readout(buf.series, 'active', None, est(cam))
    assert '(active, camera+IMU: IMU only' in text and not alarm
