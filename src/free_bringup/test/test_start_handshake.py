"""The launcher's start-up handshake (``GraphRunner.wait_ready``), over real processes.

A node joins the ROS graph while it is constructed, before ``run_node`` checks its
parameter overrides; the launcher counts a process as started only once it wrote ``up`` on
its start-up pipe (``free_common.node_main.ReadyPipe``), so "graph running" is never said
for a graph one of whose nodes is about to refuse its configuration.  The processes here
are stand-ins that speak the node side of the pipe (no rclpy: the pipe is the contract).
"""
from __future__ import annotations

import sys
import textwrap
import time

from free_bringup.graph import launcher
from free_bringup.graph.spec import NodeSpec

STAND_IN = textwrap.dedent('''
    import os, sys, time
    fd = int(os.environ['FREE_READY_FD'])
    mode = sys.argv[1]
    if mode == 'up':
        time.sleep(0.3)
        os.write(fd, b'up\\n')
        os.close(fd)
        time.sleep(60)
    elif mode == 'refuse':       # joined, then a configuration error: exit 2 without "up"
        time.sleep(0.3)
        print('configuration error: no parameter bogus_param', flush=True)
        sys.exit(2)
    else:                        # still importing / constructing
        time.sleep(60)
''')


def _runner(tmp_path, monkeypatch, modes):
    script = tmp_path / 'stand_in.py'
    script.write_text(STAND_IN)
    specs = [NodeSpec('pkg', 'exe', f'n{i}_{m}', '/free0', {'mode': m}) for i, m in enumerate(modes)]
    monkeypatch.setattr(launcher, 'command_for', lambda s, _d: [sys.executable, str(script), s.parameters['mode']])
    return launcher.GraphRunner(specs, tmp_path / 'logs')


def test_processes_that_say_up_are_started(tmp_path, monkeypatch):
    with _runner(tmp_path, monkeypatch, ['up', 'up', 'up']) as runner:
        t0 = time.monotonic()
        assert runner.wait_ready(60.0) == []
        assert all(p.ready is True for p in runner.procs)
        assert time.monotonic() - t0 < 30.0          # returns on the last "up", not at the timeout
        assert runner.dead_required() is None


def test_a_process_that_exits_before_up_is_dead_when_the_wait_ends(tmp_path, monkeypatch):
    """The pipe closes with the process: the wait ends at once, and the death is already
    visible to ``dead_required`` (reaped), so the launcher reports it instead of "running"."""
    with _runner(tmp_path, monkeypatch, ['up', 'refuse', 'up']) as runner:
        pending = runner.wait_ready(60.0, should_stop=lambda: runner.dead_required() is not None)
        dead = runner.dead_required()
        assert dead is not None and dead.spec.name == 'n1_refuse', [(p.spec.name, p.ready) for p in runner.procs]
        assert dead.ready is False and dead.popen.returncode == 2
        assert all(p.ready is None for p in pending)
        assert 'died: exit code 2' in launcher.describe_death(dead)


def test_a_process_still_starting_at_the_timeout_is_named(tmp_path, monkeypatch):
    with _runner(tmp_path, monkeypatch, ['up', 'hang']) as runner:
        t0 = time.monotonic()
        pending = runner.wait_ready(1.5)
        assert [p.spec.name for p in pending] == ['n1_hang']
        assert 1.4 < time.monotonic() - t0 < 20.0
        calls = []
        assert [p.spec.name for p in runner.wait_ready(0.3, idle=calls.append)] == ['n1_hang']
        assert calls, 'idle() is called between checks (the front end spins its node)'


def test_the_launcher_and_the_node_name_the_same_pipe():
    from free_common.node_main import READY_ENV
    assert launcher.READY_ENV == READY_ENV


ARMED = textwrap.dedent('''
    import sys, time
    from free_common.node_main import ReadyPipe, wait_for_go
    ready = ReadyPipe()
    print('imported', flush=True)
    if not wait_for_go():
        print('called off', flush=True)
        sys.exit(0)
    print('joined', flush=True)
    ready.up()
    time.sleep(60)
''')


def _armed_runner(tmp_path, monkeypatch, n=2):
    tmp_path.mkdir(parents=True, exist_ok=True)
    script = tmp_path / 'armed.py'
    script.write_text(ARMED)
    specs = [NodeSpec('pkg', 'exe', f'a{i}', '/free0', {}) for i in range(n)]
    monkeypatch.setattr(launcher, 'command_for', lambda s, _d: [sys.executable, str(script)])
    runner = launcher.GraphRunner(specs, tmp_path / 'logs')
    runner.start(armed=True)
    return runner


def _wait_log(p, text, timeout=60.0):
    end = time.monotonic() + timeout
    while text not in p.log_path.read_text():
        assert time.monotonic() < end and p.popen.poll() is None, (text, p.log_path.read_text())
        time.sleep(0.02)


def test_an_armed_graph_imports_and_joins_only_on_go(tmp_path, monkeypatch):
    """Armed start: the processes are up to their imports while the front end checks for
    another bench, and none joins the domain before ``go()``."""
    runner = _armed_runner(tmp_path, monkeypatch)
    try:
        for p in runner.procs:
            _wait_log(p, 'imported')
        assert runner.wait_ready(0.5) == runner.procs            # nobody said up: all still waiting
        assert not any('joined' in p.log_path.read_text() for p in runner.procs)
        runner.go()
        assert runner.wait_ready(60.0) == []
        assert all('joined' in p.log_path.read_text() for p in runner.procs)
    finally:
        runner.stop()


def test_an_armed_graph_called_off_exits_without_joining(tmp_path, monkeypatch):
    """Another bench found: the armed processes exit (0) having never joined the domain —
    also when the front end goes straight to ``stop()``."""
    for how in ('call_off', 'stop'):
        runner = _armed_runner(tmp_path / how, monkeypatch)
        for p in runner.procs:
            _wait_log(p, 'imported')
        getattr(runner, how)()
        for p in runner.procs:
            assert p.popen.wait(10) == 0
            log = p.log_path.read_text()
            assert 'called off' in log and 'joined' not in log, (how, log)
