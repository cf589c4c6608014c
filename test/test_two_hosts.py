"""The bench split across two hosts: network namespaces joined by veth pairs (root only).

Three namespaces on one 10.77.x.0/24 segment (a bridge in the rig's namespace, one veth pair
to each other host):

* **rig** (10.77.x.1): ``./free launch rig --config rig_simulated --peers <operator>``
  — drivers (simulated DAQ, emulated BNO055), controller, recorder: the closed loop.
* **operator** (10.77.x.2): ``test/netns_peer.py operator`` with ``ROS_STATIC_PEERS`` = the
  rig — the heartbeat, set-points, and what it receives.
* **outsider** (10.77.x.3): ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` — finds nothing.

One rig graph is shared by the module's cases, which run in order: the split works end to
end; an outsider searching the subnet sees nothing (one that names the rig as its static
peer does receive its data: discovery is not access control); a lossy link (netem 5 % loss,
20 ± 5 ms delay — where the kernel has no ``sch_netem``, 5 % random loss alone, through a
classic-BPF classifier into a dropping class, and the test says so) leaves the rig's loop
timing as it was without it and set-points still arrive; cutting the link (``ip link set
down``) trips the controller's link-loss policy (vent) within its stated time; the rig's bag
is complete throughout.  Every case reads the rig's own bag at the end, after an ordered stop.
"""
import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from bagread import read_series  # noqa: E402

pytestmark = pytest.mark.system
HERE = Path(__file__).parent
PEER = HERE / 'netns_peer.py'
WAIT = 45.0
OPERATOR_TIMEOUT = 1.0     # s, controller.operator_timeout (policy vent)
CONTROL_RATE = 500.0       # Hz, the rig controller's default rate


def _ip(*args, check=True):
    r = subprocess.run(['ip', *args], capture_output=True, text=True)
    if check and r.returncode != 0:
        raise RuntimeError(f'ip {" ".join(args)}: {r.stderr.strip()}')
    return r


def _why_no_netns() -> str:
    if os.geteuid() != 0:
        return 'needs root (network namespaces, veth pairs, tc)'
    if shutil.which('ip') is None or shutil.which('tc') is None:
        return 'needs iproute2 (ip, tc)'
    probe = f'frprobe{os.getpid() % 10000}'
    r = _ip('netns', 'add', probe, check=False)
    if r.returncode != 0:
        return f'ip netns unavailable: {r.stderr.strip()}'
    _ip('netns', 'del', probe, check=False)
    return ''


