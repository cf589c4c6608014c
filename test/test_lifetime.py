"""The graph never outlives the command that started it (real processes, real DDS).

For ``./free launch`` and ``./free experiment``, sim and rig graphs: SIGTERM, SIGHUP,
SIGKILL of the front end and a double Ctrl-C (0.1 s and 1 s apart) stop every node of the
graph within :data:`GONE_WITHIN` s, the regulator's last command is 0 V and the bag is
closed (metadata written: the recorder got to close it, also after a SIGKILL of the front
end, via the nodes' parent-death handling).

Also here: two benches on one domain (the second refuses), unique default run
directories, and the rig graph saying on the console when a driver did not come up.
"""
from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.system
CLI = [sys.executable, '-m', 'free_bringup.cli']
# s: "no process of the graph survives 5 s".  What the code guarantees: the front end SIGKILLs
# what is left 4.6 s after it got the signal (GraphRunner.STOP_DEADLINE), an orphaned node
# (front end SIGKILLed) kills itself 4.6 s after it found the launcher gone (ORPHAN_DEADLINE).
# Measured with pidfd exit times on the shared 2-core machine (load 15-30): ordered stops
# 2.0-3.6 s (the recorder last: its drain), SIGKILL of the front end 0.8-3.6 s.
GONE_WITHIN = 5.0


def rig_simulated() -> str:
    from ament_index_python.packages import get_package_share_directory
    return str(Path(get_package_share_directory('free_bringup')) / 'config' / 'rig_simulated.yaml')


def graph_pids(marker: str) -> list[int]:
    """PIDs of the node processes whose command line contains ``marker`` (the run dir)."""
    found = []
    for d in os.listdir('/proc'):
        if not d.isdigit():
            continue
        try:
            with open(f'/proc/{d}/cmdline', 'rb') as fh:
                cmd = fh.read().replace(b'\0', b' ').decode(errors='replace')
            with open(f'/proc/{d}/stat') as fh:
                if fh.read().rsplit(')', 1)[1].split()[0] == 'Z':
                    continue      # a zombie has already exited
        except OSError:
            continue
        if marker in cmd and 'free_bringup.cli' not in cmd:
            found.append(int(d))
    return found


def _node_name(pid: int) -> str:
    try:
        return open(f'/proc/{pid}/cmdline').read().split('__node:=')[1].split('\0')[0]
    except (OSError, IndexError):
        return str(pid)


class _ExitWatch:
    """When each of ``pids`` exits, as the kernel reports it (a pidfd per process, one
    ``poll``): the time is taken when the process ends, not when a scan of /proc — slow on a
    loaded machine — next gets round to it."""

    def __init__(self, pids):
        self.pids = list(pids)
        self.fds = {}

    def __enter__(self):
        for q in self.pids:
            try:
                self.fds[os.pidfd_open(q)] = q
            except ProcessLookupError:
                pass
        return self

    def wait(self, t0: float, limit: float) -> dict:
        """{pid: s after ``t0`` it exited} for the pids that exited within ``limit`` s of ``t0``."""
        gone = {q: 0.0 for q in self.pids if q not in self.fds.values()}
        poller = select.poll()
        for fd in self.fds:
            poller.register(fd, select.POLLIN)
        pending = dict(self.fds)
        while pending:
            left = t0 + limit - time.monotonic()
            if left <= 0:
                break
            for fd, _ev in poller.poll(left * 1e3):
                gone[pending.pop(fd)] = time.monotonic() - t0
                poller.unregister(fd)
        return gone

    def __exit__(self, *exc):
        for fd in self.fds:
            os.close(fd)


def volts_rows(path: Path):
    if not path.exists():
        return []
    return [(float(t), int(c), float(v), e) for t, c, v, e in
            (ln.split() for ln in path.read_text().splitlines() if ln.strip())]


