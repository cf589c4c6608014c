"""System tests: the composed lockstep process (simulator + controller + recorder in one
process, free_bringup.graph.lockstep_composed) against the distributed graph (three
processes over DDS): same recorded messages and stamps, and reproducible run to run."""
import math
import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))
from bagread import read_raw  # noqa: E402

from free_bringup.experiment.config import build_config  # noqa: E402
from free_bringup.experiment.runner import run_experiment  # noqa: E402
from free_bringup.experiment.schedules import Experiment, step_sequence  # noqa: E402

pytestmark = pytest.mark.system
NS = '/free0'


class _Args:
    clock, graph, config, imu_profile, regulator = 'lockstep', 'sim', None, None, None

    def __init__(self, distributed=False, rate=None, sets=()):
        self.distributed, self.rate, self.set = distributed, rate, list(sets)


def _experiment(hold=1.0) -> Experiment:
    sp = [math.radians(30.0), math.radians(60.0)]
    return Experiment(name='short', description='test steps', kind='steps', params_set='thesis_sec6_2_40deg',
                      commands=step_sequence(sp, hold), duration=hold * len(sp),
                      controller={'kp': 17237.0, 'ki': 603290.0, 'kd': 0.0}, setpoints=sp)


def _run(exp, out, distributed, rate=None):
    # razor: a noisy IMU stand-in, so equal bags mean equal noise streams and equal control
    cfg = build_config(exp, _Args(distributed, rate, ['simulator.imu_profile=razor']))
    assert cfg['composed'] is (not distributed)
    run_experiment(exp, cfg, out)
    logs = {p.name for p in (out / 'logs').glob('*.log')}
    # really the mode asked for: one composed process, or three node processes
    assert ('free0__lockstep_composed.log' in logs) is (not distributed), logs
    assert ('free0__simulator.log' in logs) is distributed, logs
    return read_raw(out / 'bag')


RATE = 1000.0   # a non-default rate: the rate reaches every process of both modes


@pytest.fixture(scope='module')
def lockstep_runs(module_ros_domain, tmp_path_factory):
    """Four lockstep runs of one short experiment, shared by the tests below (a run is mostly
    graph start-up): two composed, two distributed, all at :data:`RATE`."""
    exp = _experiment()
    d = tmp_path_factory.mktemp('lockstep_runs')
    runs = {name: _run(exp, d / name, distributed=name.startswith('distributed'), rate=RATE)
            for name in ('composed_a', 'composed_b', 'distributed_a', 'distributed_b')}
    return exp, runs


def test_composed_and_distributed_record_the_same_messages(lockstep_runs):
    exp, runs = lockstep_runs
    comp, dist = runs['composed_a'], runs['distributed_a']
    assert set(comp) == set(dist)
    n = int(exp.duration * RATE)
    for topic in dist:
        # log time and bytes of every message; file order may differ (the distributed
        # recorder interleaves topics as they arrive)
        assert sorted(comp[topic]) == sorted(dist[topic]), topic
    for t in ('pressure_cmd', 'imu/data', 'pressure', 'rotation', 'reference', 'sim/state', 'extension',
              'controller/state'):
        assert len(comp[f'{NS}/{t}']) == n, t
    assert len(comp[f'{NS}/rotation_trajectory']) == len(exp.commands)
    assert max(t for t, _ in comp[f'{NS}/pressure_cmd']) == int(exp.duration * 1e9) - int(1e9 / RATE)


def test_composed_runs_give_identical_bags(lockstep_runs):
    exp, runs = lockstep_runs
    a, b = runs['composed_a'], runs['composed_b']
    # same topics; their order of first appearance in the file is not: the commands reach the
    # hosted recorder over DDS, beside the process's own batches
    assert sorted(a) == sorted(b)
    for topic in a:
        assert a[topic] == b[topic], topic        # same bytes and log times, in file order
    assert len(a[f'{NS}/pressure_cmd']) == int(exp.duration * RATE)


def test_distributed_runs_are_reproducible(lockstep_runs):
    """Two distributed lockstep runs give the same messages with the same (sim-time) log stamps."""
    exp, runs = lockstep_runs
    a, b = runs['distributed_a'], runs['distributed_b']
    assert set(a) == set(b)
    for topic in a:
        if topic.endswith('rotation_trajectory'):
            continue  # stamped with the command start time, identical, but sent before the clock exists
        assert sorted(a[topic]) == sorted(b[topic]), topic
    # no wall-clock stamps in lockstep: every log time lies on the sim-time grid
    step = int(1e9 / RATE)
    for t_ns, _ in a[f'{NS}/imu/data']:
        assert t_ns % step == 0 and t_ns <= exp.duration * 1e9


def _fifo_permitted(prefix=()) -> bool:
    import subprocess
    code = 'import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))'
    return subprocess.run(list(prefix) + [sys.executable, '-c', code], capture_output=True).returncode == 0


# setpriv (util-linux) without CAP_SYS_NICE: SCHED_FIFO refused even for root (RLIMIT_RTPRIO 0)
_NO_NICE = ('setpriv', '--inh-caps=-sys_nice', '--bounding-set=-sys_nice')