class Segment:
    """rig / operator / outsider namespaces on one bridged /24; removed in :meth:`close`
    (also after a failure half-way through :meth:`open`)."""

    def __init__(self):
        tag = f'{os.getpid() % 10000}'
        self.net = 10 + os.getpid() % 200
        self.ns = {k: f'fr{c}{tag}' for k, c in (('rig', 'r'), ('operator', 'o'), ('outsider', 'x'))}
        self.addr = {'rig': f'10.77.{self.net}.1', 'operator': f'10.77.{self.net}.2', 'outsider': f'10.77.{self.net}.3'}
        self.link = {'operator': (f'vbo{tag}', f'vo{tag}'), 'outsider': (f'vbx{tag}', f'vx{tag}')}
        self.bridge = f'br{tag}'
        self.impairment = ''
        self.procs: list[subprocess.Popen] = []

    def open(self):
        try:
            for ns in self.ns.values():
                _ip('netns', 'add', ns)
                _ip('-n', ns, 'link', 'set', 'lo', 'up')
            rig = self.ns['rig']
            _ip('-n', rig, 'link', 'add', self.bridge, 'type', 'bridge')
            _ip('-n', rig, 'addr', 'add', f'{self.addr["rig"]}/24', 'dev', self.bridge)
            _ip('-n', rig, 'link', 'set', self.bridge, 'up')
            _ip('-n', rig, 'route', 'add', '224.0.0.0/4', 'dev', self.bridge)
            for host, (near, far) in self.link.items():
                _ip('-n', rig, 'link', 'add', near, 'type', 'veth', 'peer', 'name', far, 'netns', self.ns[host])
                _ip('-n', rig, 'link', 'set', near, 'master', self.bridge, 'up')
                _ip('-n', self.ns[host], 'addr', 'add', f'{self.addr[host]}/24', 'dev', far)
                _ip('-n', self.ns[host], 'link', 'set', far, 'up')
                _ip('-n', self.ns[host], 'route', 'add', '224.0.0.0/4', 'dev', far)
        except BaseException:
            self.close()
            raise
        return self

    def popen(self, host: str, cmd: list, env: dict, **kw) -> subprocess.Popen:
        p = subprocess.Popen(['ip', 'netns', 'exec', self.ns[host], *cmd], env=env, **kw)
        self.procs.append((p, bool(kw.get('start_new_session'))))
        return p

    def _tc(self, ns, dev, *args):
        return subprocess.run(['ip', 'netns', 'exec', ns, 'tc', *args], capture_output=True, text=True)

    def impair(self) -> str:
        """5 % loss and 20 ± 5 ms delay on the rig-operator link, both directions (netem);
        without sch_netem in the kernel, 5 % random loss alone.  Returns which."""
        near, far = self.link['operator']
        ends = [(self.ns['rig'], near), (self.ns['operator'], far)]
        if all(self._tc(ns, dev, 'qdisc', 'add', 'dev', dev, 'root', 'netem', 'delay', '20ms', '5ms',
                        'loss', '5%').returncode == 0 for ns, dev in ends):
            self.impairment = 'netem: 5 % loss, 20 ± 5 ms delay'
            return self.impairment
        # classic BPF: A = random u32; A < 5 % of 2^32 → class 1:20 (a pfifo of limit 0: dropped)
        drop = f'4,32 0 0 4294963256,53 1 0 {int(0.05 * 2**32)},6 0 0 65568,6 0 0 0'
        for ns, dev in ends:
            self._tc(ns, dev, 'qdisc', 'del', 'dev', dev, 'root')
            for args in (('qdisc', 'add', 'dev', dev, 'root', 'handle', '1:', 'htb', 'default', '10'),
                         ('class', 'add', 'dev', dev, 'parent', '1:', 'classid', '1:10', 'htb', 'rate', '1gbit'),
                         ('class', 'add', 'dev', dev, 'parent', '1:', 'classid', '1:20', 'htb', 'rate', '1gbit'),
                         ('qdisc', 'add', 'dev', dev, 'parent', '1:20', 'handle', '20:', 'pfifo', 'limit', '0'),
                         ('filter', 'add', 'dev', dev, 'parent', '1:', 'protocol', 'all', 'prio', '1', 'bpf',
                          'bytecode', drop, 'classid', '1:10')):
                r = self._tc(ns, dev, *args)
                if r.returncode != 0:
                    pytest.skip(f'neither netem nor an htb/bpf loss filter on this kernel: {r.stderr.strip()}')
        self.impairment = '5 % random loss only (this kernel has no sch_netem: no delay emulated)'
        return self.impairment

    def clear(self):
        near, far = self.link['operator']
        for ns, dev in ((self.ns['rig'], near), (self.ns['operator'], far)):
            self._tc(ns, dev, 'qdisc', 'del', 'dev', dev, 'root')

    def cut(self):
        _ip('-n', self.ns['operator'], 'link', 'set', self.link['operator'][1], 'down')

    def close(self):
        for p, group in self.procs:
            if p.poll() is None:
                try:
                    if group:
                        os.killpg(p.pid, signal.SIGKILL)
                    else:
                        p.kill()
                except (ProcessLookupError, PermissionError):
                    pass
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    pass
        for ns in self.ns.values():
            _ip('netns', 'del', ns, check=False)   # its veth ends and the bridge go with it