class FrontEnd:
    """``./free launch|experiment ...`` in its own session; output collected in threads."""

    def __init__(self, args, cwd=None, env=None):
        self.out, self.err = [], []
        self.p = subprocess.Popen(CLI + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  start_new_session=True, cwd=cwd, env=env)
        for stream, sink in ((self.p.stdout, self.out), (self.p.stderr, self.err)):
            threading.Thread(target=lambda s=stream, k=sink: [k.append(ln) for ln in s], daemon=True).start()

    def text(self) -> str:
        return ''.join(self.out) + ''.join(self.err)

    def wait_for(self, cond, timeout, what):
        end = time.monotonic() + timeout
        while not cond():
            if self.p.poll() is not None:
                time.sleep(0.3)
                raise AssertionError(f'front end exited ({self.p.returncode}) while waiting for {what}:\n'
                                     + self.text())
            if time.monotonic() > end:
                raise AssertionError(f'timed out after {timeout:g} s waiting for {what}:\n' + self.text())
            time.sleep(0.1)

    def kill(self):
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(30)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)


def _logs_up(out: Path, n: int) -> bool:
    logs = list((out / 'logs').glob('*.log'))
    return len(logs) >= n and all(p.stat().st_size > 0 for p in logs)


def _deliver(p: subprocess.Popen, how: str):
    if how.startswith('INT2'):
        gap = float(how.split('_')[1])
        p.send_signal(signal.SIGINT)
        time.sleep(gap)
        p.send_signal(signal.SIGINT)
    else:
        p.send_signal(getattr(signal, how))


# Each case exercises a distinct path; the combinations left out take the same code as one here:
# * SIGTERM, SIGHUP (and a single SIGINT) of a front end run the same handler
#   (launcher.FrontEndSignals, one tuple of signals), then the same ordered stop
#   (GraphRunner.stop): one of them per front end;
# * a second Ctrl-C 1 s after the first lands in GraphRunner.stop's shield, the same code for
#   both front ends: once, with the launcher; 0.1 s after it, it arrives before the stop began
#   (folded into the first handler call, or handled while the front end unwinds), which differs
#   per front end (the launcher polls the signal, the experiment raises Interrupted): both;
# * SIGKILL of the front end: no front-end code runs, the nodes stop on the parent-death signal
#   (free_common.node_main.ParentWatch): once per front end (the experiment's front end has the
#   more threads, and so sends the nodes the more parent-death signals);
# * the rig graph (regulator driver, IMU driver and emulator) vents to 0 V on the ordered stop
#   and on the parent-death signal: each once; the sim graph's nodes share run_node with the rig's.
CASES = [
    ('launch', 'rig', 'SIGHUP'),          # launcher: signal polled, ordered stop; rig vents to 0 V
    ('launch', 'rig', 'INT2_1.0'),        # second Ctrl-C during the ordered stop: shielded, said ignored
    ('launch', 'sim', 'INT2_0.1'),        # second Ctrl-C before the launcher began the stop
    ('launch', 'sim', 'SIGKILL'),         # nodes stop on the parent-death signal, bag closed
    ('experiment', 'sim', 'SIGTERM'),     # experiment: Interrupted out of its wait loop, ordered stop
    ('experiment', 'sim', 'INT2_0.1'),    # second signal while the experiment unwinds to its stop
    ('experiment', 'rig', 'SIGKILL'),     # parent-death signal with the experiment's threads; rig to 0 V
]


