"""free_common.node_main.run_node, over real processes: exit codes, one-line errors, and a
second Ctrl-C / SIGTERM during shutdown does not cut the shutdown short."""
import signal
import subprocess
import sys
import textwrap
import time

import pytest

NODE = textwrap.dedent('''
    import sys, time
    from rclpy.node import Node
    from free_common.node_main import NodeExit, run_node

    MODE, MARK = sys.argv[1], sys.argv[2]

    class Slow(Node):
        def __init__(self):
            if MODE == 'config':
                raise ValueError('parameter rate=-1 out of range')
            if MODE == 'exit':
                raise NodeExit('bag path exists', code=3)
            super().__init__('slow_exit')
            print('ready', flush=True)

        def on_exit(self):                     # e.g. venting, closing a bag: takes a while
            time.sleep(60.0 if MODE == 'stuck' else 1.0)   # stuck: a shutdown that hangs
            open(MARK, 'w').write('clean')

    sys.exit(run_node(Slow, 'slow', None))
''')


def _start(tmp_path, mode):
    script = tmp_path / 'node.py'
    script.write_text(NODE)
    return subprocess.Popen([sys.executable, str(script), mode, str(tmp_path / 'mark')],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize('first,second,gap', [(signal.SIGINT, signal.SIGINT, 0.1),
                                              (signal.SIGINT, signal.SIGTERM, 0.3),
                                              (signal.SIGHUP, signal.SIGINT, 0.1)])
def test_second_signal_during_shutdown_is_ignored(ros_domain, tmp_path, first, second, gap):
    p = _start(tmp_path, 'run')
    try:
        assert p.stdout.readline().strip() == 'ready'
        p.send_signal(first)
        time.sleep(gap)                        # inside on_exit's 1 s
        p.send_signal(second)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert (tmp_path / 'mark').read_text() == 'clean'      # on_exit ran to the end
    assert 'Traceback' not in err
    assert 'ignored' in err                                 # and said so


def test_configuration_error_is_one_line_exit_2(ros_domain, tmp_path):
    p = _start(tmp_path, 'config')
    out, err = p.communicate(timeout=30)
    assert p.returncode == 2
    assert err.strip() == 'slow: configuration error: parameter rate=-1 out of range'


def test_node_exit_sets_the_code(ros_domain, tmp_path):
    p = _start(tmp_path, 'exit')
    out, err = p.communicate(timeout=30)
    assert p.returncode == 3 and err.strip() == 'slow: bag path exists'


def _start_with_ready_pipe(tmp_path, mode, *ros_args):
    """:data:`NODE` with the launcher's start-up pipe (``FREE_READY_FD``); (process, read end)."""
    import os

    from free_common.node_main import READY_ENV
    script = tmp_path / 'node.py'
    script.write_text(NODE)
    r, w = os.pipe()
    try:
        p = subprocess.Popen([sys.executable, str(script), mode, str(tmp_path / 'mark')]
                             + (['--ros-args', *ros_args] if ros_args else []),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, pass_fds=(w,),
                             env=dict(os.environ, **{READY_ENV: str(w)}))
    finally:
        os.close(w)
    return p, r


def _read_all(fd) -> bytes:
    import os
    got = b''
    try:
        while chunk := os.read(fd, 64):
            got += chunk
    finally:
        os.close(fd)
    return got


def test_a_configured_node_says_up_on_the_launchers_pipe(ros_domain, tmp_path):
    import os
    p, r = _start_with_ready_pipe(tmp_path, 'run')
    try:
        assert os.read(r, 64) == b'up\n'           # while it runs: the launcher may say "running"
        assert p.poll() is None
        assert os.read(r, 64) == b''               # written once, and the node's copy closed
    finally:
        os.close(r)
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=30)
    assert p.returncode == 0


def test_a_node_that_refuses_an_override_never_says_up(ros_domain, tmp_path):
    """It joined the graph (constructed: 'ready' printed) before its overrides were checked;
    the launcher must not count it as started: the pipe closes without "up"."""
    p, r = _start_with_ready_pipe(tmp_path, 'run', '-p', 'bogus_param:=1')
    assert _read_all(r) == b''
    out, err = p.communicate(timeout=30)
    assert p.returncode == 2, err
    assert 'ready' in out and "has no parameter 'bogus_param'" in err, out + err



SIGNAL_INSIDE_A_LOCK = textwrap.dedent('''
    import os, signal, sys, time
    from free_common.node_main import ShutdownSignals
    s = ShutdownSignals('t')
    # the main thread inside a lock a handler would need: the Event's (as in the Event.set of
    # the handler a first SIGTERM started, when the next parent-death SIGTERM comes)
    with s.event._cond:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.3)                        # the handler runs here, between bytecodes
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.3)
    print('stop requested' if s.event.wait(10) else 'no stop', flush=True)
    time.sleep(0.3)
''')


def test_signals_arriving_while_the_main_thread_holds_a_lock_do_not_deadlock():
    p = subprocess.run([sys.executable, '-c', SIGNAL_INSIDE_A_LOCK], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == 'stop requested', p.stdout + p.stderr
    assert 't: shutting down, signal SIGTERM ignored' in p.stderr and 'Traceback' not in p.stderr, p.stderr


LAUNCHER = textwrap.dedent('''
    import os, subprocess, sys, time
    # a launcher: the node's parent, named in FREE_PARENT_PID; the test SIGKILLs it
    p = subprocess.Popen([sys.executable] + sys.argv[1:], env=dict(os.environ, FREE_PARENT_PID=str(os.getpid())))
    print(p.pid, flush=True)
    time.sleep(600)
''')


def test_an_orphaned_node_whose_shutdown_hangs_is_gone_after_the_deadline(tmp_path):
    """The launcher SIGKILLed, nobody left to kill the node: it stops on the parent-death
    signal, and when its shutdown hangs (on_exit sleeps 60 s) it kills itself
    ORPHAN_DEADLINE s after it found the launcher gone."""
    import os
    import select

    from free_common.node_main import ORPHAN_DEADLINE
    script = tmp_path / 'node.py'
    script.write_text(NODE)
    launcher = subprocess.Popen([sys.executable, '-c', LAUNCHER, str(script), 'stuck', str(tmp_path / 'mark')],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    node_pid = int(launcher.stdout.readline())
    pidfd = os.pidfd_open(node_pid)
    try:
        assert launcher.stdout.readline().strip() == 'ready'   # the node runs
        launcher.kill()
        t0 = time.monotonic()
        launcher.wait(30)
        assert select.select([pidfd], [], [], 60.0)[0], 'the orphaned node still runs 60 s after its launcher died'
        gone = time.monotonic() - t0
    finally:
        os.close(pidfd)
        try:
            os.kill(node_pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    err = launcher.stderr.read()
    assert ORPHAN_DEADLINE - 0.1 < gone < ORPHAN_DEADLINE + 10.0, (gone, err)
    assert 'is gone: shutting down' in err, err
    assert f'still shutting down {ORPHAN_DEADLINE:g} s after the launcher died: killed' in err, err
    assert not (tmp_path / 'mark').exists()    # on_exit never finished: it was the deadline