class Lines:
    """A process's stdout lines, read in a thread."""

    def __init__(self, proc):
        self.q: queue.Queue = queue.Queue()
        self.all: list[str] = []
        threading.Thread(target=self._read, args=(proc.stdout,), daemon=True).start()

    def _read(self, fh):
        for line in fh:
            self.all.append(line)
            self.q.put(line)

    def wait(self, pred, timeout: float, what: str):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.q.get(timeout=max(0.01, end - time.monotonic()))
            except queue.Empty:
                break
            if pred(line):
                return line
        raise AssertionError(f'{what}: not seen in {timeout:g} s; output:\n' + ''.join(self.all[-30:]))


class Operator:
    def __init__(self, seg, env):
        self.p = seg.popen('operator', [sys.executable, str(PEER), 'operator'], env, stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, bufsize=1)
        self.out = Lines(self.p)

    def wait_ready(self):
        self.out.wait(lambda s: '"ready"' in s, WAIT, 'operator ready')
        return self

    def ask(self, cmd: str) -> dict:
        self.p.stdin.write(cmd + '\n')
        self.p.stdin.flush()
        key = '"sent"' if cmd.startswith('sp') else '"rotation"'
        return json.loads(self.out.wait(lambda s: key in s, 10.0, cmd))

    def until(self, pred, timeout: float, what: str) -> dict:
        end = time.monotonic() + timeout
        while True:
            st = self.ask('status')
            if pred(st):
                return st
            if time.monotonic() > end:
                raise AssertionError(f'{what}: not within {timeout:g} s (last status {st})')
            time.sleep(0.1)


def _env(domain, **kw) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ('ROS_STATIC_PEERS', 'ROS_AUTOMATIC_DISCOVERY_RANGE')}
    env.update(ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED='1', **kw)
    return env