@pytest.mark.parametrize('front,graph,how', CASES, ids=[f'{f}-{g}-{h}' for f, g, h in CASES])
def test_graph_stops_when_its_front_end_dies(ros_domain, tmp_path, front, graph, how):
    out = tmp_path / 'run'
    vlog = tmp_path / 'volts.log'
    rig = ['--config', rig_simulated(), '--set', f'regulator.sim_volts_log={vlog}'] if graph == 'rig' else []
    if front == 'launch':
        args = ['launch', graph, '--out', str(out)] + rig
        n_nodes = 5 if graph == 'rig' else 3
    else:
        # realtime: the experiment's length is wall time (9 s of steps), never over before the signal
        args = ['experiment', 'fig6.16', '--clock', 'realtime', '--no-report', '--out', str(out)] + (
            ['--graph', 'rig'] + rig if graph == 'rig' else [])
        n_nodes = 5 if graph == 'rig' else 3
    fe = FrontEnd(args)
    probe_ctx = None
    try:
        fe.wait_for(lambda: _logs_up(out, n_nodes), 120.0, 'every node up')
        if front == 'experiment':
            fe.wait_for(lambda: 'control active' in next(iter((out / 'logs').glob('*controller.log'))).read_text(),
                        60.0, 'the experiment running')
        if graph == 'rig':   # the regulator drives the FREE (an experiment's step, or a set-point here)
            if front == 'launch':
                probe_ctx = _setpoint_publisher(ros_domain, 0.8)
            fe.wait_for(lambda: any(v > 0.1 for _, c, v, e in volts_rows(vlog) if e == 'write'), 60.0,
                        'pressure commanded to the regulator')
        pids = graph_pids(str(out))
        assert len(pids) == n_nodes, (pids, fe.text())
        if probe_ctx is not None:   # an operator still publishing would keep the recorder draining
            probe_ctx()
            probe_ctx = None
        names = {q: _node_name(q) for q in pids}
        with _ExitWatch(pids) as watch:   # armed before the signal: the pids are still the nodes'
            t_sig = time.monotonic()
            _deliver(fe.p, how)
            exited = watch.wait(t_sig, 30.0)
        exit_times = {names[q]: round(t, 2) for q, t in sorted(exited.items(), key=lambda kv: kv[1])}
        gone_after = max(exited.values(), default=0.0) if len(exited) == len(pids) else float('inf')
        # the measured margins (shown with -s, or with a later failure): what GONE_WITHIN is judged on
        print(f'{front}-{graph}-{how}: graph gone {gone_after:.2f} s after the signal {exit_times}, '
              f'load {os.getloadavg()[0]:.1f}')
        left = graph_pids(str(out))
        assert not left, f'{len(left)} node(s) of the graph still running 30 s after {how}\n' + fe.text()
        assert gone_after <= GONE_WITHIN, f'graph gone only {gone_after:.2f} s after {how}: {exit_times}'
        if how != 'SIGKILL':
            fe.p.wait(10)   # the front end stopped the graph and exited itself
        if how.startswith('INT2'):
            assert 'ignored' in fe.text(), fe.text()
        assert 'Traceback' not in fe.text(), fe.text()
    finally:
        if probe_ctx is not None:
            probe_ctx()
        fe.kill()
        for pid in graph_pids(str(out)):   # never leave a node behind, even on a failure
            os.kill(pid, signal.SIGKILL)
    if graph == 'rig':
        rows = [r for r in volts_rows(vlog) if r[1] == 0]
        assert rows and rows[-1][2] == 0.0, f'last AO value {rows[-1] if rows else None}, not 0 V'
    meta = out / 'bag' / 'metadata.yaml'
    assert meta.exists(), 'the recorder did not close the bag'
    logs = ''.join(p.read_text(errors='replace') for p in (out / 'logs').glob('*.log'))
    assert 'Traceback' not in logs
    if how == 'SIGKILL':
        assert 'launcher (pid' in logs and 'is gone: shutting down' in logs