@pytest.mark.parametrize('how', ['as_is', 'without_cap_sys_nice'])
def test_composed_process_applies_loop_priority(ros_domain, tmp_path, how):
    """loop_priority in the composed process: SCHED_FIFO on every thread but DDS's repair sender (log line as the
    distributed nodes'), or, where not permitted, the same warning and normal scheduling."""
    import shutil
    import signal
    import subprocess
    import time

    from free_bringup.graph.launcher import command_for, load_config
    from free_bringup.graph.sim import sim_graph
    prefix = ()
    if how == 'without_cap_sys_nice':
        if shutil.which('setpriv') is None or os.geteuid() != 0:
            pytest.skip('needs setpriv and root to take CAP_SYS_NICE away')
        prefix = _NO_NICE
    permitted = _fifo_permitted(prefix)
    cfg = load_config(None, 'sim')
    cfg.update(clock_mode='lockstep', composed=True, record=False)
    cfg.setdefault('controller', {})['loop_priority'] = 7
    (spec,) = sim_graph(cfg)
    assert spec.executable == 'lockstep_composed'
    log = tmp_path / 'composed.log'
    with open(log, 'wb') as out:
        proc = subprocess.Popen(list(prefix) + command_for(spec, tmp_path / 'params'), stdout=out,
                                stderr=subprocess.STDOUT, env=dict(os.environ, **spec.env))
    want = 'control_loop: SCHED_FIFO priority 7' if permitted else \
        'control_loop: cannot use SCHED_FIFO priority 7'
    try:
        deadline = time.monotonic() + 60
        while want not in log.read_text(errors='replace'):
            assert proc.poll() is None, log.read_text(errors='replace')
            assert time.monotonic() < deadline, log.read_text(errors='replace')
            time.sleep(0.1)
        from free_common.hot_loop import NORMAL_THREADS
        policies, normal = {}, {}
        for tid in os.listdir(f'/proc/{proc.pid}/task'):
            try:
                name = open(f'/proc/{proc.pid}/task/{tid}/comm').read().strip()
                policy = os.sched_getscheduler(int(tid)) & ~os.SCHED_RESET_ON_FORK
            except (OSError, ProcessLookupError):
                continue    # a thread that ended meanwhile
            # DDS's repair sender stays normally scheduled (free_common.hot_loop.NORMAL_THREADS)
            (normal if name.startswith(NORMAL_THREADS) else policies)[(int(tid), name)] = policy
        expected = os.SCHED_FIFO if permitted else os.SCHED_OTHER
        assert policies and set(policies.values()) == {expected}, policies
        assert set(normal.values()) <= {os.SCHED_OTHER}, normal
        if not permitted:
            assert 'normal scheduling' in log.read_text(errors='replace')
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _nice_permitted(prefix=()) -> bool:
    import subprocess
    code = 'import os; os.setpriority(os.PRIO_PROCESS, 0, -5)'
    return subprocess.run(list(prefix) + [sys.executable, '-c', code], capture_output=True).returncode == 0


def _thread_nices(pid: int) -> dict:
    """{tid: nice} as the kernel reports it (/proc/<pid>/task/<tid>/stat, field 19)."""
    out = {}
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            with open(f'/proc/{pid}/task/{tid}/stat') as fh:
                out[int(tid)] = int(fh.read().rsplit(')', 1)[1].split()[16])
        except (OSError, IndexError):
            pass
    return out


@pytest.mark.parametrize('graph', ['composed', 'distributed_controller'])
@pytest.mark.parametrize('how', ['as_is', 'without_cap_sys_nice'])
def test_process_applies_loop_nice(ros_domain, tmp_path, how, graph):
    """loop_nice: every thread of the node's process (the DDS receive threads included) at
    that nice value as the kernel reports it, logged; where not permitted, a warning and
    nice 0 — the node runs either way."""
    import shutil
    import signal
    import subprocess
    import time

    from free_bringup.graph.launcher import command_for, load_config
    from free_bringup.graph.sim import sim_graph
    prefix = ()
    if how == 'without_cap_sys_nice':
        if shutil.which('setpriv') is None or os.geteuid() != 0:
            pytest.skip('needs setpriv and root to take CAP_SYS_NICE away')
        prefix = _NO_NICE
    permitted = _nice_permitted(prefix)
    cfg = load_config(None, 'sim')
    if graph == 'composed':
        cfg.update(clock_mode='lockstep', composed=True, record=False)
        cfg.setdefault('simulator', {})['loop_nice'] = -3       # the lower of the two is taken
        cfg.setdefault('controller', {})['loop_nice'] = -7
        (spec,) = sim_graph(cfg)
        assert spec.executable == 'lockstep_composed'
    else:
        cfg.update(clock_mode='realtime', record=False)
        cfg.setdefault('controller', {})['loop_nice'] = -7
        (spec,) = [s for s in sim_graph(cfg) if s.name == 'controller']
    log = tmp_path / 'node.log'
    with open(log, 'wb') as out:
        proc = subprocess.Popen(list(prefix) + command_for(spec, tmp_path / 'params'), stdout=out,
                                stderr=subprocess.STDOUT, env=dict(os.environ, **spec.env))
    want = 'nice -7 (' if permitted else 'cannot use nice -7'
    try:
        deadline = time.monotonic() + 60
        while want not in log.read_text(errors='replace'):
            assert proc.poll() is None, log.read_text(errors='replace')
            assert time.monotonic() < deadline, log.read_text(errors='replace')
            time.sleep(0.1)
        nices = _thread_nices(proc.pid)
        assert len(nices) > 3, nices          # the Python threads and Fast DDS's
        assert set(nices.values()) == {-7 if permitted else 0}, nices
        assert proc.poll() is None
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