@pytest.fixture(scope='module')
def bench(module_ros_domain, tmp_path_factory):
    """The rig graph in its namespace and the operator in its own, for the whole module."""
    why = _why_no_netns()
    if why:
        pytest.skip(why)
    seg = Segment().open()
    out = tmp_path_factory.mktemp('two_hosts') / 'rig'
    try:
        rig = seg.popen('rig', [sys.executable, '-m', 'free_bringup.cli', 'launch', 'rig', '--config', 'rig_simulated',
                                '--out', str(out), '--peers', seg.addr['operator'],
                                '--set', 'controller.sensor_timeout=0.5',
                                '--set', f'controller.operator_timeout={OPERATOR_TIMEOUT}',
                                '--set', 'controller.link_loss_policy=vent'],
                        _env(module_ros_domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                        start_new_session=True)
        rig_out = Lines(rig)
        # the operator starts meanwhile (its imports take seconds on a loaded machine)
        op = Operator(seg, _env(module_ros_domain, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                                ROS_STATIC_PEERS=seg.addr['rig']))
        net_line = rig_out.wait(lambda s: s.startswith('network:'), WAIT, "the launcher's network line")
        rig_out.wait(lambda s: 'rig graph running' in s, WAIT, 'rig graph up')
        # the outsiders listen from now on, while the first cases run (their answer: next-but-one case)
        cmd = [sys.executable, str(PEER), 'listen', '6']
        outsiders = {
            'subnet': seg.popen('outsider', cmd, _env(module_ros_domain, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET'),
                                stdout=subprocess.PIPE, text=True),
            'static_peer': seg.popen('outsider', cmd, _env(module_ros_domain, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                                                           ROS_STATIC_PEERS=seg.addr['rig']),
                                     stdout=subprocess.PIPE, text=True)}
        op.wait_ready()
        yield {'outsiders': outsiders, 'seg': seg, 'rig': rig, 'rig_out': rig_out, 'op': op, 'out': out, 'marks': {},
               'net_line': net_line, 'domain': module_ros_domain}
    finally:
        seg.close()


def _stop_rig(b) -> Path:
    """Ordered stop of the rig graph (SIGINT to its launcher), once; returns the bag."""
    if b['rig'].poll() is None:
        os.killpg(b['rig'].pid, signal.SIGINT)
        b['rig'].wait(30)
    return b['out'] / 'bag'


def test_split_graph_end_to_end(bench):
    """The operator namespace receives the rig's rotation and its set-point reaches the rig's
    controller (the reference the rig publishes back becomes it); the launcher said its reach."""
    assert 'static peers ' + bench['seg'].addr['operator'] in bench['net_line']
    assert 'no operator heartbeat for 1 s → vent' in bench['net_line']
    op = bench['op']
    op.until(lambda s: s['rotation'] > 50, 20.0, 'rotation from the rig')
    op.ask('sp 0.5')
    op.until(lambda s: s['reference'] is not None and abs(s['reference'] - 0.5) < 1e-9, 10.0, 'reference 0.5 rad')
    st = op.until(lambda s: s['controller'].get('operator_link') == 'ok', 10.0, "the rig hears the operator")
    assert st['controller']['late_commands'] == '0'


def test_outsider_on_the_subnet_sees_nothing(bench):
    """A third host searching its subnet (SUBNET range) finds no bench topic and gets no
    message; one that names the rig as its own static peer receives its data (discovery
    settings are not access control — docs/deployment.md)."""
    subnet, peer = bench['outsiders']['subnet'], bench['outsiders']['static_peer']
    got_subnet = json.loads(subnet.communicate(timeout=30)[0].strip().splitlines()[-1])
    got_peer = json.loads(peer.communicate(timeout=30)[0].strip().splitlines()[-1])
    print('outsider, subnet search:', got_subnet, '| naming the rig as static peer:', got_peer['rotation'], 'messages')
    assert got_subnet == {'topics': [], 'rotation': 0}
    assert '/free0/rotation' in got_peer['topics'] and got_peer['rotation'] > 0


def test_lossy_link_leaves_the_loop_timing_and_setpoints_arrive(bench):
    """Three rounds of 1 s with a clean link and 1 s with the impaired one (interleaved, so a
    shared machine's changing load falls on both alike), a set-point sent at the start of each
    second.  Checked in the rig's bag (last case): the control periods in both kinds of
    window, and each set-point arrived (the rig's reference became it; reliable QoS
    retransmits what the link lost) or was refused as late and counted — none silently lost."""
    op, seg, marks = bench['op'], bench['seg'], bench['marks']
    marks['clean'], marks['lossy'], marks['sent'] = [], [], []

    def second(target, impaired):   # the same operator traffic in both kinds of window
        t0 = time.time()
        op.ask(f'sp {target}')
        marks['sent'].append((t0, target, impaired))
        time.sleep(max(0.0, 1.0 - (time.time() - t0)))   # the window itself: the loop runs
        marks['lossy' if impaired else 'clean'].append((t0, time.time()))

    for target in (0.3, 0.6, 0.5):
        second(target - 0.1, False)
        marks['impairment'] = seg.impair()
        second(target, True)
        seg.clear()
    print('link impairment:', marks['impairment'])


def test_link_cut_trips_the_policy_within_its_time(bench):
    """``ip link set down`` on the operator's side: no heartbeat for operator_timeout → the
    rig vents (controller FAULT, 0 Pa); read from the rig's bag after the stop (next test)."""
    bench['marks']['cut'] = time.time()
    bench['seg'].cut()
    log = bench['out'] / 'logs' / 'free0__controller.log'
    end = time.monotonic() + WAIT
    while 'policy vent' not in log.read_text(errors='replace'):
        assert time.monotonic() < end, 'the controller never logged the link-loss policy'
        time.sleep(0.1)
    time.sleep(0.5)   # half a second of the vented loop in the bag
    bag = _stop_rig(bench)
    t, mode = read_series(bag, '/free0/controller/state', lambda m: m.position[-1])
    cut = bench['marks']['cut']
    after = t >= cut
    assert after.any(), 'the bag has no controller state after the cut'
    fault = np.flatnonzero(after & (mode == 2.0))
    assert fault.size, 'the controller never faulted after the link cut'
    delay = t[fault[0]] - cut
    print(f'link cut → policy vent after {delay:.3f} s (operator_timeout {OPERATOR_TIMEOUT:g} s)')
    # the last heartbeat came ≤ 1 period before the cut: trips in [timeout - period, timeout + a loop period],
    # plus what a loaded machine adds to the controller's wake-up
    assert OPERATOR_TIMEOUT - 0.15 <= delay <= OPERATOR_TIMEOUT + 0.5
    tp, p = read_series(bag, '/free0/pressure_cmd', lambda m: m.fluid_pressure)
    assert np.all(p[tp > t[fault[0]]] == 0.0)
    bench['marks']['bag'] = (t, mode)
    bench['marks']['reference'] = read_series(bag, '/free0/reference', lambda m: m.position[0])
    bench['marks']['late'] = max((int(d.get('late_commands', 0)) for d in _diag(bag, '/free0/controller: controller')),
                                 default=0)


def _diag(bag, name):
    from bagread import TYPESTORE
    from rosbags.highlevel import AnyReader
    out = []
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic == '/diagnostics']
        for conn, _t, raw in reader.messages(connections=conns):
            out += [{kv.key: kv.value for kv in st.values} for st in reader.deserialize(raw, conn.msgtype).status
                    if st.name == name]
    return out


def _periods(t, windows):
    return np.concatenate([np.diff(t[(t >= lo) & (t <= hi)]) for lo, hi in windows])


def test_rig_bag_is_complete_and_loop_timing_unchanged(bench):
    """The rig's bag holds its loop throughout — no gap while the link was clean, lossy or cut
    — and the control periods under the impaired link are those without it (the loop never
    crosses the network; on a shared machine both windows see the same CPU contention)."""
    marks = bench['marks']
    if 'bag' not in marks or 'lossy' not in marks:
        pytest.skip('needs the cases before it in this module')
    t, _ = marks['bag']
    gaps = np.diff(t)
    span = t[-1] - t[0]
    print(f'controller/state in the bag: {t.size} over {span:.1f} s ({t.size / span:.1f} Hz, nominal '
          f'{CONTROL_RATE:g}), largest gap {gaps.max() * 1e3:.1f} ms')
    assert gaps.max() < 0.25
    assert t[0] < marks['clean'][0][0] and t[-1] > marks['cut'] + OPERATOR_TIMEOUT
    clean, lossy = _periods(t, marks['clean']), _periods(t, marks['lossy'])
    stats = {k: (np.median(v) * 1e3, np.percentile(v, 99) * 1e3, v.size / (v.sum() or 1))
             for k, v in (('clean', clean), ('lossy', lossy))}
    print('control period median / p99 (ms), rate (Hz): ' + '; '.join(
        f'{k} {m:.3f} / {p:.3f}, {r:.1f}' for k, (m, p, r) in stats.items()) + f' [{marks["impairment"]}]')
    tr, ref = marks['reference']
    arrived = [any(abs(r - x) < 1e-9 for r in ref[(tr >= t0) & (tr <= t0 + 5.0)]) for t0, x, _ in marks['sent']]
    print(f'set-points: {len(arrived)} sent ({sum(i for *_, i in marks["sent"])} over the impaired link), '
          f'{sum(arrived)} arrived, {marks["late"]} refused as late')
    assert sum(arrived) + marks['late'] == len(arrived)
    # A loop that waited on the link would stall for retransmissions (Fast DDS's 100 ms
    # heartbeat, free_common/fastdds_profile.xml) or the delay: no period near that.  The rest
    # is one-sided and loose: on a shared 2-core machine the other sessions' load moves both
    # kinds of window by tens of per cent (measured: lossy/clean median 1.06-1.23).
    assert lossy.max() < 0.1
    assert stats['lossy'][0] <= 1.5 * stats['clean'][0]
    assert stats['lossy'][2] >= 0.67 * stats['clean'][2]