def _setpoint_publisher(domain: int, value: float):
    """A thread publishing ``value`` on /free0/rotation_setpoint at 10 Hz; returns its stopper."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from std_msgs.msg import Float64

    from free_common import contract
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = Node(f'setpoint_{os.getpid()}', context=ctx)
    pub = node.create_publisher(Float64, '/free0/rotation_setpoint', contract.BENCH_QOS)
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            pub.publish(Float64(data=value))
            stop.wait(0.1)
    th = threading.Thread(target=loop, daemon=True)
    th.start()

    def close():
        stop.set()
        th.join(2)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    return close


# ------------------------------------------------------------- drivers that did not come up
def test_rig_graph_says_when_the_regulator_did_not_come_up(ros_domain, tmp_path):
    """No NI-DAQmx here: the regulator driver stays unconfigured.  The launcher says so on
    the console and exits 1 (not "rig graph running"); --allow-degraded keeps it running."""
    base = ['launch', 'rig', '--config', rig_simulated(), '--set', 'regulator.backend=nidaqmx', '--no-record']
    t0 = time.monotonic()
    r = subprocess.run(CLI + base + ['--out', str(tmp_path / 'a')], capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stdout + r.stderr
    assert 'graph running' not in r.stdout
    assert '/regulator (regulator_driver) did not become active (state: unconfigured)' in r.stderr, r.stderr
    assert 'nidaqmx' in r.stderr and 'Traceback' not in r.stderr
    assert time.monotonic() - t0 < 60.0
    assert not graph_pids(str(tmp_path / 'a'))
    fe = FrontEnd(base + ['--out', str(tmp_path / 'b'), '--allow-degraded'])
    try:
        fe.wait_for(lambda: 'running DEGRADED' in fe.text() and 'did not become active' in fe.text(), 60.0,
                    'degraded graph running, and why')
    finally:
        fe.kill()
    assert fe.p.returncode == 0 and not graph_pids(str(tmp_path / 'b'))


# ------------------------------------------------------------- benches on one host
def test_second_bench_on_the_domain_refused_and_run_dirs_unique(ros_domain, tmp_path):
    """Two graphs on one ROS domain: the second refuses with a clear line (no lockstep
    deadlock, no mixed bags).  Default run directories never collide: runs/<graph>-<second>
    already taken (another run in the same second) → a suffixed one."""
    import datetime as dt
    now = dt.datetime.now()
    taken = []
    for k in range(0, 90):   # every second the launcher may pick during this test
        d = tmp_path / 'runs' / f'sim-{now + dt.timedelta(seconds=k):%Y%m%d-%H%M%S}'
        d.mkdir(parents=True, exist_ok=True)
        (d / 'run.yaml').write_text('other run\n')
        taken.append(d)
    # default run directories go to $FREE_ROOT/runs (the checkout ./free runs from)
    fe = FrontEnd(['launch', 'sim', '--no-record'], cwd=str(tmp_path), env=dict(os.environ, FREE_ROOT=str(tmp_path)))
    try:
        fe.wait_for(lambda: 'graph running' in fe.text(), 90.0, 'first bench running')
        logs = Path(fe.text().split('logs in ', 1)[1].split(';', 1)[0])
        assert logs.parent.name.endswith('-2') and logs.parent.with_name(logs.parent.name[:-2]) in taken, logs
        assert all((d / 'run.yaml').read_text() == 'other run\n' and not (d / 'logs').exists() for d in taken)
        fe.wait_for(lambda: _logs_up(logs.parent, 2), 60.0, 'nodes up')
        for extra in (['launch', 'sim', '--no-record', '--out', str(tmp_path / 'second')],
                      # composed lockstep: one process hosting /free0/simulator, /free0/controller, /recorder
                      ['experiment', 'fig6.16', '--composed', '--no-report', '--out', str(tmp_path / 'third')]):
            r = subprocess.run(CLI + extra, capture_output=True, text=True, timeout=120, cwd=str(tmp_path))
            assert r.returncode in (1, 2), r.stdout + r.stderr
            assert 'another bench is running on ROS_DOMAIN_ID' in r.stderr, r.stderr
            assert '/free0/simulator' in r.stderr or '/free0/controller' in r.stderr
            # the graph's processes were started armed (importing while the check ran) and
            # called off: none constructed a node (an empty log), none is left running
            logs = sorted((tmp_path / extra[-1]).joinpath('logs').glob('*.log'))
            assert all(not f.read_text().strip() for f in logs), [(f.name, f.read_text()[:300]) for f in logs]
            assert not graph_pids(str(tmp_path / extra[-1])), 'processes of the refused graph are still running'
        assert fe.p.poll() is None, 'the first bench was disturbed'
    finally:
        fe.kill()
